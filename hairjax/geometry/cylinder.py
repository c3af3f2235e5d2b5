"""Ray vs capped cylinder (the paper's generalized cylinder segment), one ray, one segment.

The segment p0-p1 of radius r is the convex solid {x : 0 <= (x - p0).w <= L, |(x - p0) x w| <= r}
(w the unit axis, L = |p1 - p0|): a side and two flat caps perpendicular to the axis. A cap hit
is a legitimate hit of the segment (the ray enters the solid there).

Joints between consecutive segments of a strand: the two cylinders share the joint point but
their caps are perpendicular to their own axes, so on the outside of a bend there is a wedge
gap (width up to ~ r * bend angle) through which a ray may slip, and on the inside the two
solids overlap, so a ray may hit both segments at nearly the same depth. We do not patch this
with spheres: the tracer keeps at most one hit per segment (this routine returns one), and the
overlap's double count is bounded by the tiny inside wedge.

Conventions: see ``hairjax.geometry.aabb`` (3-tuples of scalars, float32, never NaN/Inf out).
"""

from __future__ import annotations

import jax.numpy as jnp

# Candidate distances are clipped to +-T_CLIP before any further arithmetic: a quotient by a
# tiny denominator (a ray almost parallel to the axis or to a cap) may overflow to inf, and inf
# times a zero component would be NaN. 1e30 keeps every later product finite or +inf (never
# inf * 0) and lies far beyond any tmax a renderer uses.
T_CLIP = 1e30
# Relative slack on the rim: the side accepts axial coordinates in [-tol, L + tol] and the caps
# radii up to r (1 + tol), tol = 1e-6, so that rounding cannot open a crack at the rim between
# the side test and the cap test (the solid is treated as very slightly closed there).
RIM_TOL = 1e-6


def dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross3(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def sub3(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def add3(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def scale3(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


def normalize3(a, fallback=(0.0, 0.0, 1.0)):
    """Scale-robust normalisation: returns ``(unit, length, ok)``.

    Dividing by the largest |component| first makes the sum of squares lie in [1, 3], so neither
    tiny (subnormal) nor huge vectors under/overflow. A zero vector returns ``fallback`` with
    length 0 and ok False.
    """
    m = jnp.maximum(jnp.maximum(jnp.abs(a[0]), jnp.abs(a[1])), jnp.abs(a[2]))
    ok = m > 0
    ms = jnp.where(ok, m, 1.0)
    b = (a[0] / ms, a[1] / ms, a[2] / ms)
    n = jnp.sqrt(dot3(b, b))
    ns = jnp.where(ok, n, 1.0)
    unit = tuple(jnp.where(ok, b[i] / ns, jnp.float32(fallback[i])) for i in range(3))
    return unit, jnp.where(ok, m * n, 0.0), ok


def _cylinder_core(q, d, w, length, r, s, tmin, tmax, valid):
    """Cylinder test with the origin already shifted: the ray is x(t') = p0 + q + t' d, t = s + t'.

    q is the shifted origin relative to p0 (small: a point of the ray near the segment), so the
    quadratic's constant term |q x w|^2 - r^2 is formed from O(r + L) numbers and does not cancel
    the way |o - p0|^2 - r^2 would with the camera thousands of radii away.
    """
    c = cross3(d, w)  # |c|^2 = A = |d_perp|^2, computed without the cancellation of 1 - (d.w)^2
    m = cross3(q, w)  # |m| = distance of the shifted origin from the axis
    a_coef = dot3(c, c)
    b_coef = dot3(m, c)  # = q_perp . d_perp (half the linear coefficient)
    m_len = jnp.sqrt(dot3(m, m))
    c_coef = (m_len - r) * (m_len + r)  # factored: no cancellation for origins near the surface
    # Discriminant B^2 - AC = A (r^2 - h^2), h = q.(d x w)/|d x w| the line-to-axis distance:
    # as a product of (r - h)(r + h) it stays accurate for grazing rays (h ~ r), where forming
    # B^2 - AC directly cancels catastrophically.
    s_a = jnp.sqrt(a_coef)
    side_ok = valid & (a_coef > 0)
    h = jnp.abs(dot3(q, c)) / jnp.where(side_ok, s_a, 1.0)
    side_ok = side_ok & (h <= r)
    disc = a_coef * jnp.maximum((r - h) * (r + h), 0.0)
    sq = jnp.sqrt(disc)
    # Citardauq: qq has the sign of -B and |qq| >= |B|, so no cancellation; the roots are
    # qq / A and C / qq (Vieta). qq == 0 only if B == 0 and the ray is tangent (then C == 0 too,
    # both roots are 0).
    qq = -(b_coef + jnp.copysign(sq, b_coef))
    qq_ok = qq != 0
    t_a = qq / jnp.where(side_ok, a_coef, 1.0)
    t_b = jnp.where(qq_ok, c_coef / jnp.where(qq_ok, qq, 1.0), t_a)
    t_a = jnp.clip(t_a, -T_CLIP, T_CLIP)
    t_b = jnp.clip(t_b, -T_CLIP, T_CLIP)

    qw = dot3(q, w)
    dw = dot3(d, w)
    tol_z = RIM_TOL * length

    def side(tp):
        z = qw + tp * dw
        ok = side_ok & (z >= -tol_z) & (z <= length + tol_z)
        return ok, z

    ok_a, z_a = side(t_a)
    ok_b, z_b = side(t_b)

    # Caps z = 0 and z = L. The radial offset at a cap is |(q + t' d) x w| = |m + t' c|: reuse m, c.
    cap_ok = valid & (dw != 0)
    dws = jnp.where(cap_ok, dw, 1.0)
    r2 = r * r * (1.0 + 2.0 * RIM_TOL)

    def cap(zc):
        tp = jnp.clip((zc - qw) / dws, -T_CLIP, T_CLIP)
        rx, ry, rz = m[0] + tp * c[0], m[1] + tp * c[1], m[2] + tp * c[2]
        return cap_ok & (rx * rx + ry * ry + rz * rz <= r2), tp

    ok_0, t_0 = cap(0.0)
    ok_l, t_l = cap(length)

    def pick(ok, tp):
        t = s + tp
        ok = ok & (t >= tmin) & (t <= tmax)
        return ok, jnp.where(ok, t, jnp.inf)

    ok_a, ta = pick(ok_a, t_a)
    ok_b, tb = pick(ok_b, t_b)
    ok_0, t0 = pick(ok_0, t_0)
    ok_l, tl = pick(ok_l, t_l)
    t_best = jnp.minimum(jnp.minimum(ta, tb), jnp.minimum(t0, tl))
    hit = ok_a | ok_b | ok_0 | ok_l
    is_a = ok_a & (ta == t_best)
    is_b = ok_b & (tb == t_best) & ~is_a
    is_side = is_a | is_b
    is_0 = ok_0 & (t0 == t_best) & ~is_side
    tp_side = jnp.where(is_a, t_a, t_b)
    z_side = jnp.where(is_a, z_a, z_b)
    z = jnp.where(is_side, z_side, jnp.where(is_0, 0.0, length))
    u = jnp.clip(z / jnp.where(length > 0, length, 1.0), 0.0, 1.0)

    # Side normal: the radial part of the hit point, w x ((q + t'd) x w) = w x (m + t' c).
    rad = (m[0] + tp_side * c[0], m[1] + tp_side * c[1], m[2] + tp_side * c[2])
    n_side, _, _ = normalize3(cross3(w, rad))
    cap_sign = jnp.where(is_0, -1.0, 1.0)
    n = tuple(jnp.where(hit, jnp.where(is_side, n_side[i], cap_sign * w[i]), 0.0) for i in range(3))
    t_out = jnp.where(hit, t_best, jnp.asarray(tmax, jnp.float32))
    return hit, t_out, jnp.where(hit, u, 0.0), n[0], n[1], n[2]


def ray_cylinder(o, d, p0, p1, r, tmin, tmax):
    """First intersection with t in [tmin, tmax] of the ray o + t d with the capped cylinder.

    Args: ``o``, ``d`` (unit), ``p0``, ``p1``: 3-tuples of scalars; ``r``, ``tmin``, ``tmax``.
    Returns ``(hit, t, u, nx, ny, nz)``: u in [0, 1] the axial parameter of the hit (0 at p0),
    n the unit *outward* normal of the surface hit (radial on the side, -w / +w on the caps at
    p0 / p1). On a miss: ``(False, tmax, 0, 0, 0, 0)``.

    * A ray starting inside the solid returns the first surface point with t >= tmin, i.e. its
      exit (with n . d > 0); the tracer excludes the origin segment of shadow rays instead.
    * Zero-length segment (p0 == p1) or r <= 0: never hit (an invisible primitive; a
      sub-epsilon but nonzero segment is a valid short cylinder, its axis normalised robustly).
    * Origin shift: the quadratic is solved from the point of the ray closest to p0
      (q = (o - p0) + s d, s = (p0 - o).d), so its absolute error is ~eps |o - p0| instead of
      ~eps |o - p0|^2 / r in the constant term; p0 (an input, exact) is the reference, not the
      midpoint, whose float32 rounding would shift the cylinder in scenes far from the origin.
    * Rays parallel to the axis (d x w == 0) have no side roots and only hit the caps; rays
      parallel to the caps (d.w == 0) only hit the side.
    """
    w, length, ok = normalize3(sub3(p1, p0))
    f = sub3(p0, o)
    s = dot3(f, d)
    q = (s * d[0] - f[0], s * d[1] - f[1], s * d[2] - f[2])
    return _cylinder_core(q, d, w, length, r, s, tmin, tmax, ok & (r > 0))


def ray_cylinder_local(o, d, r, length, tmin, tmax):
    """``ray_cylinder`` for the z-aligned cylinder from (0,0,0) to (0,0,length) (a leaf frame).

    Same return convention; the normal is in the local frame (``obb.normal_to_world`` maps it).
    """
    one = jnp.ones_like(jnp.asarray(length, jnp.float32))
    zero = jnp.zeros_like(one)
    s = -dot3(o, d)
    q = (o[0] + s * d[0], o[1] + s * d[1], o[2] + s * d[2])
    return _cylinder_core(q, d, (zero, zero, one), length, r, s, tmin, tmax, (length > 0) & (r > 0))
