"""Ray vs axis-aligned box (the slab test), one ray and one box, float32, component-wise.

Conventions shared by every module of ``hairjax.geometry``:

* a 3-vector is a **tuple of three jnp scalars** ``(x, y, z)``; nothing here calls ``jnp.dot``
  or ``jnp.cross`` on a ``[3]`` array, because under ``vmap`` those become many tiny library
  calls, while scalar arithmetic fuses into a handful of elementwise kernels;
* a ray is an origin ``o``, a unit direction ``d`` and an interval ``[tmin, tmax]``;
* functions take and return jnp scalars (callers ``vmap`` them), never raise, and return
  finite values for finite inputs: a "miss" is a flag plus placeholder values, never NaN/Inf.
"""

from __future__ import annotations

import jax.numpy as jnp

# Replacement magnitude for a zero (or subnormal) direction component. 1/1e-20 = 1e20 is finite,
# so a slab distance (lo - o) * inv is finite unless |lo - o| > 3e18 (then +-inf, still no NaN:
# inf * x is NaN only for x == 0, and inv is never infinite). The perturbed ray differs from the
# true one by an angle of 1e-20 rad, far below float32 resolution of anything we render.
SAFE_INV_EPS = 1e-20

# Slab distances are rounded twice (a subtraction, then a product): each t carries a relative
# error <= gamma(2) < gamma(3). Growing the exit distance by 2 * gamma(3) |t_exit| (PBRT-v4's
# robust slab test, Ize 2013) makes the test conservative: a box the exact ray touches is never
# reported missed because of rounding. gamma(n) = n eps / (1 - n eps), eps = 2^-24.
_EPS32 = 2.0**-24
GAMMA3 = 3 * _EPS32 / (1 - 3 * _EPS32)


def safe_inv(d):
    """1 / d, with |d| < 1e-20 replaced by +-1e-20: always finite (|inv| <= 1e20).

    Zero of either sign becomes +1e-20. The sign of a zero direction component is arbitrary (it
    depends on how the camera rounded), so it must not decide anything: with +1e-20 a ray lying
    exactly in a slab's plane is inside the slab when that plane is ``lo`` and outside when it is
    ``hi`` (half-open [lo, hi) for in-plane rays), whatever the sign. Such a ray can only touch
    the box's contents tangentially (they lie in the closed box), so no real hit is lost; every
    other parallel ray is classified exactly. Tiny nonzero components keep their sign.
    """
    d = jnp.asarray(d, jnp.float32)
    small = jnp.abs(d) < SAFE_INV_EPS
    rep = jnp.where(d < 0, jnp.float32(-SAFE_INV_EPS), jnp.float32(SAFE_INV_EPS))
    return 1.0 / jnp.where(small, rep, d)


def safe_inv3(d):
    """``safe_inv`` of each component of a 3-tuple."""
    return (safe_inv(d[0]), safe_inv(d[1]), safe_inv(d[2]))


def _slab(o, inv, lo, hi):
    t0 = (lo - o) * inv
    t1 = (hi - o) * inv
    return jnp.minimum(t0, t1), jnp.maximum(t0, t1)


def ray_aabb(o, inv_d, lo, hi, tmin, tmax):
    """Slab test of the ray ``o + t d``, t in [tmin, tmax], against the closed box [lo, hi].

    Args: ``o``, ``inv_d`` (from ``safe_inv3(d)``), ``lo``, ``hi``: 3-tuples of scalars;
    ``tmin``, ``tmax``: finite scalars.
    Returns ``(hit: bool, t_enter: f32)``; ``t_enter`` = max(tmin, box entry) on a hit (so an
    origin inside the box gives tmin), and ``tmax`` on a miss: always finite.

    Zero direction components: ``inv_d`` is finite (safe_inv), so there is no 0 * inf = NaN;
    a ray parallel to a slab whose origin is strictly inside the slab gets [-huge, +huge] on
    that axis, one outside gets an interval beyond ~1e20 * distance, i.e. a miss. A ray moving
    exactly within the plane of a face: inside for the ``lo`` face, outside for the ``hi`` face
    (see ``safe_inv``). An origin on a face with a real direction component: t_enter = tmin when
    entering, and a hit at t = 0 when leaving (touching counts, the closed test
    t_enter <= t_exit is the conservative choice for a BVH). An inverted box (lo > hi) is
    never hit.
    """
    nx, fx = _slab(o[0], inv_d[0], lo[0], hi[0])
    ny, fy = _slab(o[1], inv_d[1], lo[1], hi[1])
    nz, fz = _slab(o[2], inv_d[2], lo[2], hi[2])
    t_enter = jnp.maximum(jnp.maximum(nx, ny), jnp.maximum(nz, tmin))
    t_exit = jnp.minimum(jnp.minimum(fx, fy), fz)
    # Conservative against rounding (see GAMMA3); |t| so that a negative exit grows too.
    t_exit = jnp.minimum(t_exit + 2.0 * GAMMA3 * jnp.abs(t_exit), tmax)
    valid_box = (lo[0] <= hi[0]) & (lo[1] <= hi[1]) & (lo[2] <= hi[2])
    hit = (t_enter <= t_exit) & valid_box
    # t_enter may be +inf on a miss (a parallel axis outside its slab far away): never return it.
    return hit, jnp.where(hit, t_enter, jnp.asarray(tmax, jnp.float32))
