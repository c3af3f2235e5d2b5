"""Analytic coverage and chord shading points of one cone and one segment, on the gradient path.

The same geometry as ``hairjax.geometry.coverage.cone_coverage_analytic(points="chord")`` (its
docstring derives it), written so that reverse mode is finite everywhere: every sqrt, division
and normalisation whose argument can reach 0 takes a safe argument in the branch a ``where``
does not take (autodiff differentiates both branches, and 0 x inf is NaN). The disc/rectangle
area is ``geometry.coverage.disc_rect_fraction`` itself, whose corner area has an exact JVP (the
chord it loses). Dtype-generic: float64 inputs stay float64 (the finite-difference checks).

Not the forward's copy bit for bit (that one keeps its float32 rounding); tests/test_grad.py
checks that both agree to float32 rounding on the recorded fragments.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from hairjax.geometry.cone import Cone, cone_radius_at
from hairjax.geometry.coverage import _SIN2_PARALLEL, _lateral_fractions, disc_rect_fraction
from hairjax.geometry.cylinder import cross3, dot3, sub3
from hairjax.geometry.obb import onb

_PI_4 = 0.25 * math.pi


def safe_sqrt(x):
    """sqrt(max(x, 0)) with a finite gradient (0) where x <= 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def safe_normalize3(a, fallback=(0.0, 0.0, 1.0)):
    """``(unit, length, ok)`` as ``geometry.cylinder.normalize3`` (scaled by the largest
    component first, so tiny and huge vectors neither under- nor overflow), with finite
    gradients at the zero vector, where the unit vector is the constant ``fallback``."""
    m = jnp.maximum(jnp.maximum(jnp.abs(a[0]), jnp.abs(a[1])), jnp.abs(a[2]))
    ok = m > 0
    ms = jnp.where(ok, m, 1.0)
    b = tuple(c / ms for c in a)
    n = jnp.sqrt(jnp.where(ok, dot3(b, b), 1.0))  # in [1, 3] when ok
    unit = tuple(jnp.where(ok, b[i] / n, fallback[i]) for i in range(3))
    return unit, jnp.where(ok, ms * n, 0.0), ok


def chord_coverage(cone: Cone, p0, p1, r, end0, end1, k: int):
    """``(f, points)``: the coverage f of segment p0-p1 (radius r, strand-end flags) in
    ``cone``, and its ``k`` (static) chord shading points as a 3-tuple of ``[k]`` arrays.

    f is 0 for a zero-length or zero-radius segment (as the forward drops it); the depth range
    is not tested: the fragment was kept by the forward walk.
    """
    o, d = cone.o, cone.d
    w, length, seg_ok = safe_normalize3(sub3(p1, p0))
    f = sub3(p0, o)
    tau0 = dot3(f, d)
    fp = tuple(f[i] - tau0 * d[i] for i in range(3))
    c = cross3(d, w)
    a2 = dot3(c, c)
    b = dot3(d, w)
    par = a2 < _SIN2_PARALLEL
    a2s = jnp.where(par, 1.0, a2)
    sa = jnp.sqrt(a2s)
    s_raw = -dot3(fp, w) / a2s
    s_c = jnp.clip(s_raw, 0.0, length)
    s_c = jnp.where(par, jnp.where(b >= 0, 0.0, length), s_c)
    tau_c = tau0 + s_c * b
    big_r = cone_radius_at(tau_c, cone.tan_a, cone.r0)
    e1, e2 = onb(d)
    wp = tuple(jnp.where(par, e1[i], (w[i] - b * d[i]) / sa) for i in range(3))
    nh = tuple(jnp.where(par, e2[i], c[i] / sa) for i in range(3))
    u0 = dot3(fp, wp)
    v_off = dot3(fp, nh)
    ext = _PI_4 * r * jnp.abs(b)
    span = jnp.where(par, 0.0, length * sa)
    lo_u = u0 - jnp.where(end0, ext, 0.0)
    hi_u = u0 + span + jnp.where(end1, ext, 0.0)
    frac = disc_rect_fraction(lo_u, hi_u, v_off - r, v_off + r, big_r)
    frac = jnp.where(seg_ok & (r > 0), frac, 0.0)

    # chord points (geometry.coverage._chord_points): k points spread along and across the
    # covered part of the band
    v_n = jnp.clip(0.0, v_off - r, v_off + r)
    v_lo, v_hi = jnp.maximum(v_off - r, -big_r), jnp.minimum(v_off + r, big_r)
    lat = jnp.asarray(_lateral_fractions(k), jnp.result_type(v_lo))
    vi = jnp.where(v_lo <= v_hi, v_lo + lat * (v_hi - v_lo), v_n)  # [k]
    h = safe_sqrt((big_r - vi) * (big_r + vi))
    seg_lo, seg_hi = u0, u0 + span
    lo, hi = jnp.maximum(-h, seg_lo), jnp.minimum(h, seg_hi)
    empty = lo > hi
    mid = jnp.clip(0.0, seg_lo, seg_hi)
    lo, hi = jnp.where(empty, mid, lo), jnp.where(empty, mid, hi)
    t = (jnp.arange(k, dtype=jnp.result_type(lo)) + 0.5) / k
    ui = lo + t * (hi - lo)  # [k]
    s = jnp.where(par, s_c, jnp.clip((ui - u0) / sa, 0.0, length))
    axis = tuple(p0[i] + s * w[i] for i in range(3))
    e = tuple(o[i] - axis[i] for i in range(3))
    ew = dot3(e, w)
    _, n_len, _ = safe_normalize3(tuple(e[i] - ew * w[i] for i in range(3)))
    good = ~par & (n_len > 1e-6 * jnp.abs(ew))
    cap_n = jnp.where(b >= 0, -1.0, 1.0)
    # The point at lateral offset vi - v_off = r sin(theta) across the hair, on the side facing
    # the apex: c + r (sin(theta) nh + cos(theta) q), q = -(d - (d.w) w) / |d x w| (unit,
    # perpendicular to w and nh), so its disc-frame v is exactly vi.
    sin_t = jnp.clip((vi - v_off) / jnp.where(r > 0, r, 1.0), -1.0, 1.0)
    cos_t = safe_sqrt(1.0 - sin_t * sin_t)
    inv_sa = 1.0 / jnp.where(par, 1.0, sa)
    lift = tuple(sin_t * nh[i] - cos_t * (d[i] - b * w[i]) * inv_sa for i in range(3))
    n = tuple(jnp.where(good, lift[i], cap_n * w[i]) for i in range(3))
    rr = jnp.where(good, r, 0.0)
    return frac, tuple(axis[i] + rr * n[i] for i in range(3))
