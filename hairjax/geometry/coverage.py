"""How much of a cone's cross-section a hair segment covers, and where to shade it.

Two estimates of the coverage f (the fraction of the cone's rays that hit the segment):

* ``cone_coverage_rays5``: the paper's estimate, 5 rays on a golden-angle spiral inside the cone,
  each tested with ``ray_cylinder``; f = hits / 5, with the original implementation's rule
  (``paper_rule``) on by default.
* ``cone_coverage_analytic``: the exact area fraction of the cone's disc (radius R at the depth of
  the segment) covered by the segment's projection, so thin hairs never fall between the 5 rays.

Both return a ``ConeHit`` with up to K shading points (the first K spiral rays that hit, in
spiral order). Depths (``depth``, ``t``) are axial distances along the cone axis (see
``hairjax.geometry.cone``); points and normals are world space. The segment is a capped cylinder
(``hairjax.geometry.cylinder``); all inputs are 3-tuples of scalars as everywhere in the package.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.geometry.cone import Cone, cone_radius_at
from hairjax.geometry.cylinder import cross3, dot3, normalize3, ray_cylinder, sub3
from hairjax.geometry.obb import onb

N_SPIRAL = 5
# Below this the analytic coverage is rounding noise (the area is an inclusion-exclusion of O(1)
# terms, absolute error ~1e-7) and the fragment is dropped rather than stored with f ~ 1e-7.
COVERAGE_MIN = 1e-6
# sin^2 of the angle between the cone axis and the segment below which the projected band is
# degenerate (its direction is rounding noise): the segment is seen end-on, see the analytic doc.
_SIN2_PARALLEL = 1e-8
_PI_4 = 0.25 * math.pi


class ConeHit(NamedTuple):
    """One cone vs one segment. Scalars, except the ``[K]`` shading-point arrays."""

    hit: object  # bool: a fragment to store (after the paper rule in rays5 mode)
    hits: object  # int32: how many of the 5 spiral rays hit (diagnostics; 0 for chord points)
    coverage: object  # f32 in [0, 1]: the fragment's coverage f (0 when not hit)
    depth: object  # f32 axial depth of the fragment (nearest shading point); tmax when not hit
    valid: object  # [K] bool: which shading slots hold a point
    t: object  # [K] axial depth of each shading point
    u: object  # [K] axial parameter on the segment, in [0, 1]
    px: object  # [K] world hit point
    py: object
    pz: object
    nx: object  # [K] unit outward normal
    ny: object
    nz: object


def spiral_offsets():
    """The paper's 5 offsets in the unit disc, ``[5, 2]`` float32 (x, y).

    Ray i = 1..5 sits at radius sqrt((i - 0.5) / 4.5) of the cone radius (equal-area rings; the
    5th on the rim) and angle 2 pi i / phi^2 (the golden angle), phi the golden ratio.
    """
    phi = 0.5 * (1.0 + math.sqrt(5.0))
    i = np.arange(1, N_SPIRAL + 1, dtype=np.float64)
    rho = np.sqrt((i - 0.5) / 4.5)
    th = 2.0 * np.pi * i / phi**2
    return np.stack([rho * np.cos(th), rho * np.sin(th)], axis=1).astype(np.float32)


def _spiral_rays(cone: Cone, p0, p1, r, tmin, tmax, with_axis=False):
    """The 5 spiral rays (then the axis ray if ``with_axis``) vs the cylinder, vectorised as
    ``[5]``- (or ``[6]``-) shaped components.

    Ray i starts at o + r0 v_i and has direction D_i = d + tan_a v_i (v_i = spiral offset in the
    disc basis e1, e2 of d): its point at axial distance tau is o + tau d + (r0 + tau tan_a) v_i,
    i.e. it crosses every cross-section at the same relative position. D_i . d = 1, so the ray
    parameter along the normalised direction is tau |D_i|: [tmin, tmax] maps to that, and back.
    """
    off = spiral_offsets()
    if with_axis:
        off = np.concatenate([off, np.zeros((1, 2), np.float32)])
    e1, e2 = onb(cone.d)
    ox, oy = jnp.asarray(off[:, 0]), jnp.asarray(off[:, 1])
    v = tuple(ox * e1[k] + oy * e2[k] for k in range(3))
    dd = tuple(cone.d[k] + cone.tan_a * v[k] for k in range(3))
    dn, nrm, _ = normalize3(dd)
    org = tuple(cone.o[k] + cone.r0 * v[k] for k in range(3))
    hit, t, u, nx, ny, nz = ray_cylinder(org, dn, p0, p1, r, tmin * nrm, tmax * nrm)
    tau = t / nrm
    p = tuple(org[k] + t * dn[k] for k in range(3))
    return hit, tau, u, p, (nx, ny, nz)


def _first_k(hit, vals, k):
    """For each of the first k hitting rays (spiral order), its entry of each array in vals."""
    rank = jnp.cumsum(hit.astype(jnp.int32)) - 1
    sel = hit[None, :] & (rank[None, :] == jnp.arange(k, dtype=jnp.int32)[:, None])
    return [jnp.sum(jnp.where(sel, x[None, :], 0.0), axis=-1) for x in vals]


def _pack(hit, hits, coverage, depth, valid, vals, tmax):
    t, u, px, py, pz, nx, ny, nz = vals
    tm = jnp.asarray(tmax, jnp.float32)
    return ConeHit(
        hit=hit,
        hits=hits,
        coverage=jnp.where(hit, coverage, 0.0),
        depth=jnp.where(hit, depth, tm),
        valid=valid,
        t=jnp.where(valid, t, tm),
        u=jnp.where(valid, u, 0.0),
        px=jnp.where(valid, px, 0.0),
        py=jnp.where(valid, py, 0.0),
        pz=jnp.where(valid, pz, 0.0),
        nx=jnp.where(valid, nx, 0.0),
        ny=jnp.where(valid, ny, 0.0),
        nz=jnp.where(valid, nz, 0.0),
    )


def cone_coverage_rays5(cone: Cone, p0, p1, r, tmin, tmax, k=4, paper_rule=True):
    """The paper's 5-ray coverage of the segment p0-p1 (radius r) by ``cone``.

    ``k`` (static, 3 or 4): number of shading slots. ``paper_rule`` (static): the original
    implementation's rule, a coverage <= 0.3 (hits <= 1) is discarded and otherwise stored as
    (hits + 0.2) / 5, clamped to 1 (unclamped, 5 hits would give 1.04 and a negative
    transmittance (1 - f) + f * transparency for opaque hair). Without the rule f = hits / 5
    and a single hit is kept. ``depth`` is the nearest hit's axial depth.
    """
    hit_i, tau, u, p, n = _spiral_rays(cone, p0, p1, r, tmin, tmax)
    hits = jnp.sum(hit_i.astype(jnp.int32))
    hf = hits.astype(jnp.float32)
    if paper_rule:
        keep = hits >= 2
        f = jnp.minimum((hf + 0.2) / N_SPIRAL, 1.0)
    else:
        keep = hits >= 1
        f = hf / N_SPIRAL
    depth = jnp.min(jnp.where(hit_i, tau, jnp.inf))
    vals = _first_k(hit_i, (tau, u, *p, *n), k)
    valid = keep & (hits > jnp.arange(k))
    return _pack(keep, hits, f, depth, valid, vals, tmax)


def _asin_area(x):
    """F(x) = x sqrt(1 - x^2) + asin(x) on [-1, 1]: twice the unit-disc area between 0 and x."""
    return x * jnp.sqrt(jnp.maximum((1.0 - x) * (1.0 + x), 0.0)) + jnp.arcsin(x)


@jax.custom_jvp
def _corner_area(a, b):
    """Area of the unit disc where x > a and y > b (a, b in [-1, 1]), branch-free.

    For a, b >= 0 the region is x in [a, x1], y in [b, sqrt(1 - x^2)], x1 = sqrt(1 - b^2):
    (F(x1) - F(a)) / 2 - b (x1 - a), with a clamped to x1 (then the corner is outside: 0).
    Negative a or b follow by reflection: {x > a} = disc - {x > -a} mirrored, etc.
    """
    aa, bb = jnp.abs(a), jnp.abs(b)
    x1 = jnp.sqrt(jnp.maximum((1.0 - bb) * (1.0 + bb), 0.0))
    ac = jnp.minimum(aa, x1)
    # F(x1) = x1 b + asin(x1) with asin(x1) = pi/2 - asin(b): asin(sqrt(1 - b^2)) directly would
    # amplify the rounding of x1 by 1/b near x1 = 1. When the corner is outside the disc
    # (|a| >= x1) the area is exactly 0: selected, not computed as F(x1) - F(x1) from two
    # differently rounded expressions.
    h_ac = jnp.sqrt(jnp.maximum((1.0 - ac) * (1.0 + ac), 0.0))
    f_x1 = x1 * bb + (0.5 * math.pi - jnp.arcsin(bb))
    f_ac = ac * h_ac + jnp.arcsin(ac)
    pp = jnp.where(aa >= x1, 0.0, 0.5 * (f_x1 - f_ac) - bb * (x1 - ac))
    half = 0.5 * math.pi
    ta = half - _asin_area(aa)  # area where x > |a|
    tb = half - _asin_area(bb)
    ma, mb = a < 0, b < 0
    return jnp.where(
        ma & mb, math.pi - ta - tb + pp, jnp.where(ma, tb - pp, jnp.where(mb, ta - pp, pp))
    )


@_corner_area.defjvp
def _corner_area_jvp(primals, tangents):
    """The derivative of the corner area is minus the chord it loses: dA/da = -(length of the
    line x = a inside the disc above y = b), and likewise in b.

    Why not autodiff of the primal: it runs sqrt at 0 and arcsin at +-1 wherever an edge lies
    outside the disc (where the clip to [-1, 1] puts it), so 0 x inf = NaN reached most
    gradients. The chord is bounded (<= 2) and exactly 0 there. The primal is the unchanged
    function, so forward values keep their bits.
    """
    a, b = primals
    da, db = tangents
    ha = jnp.sqrt(jnp.maximum((1.0 - a) * (1.0 + a), 0.0))
    hb = jnp.sqrt(jnp.maximum((1.0 - b) * (1.0 + b), 0.0))
    chord_a = jnp.maximum(ha - jnp.maximum(b, -ha), 0.0)  # x = a, y in (max(b, -ha), ha)
    chord_b = jnp.maximum(hb - jnp.maximum(a, -hb), 0.0)
    return _corner_area(a, b), -chord_a * da - chord_b * db


def disc_rect_fraction(u0, u1, v0, v1, radius):
    """Fraction of the disc of ``radius`` (centre 0) inside the rectangle [u0, u1] x [v0, v1].

    Coordinates are divided by the radius and clipped to [-1, 1], which changes nothing (the
    disc lies in that square) and keeps every value finite even as radius -> 0 (x / tiny = inf
    clips to 1). For radius <= 1e-30 the disc is a point: 1 if the centre is in the rectangle.
    With an unbounded rectangle in u this is the band formula
    [A(min(R, d + r)) - A(max(-R, d - r))] / (pi R^2) of a band of half-width r at offset d.
    """
    tiny = radius <= 1e-30
    rs = jnp.where(tiny, 1.0, radius)
    a0, a1, b0, b1 = (jnp.clip(x / rs, -1.0, 1.0) for x in (u0, u1, v0, v1))
    area = _corner_area(a0, b0) - _corner_area(a1, b0) - _corner_area(a0, b1) + _corner_area(a1, b1)
    f = jnp.clip(area / math.pi, 0.0, 1.0)
    inside = (u0 <= 0) & (u1 >= 0) & (v0 <= 0) & (v1 >= 0)
    return jnp.where(tiny, inside.astype(jnp.float32), jnp.where((u1 > u0) & (v1 > v0), f, 0.0))


class DiscFrame(NamedTuple):
    """A segment seen from a cone, in the plane of the cone's disc at the closest approach.

    u runs along the segment's projected band (``wp``), v across it (``nh``), the cone axis at
    (0, 0); the segment covers the rectangle [lo_u, hi_u] x [v_off - r, v_off + r] (strand-end
    strips included) of the disc of radius ``big_r``. Scalars and 3-tuples.
    """

    w: tuple  # unit segment direction
    length: object
    seg_ok: object  # bool: the segment has a direction (length > 0)
    par: object  # bool: seen end-on (the band direction is noise)
    sa: object  # |d x w|, the projected length per unit length (1 when par)
    b: object  # d.w
    s_raw: object  # unclamped segment parameter (distance from p0) of the closest approach
    s_c: object  # clamped to [0, length]
    tau_c: object  # its axial depth
    big_r: object  # disc radius there
    wp: tuple
    nh: tuple
    u0: object  # u of p0
    v_off: object  # v of the segment's axis
    lo_u: object
    hi_u: object


def disc_frame(cone: Cone, p0, p1, r, end0=False, end1=False) -> DiscFrame:
    """The ``DiscFrame`` of segment p0-p1 (radius r) in ``cone`` (see ``cone_coverage_analytic``
    for the geometry and the strand-end strips)."""
    o, d = cone.o, cone.d
    w, length, seg_ok = normalize3(sub3(p1, p0))
    f = sub3(p0, o)
    tau0 = dot3(f, d)
    fp = tuple(f[i] - tau0 * d[i] for i in range(3))  # p0 relative to the axis, perpendicular to d
    c = cross3(d, w)
    a2 = dot3(c, c)  # sin^2 of the angle between the axes, without 1 - (d.w)^2 cancellation
    b = dot3(d, w)
    par = a2 < _SIN2_PARALLEL
    sa = jnp.sqrt(jnp.where(par, 1.0, a2))
    # Closest approach: minimise |fp + s w - (tau - tau0) d| over s (then tau): s* = -fp.w / a2.
    s_raw = -dot3(fp, w) / jnp.where(par, 1.0, a2)
    s_c = jnp.clip(s_raw, 0.0, length)
    s_c = jnp.where(par, jnp.where(b >= 0, 0.0, length), s_c)  # end-on: the cap facing the apex
    tau_c = tau0 + s_c * b
    big_r = cone_radius_at(tau_c, cone.tan_a, cone.r0)

    # Disc-plane frame: wp = (w - b d)/|d x w| (the band direction), nh = (d x w)/|d x w|.
    e1, e2 = onb(d)
    wp = tuple(jnp.where(par, e1[i], (w[i] - b * d[i]) / sa) for i in range(3))
    nh = tuple(jnp.where(par, e2[i], c[i] / sa) for i in range(3))
    u0 = dot3(fp, wp)
    v_off = dot3(fp, nh)
    ext = _PI_4 * r * jnp.abs(b)
    lo_u = u0 - jnp.where(end0, ext, 0.0)
    hi_u = u0 + jnp.where(par, 0.0, length * sa) + jnp.where(end1, ext, 0.0)
    return DiscFrame(w, length, seg_ok, par, sa, b, s_raw, s_c, tau_c, big_r, wp, nh, u0, v_off,
                     lo_u, hi_u)


def cone_coverage_analytic(cone: Cone, p0, p1, r, tmin, tmax, k=4, end0=False, end1=False,
                           points="spiral"):
    """Analytic coverage: area fraction of the cone's disc covered by the projected segment.

    Geometry: find the closest approach of the cone axis to the segment axis (segment parameter
    clamped to [0, L]); its axial depth tau_c fixes the disc radius R = r0 + tau_c tan_a. Project
    the segment orthographically along d onto the disc plane: an infinite cylinder of radius r
    projects to a band of half-width exactly r (its silhouette), at signed offset = the
    line-to-line distance, so a long segment crossing the disc gives the band formula
    [A(min(R, off + r)) - A(max(-R, off - r))] / (pi R^2). The finite segment is the rectangle
    between its projected endpoints (the cut planes through p0 and p1 drawn perpendicular to the
    band): consecutive segments of a straight strand tile the strand's band exactly, with no
    double count at the joints (and a thin wedge gap / overlap at a bend, as the rays see).

    Strand ends (``end0`` / ``end1``, static or traced bools, default False = interior joint):
    a flat cap seen at an angle adds a half-ellipse of semi-axes r and r |d.w| beyond the
    endpoint; at an interior joint it lies inside the neighbour's rectangle, at a strand end it
    is real. Flagged ends extend the rectangle by the strip of equal area, pi r |d.w| / 4, so an
    isolated segment (both flags True) has exactly its projected area 2 r L sin + pi r^2 |cos|
    and a strand seen end-on does not vanish. The tracer passes end flags from ``strand``.

    End-on segments (sin^2 of the axis/segment angle < 1e-8): the band direction is noise; the
    rectangle is laid along an arbitrary disc direction with zero axial length, so only the end
    strips remain (area pi r^2 for an isolated segment: its cap disc, exact when fully inside).
    Perspective across the disc is ignored (relative error ~ tan_a for a tilted segment).

    Shading points (``points``, static): "spiral", the spiral rays' hits (as rays5); when none
    hits but f > 0 (a thin hair between the rays), slot 0 holds the axis ray's hit if it has one,
    else the point of the cylinder surface nearest the cone axis (normal facing the axis).
    "chord": all k slots, spread along and across the covered part of the hair (``_chord_points``);
    no spiral ray is traced and ``hits`` is 0.
    Returns a ``ConeHit``; ``hit`` = f > COVERAGE_MIN with tau_c in [tmin, tmax].
    """
    fr = disc_frame(cone, p0, p1, r, end0, end1)
    w, length, seg_ok, par, sa = fr.w, fr.length, fr.seg_ok, fr.par, fr.sa
    s_raw, s_c, tau_c, big_r = fr.s_raw, fr.s_c, fr.tau_c, fr.big_r
    wp, nh, u0, v_off, lo_u, hi_u = fr.wp, fr.nh, fr.u0, fr.v_off, fr.lo_u, fr.hi_u
    frac = disc_rect_fraction(lo_u, hi_u, v_off - r, v_off + r, big_r)
    hit = seg_ok & (r > 0) & (tau_c >= tmin) & (tau_c <= tmax) & (frac > COVERAGE_MIN)
    if points == "chord":
        vals = _chord_points(cone, p0, r, fr, k)
        valid = hit & jnp.ones((k,), bool)
        return _pack(hit, jnp.int32(0), frac, jnp.min(vals[0]), valid, vals, tmax)
    if points != "spiral":
        raise ValueError(f"points must be 'spiral' or 'chord', not {points!r}")

    hit6, tau6, u6, p6, n6 = _spiral_rays(cone, p0, p1, r, tmin, tmax, with_axis=True)
    hit_i, tau = hit6[:N_SPIRAL], tau6[:N_SPIRAL]
    hits = jnp.sum(hit_i.astype(jnp.int32))
    vals = _first_k(hit_i, (tau, u6[:N_SPIRAL], *(x[:N_SPIRAL] for x in (*p6, *n6))), k)
    # Fallback point. If the axis ray hits the cylinder, its hit (the front surface). Otherwise
    # the surface point nearest the axis, from g = (closest segment point) - (axis point)
    # = uc wp + v_off nh in the disc frame, with uc set to exactly 0 when the closest point is
    # interior (it is 0 mathematically; computed, it is a cancellation whose noise XLA may round
    # differently in each fused output, giving a non-unit normal). The nearest point is then
    # p(s_c) - r g_perp/|g_perp|; if g is nearly along w (the axis passes beyond an end, close
    # to the axis line's extension), the point is that end's cap centre, normal -w or +w.
    fb_ax = tuple(x[N_SPIRAL] for x in (tau6, u6, *p6, *n6))
    interior = (s_raw > 0) & (s_raw < length) & ~par
    uc = jnp.where(interior, 0.0, u0 + jnp.where(par, 0.0, s_c * sa))
    g = tuple(uc * wp[i] + v_off * nh[i] for i in range(3))
    gw = dot3(g, w)
    nrad, gp_len, _ = normalize3(tuple(gw * w[i] - g[i] for i in range(3)))
    good = gp_len > 1e-3 * jnp.sqrt(uc * uc + v_off * v_off)
    cap_n = jnp.where(s_c < 0.5 * length, -1.0, 1.0)
    nfb = tuple(jnp.where(good, nrad[i], cap_n * w[i]) for i in range(3))
    rr = jnp.where(good, r, 0.0)
    pfb = tuple(p0[i] + s_c * w[i] + rr * nfb[i] for i in range(3))
    tfb = tau_c + rr * dot3(nfb, cone.d)
    ufb = s_c / jnp.where(length > 0, length, 1.0)
    ax_hit = hit6[N_SPIRAL]
    fb = [jnp.where(ax_hit, x, y) for x, y in zip(fb_ax, (tfb, ufb, *pfb, *nfb))]
    use_fb = hits == 0
    vals = [jnp.where(use_fb & (jnp.arange(k) == 0), x, v) for x, v in zip(fb, vals)]
    valid = hit & ((hits > jnp.arange(k)) | (use_fb & (jnp.arange(k) == 0)))
    depth = jnp.where(use_fb, fb[0], jnp.min(jnp.where(hit_i, tau, jnp.inf)))
    return _pack(hit, hits, frac, depth, valid, vals, tmax)


def _lateral_fractions(k: int) -> np.ndarray:
    """``[k]`` fractions across the band, one per chord point, a Latin-hypercube pairing with
    the along-strand fractions (i + 0.5) / k: point i takes the rank of frac(i / phi) among
    them (k = 4: 0.125, 0.625, 0.375, 0.875), so neighbours along the hair sit far apart
    across it."""
    g = np.mod(np.arange(k) * (0.5 * (math.sqrt(5.0) - 1.0)), 1.0)
    rank = np.argsort(np.argsort(g))
    return ((rank + 0.5) / k).astype(np.float32)


def _chord_points(cone: Cone, p0, r, fr: DiscFrame, k):
    """k shading points spread over the part of the hair the cone's disc covers.

    Why: a thin hair covers a narrow band across the disc and often no spiral ray hits it, so
    the spiral placement shades it at one point, and one shadow ray per light then stands for
    the whole covered part. The shadows other hairs cast on it vary along it at the scale of the
    footprint and, on a straight groom, mostly across it: a neighbour's shadow is a stripe along
    the hair. Points spread both ways average those shadows as the reference's many rays do;
    points along one line of the hair see one stripe or none for the whole fragment (with that
    placement, straight.hair's analytic 4x4 cone had 6.5x the RMS error of this one against
    the 16x16 reference on table2's cpu windows: ``python -m hairjax.bench.cone_budget``).

    In the disc frame (``cone_coverage_analytic``: u along the band, v across, axis at 0) the
    band v in [v_off - r, v_off + r], clipped to the disc, is cut into k equal strips across;
    point i takes strip ``_lateral_fractions(k)[i]``, whose centre line v_i crosses the disc over
    |u| <= h_i = sqrt(R^2 - v_i^2), and sits at the fraction (i + 1/2) / k of that line's overlap
    with the segment's span u in [u0, u0 + L sa] (the segment point nearest the axis when
    rounding leaves it empty), mapped back to s = (u - u0) / sa and lifted onto the cylinder's
    apex-facing side at lateral offset v_i - v_off. End-on (``par``): every point is the facing
    cap's centre, s = s_c.
    Returns the ``[k]`` arrays (t, u, px, py, pz, nx, ny, nz) ``_pack`` takes.
    """
    o, d = cone.o, cone.d
    w, length, sa, b, par, s_c, big_r = fr.w, fr.length, fr.sa, fr.b, fr.par, fr.s_c, fr.big_r
    u0, v_off, nh = fr.u0, fr.v_off, fr.nh
    # lateral positions: the covered band v in [v_off - r, v_off + r] clipped to the disc
    v_n = jnp.clip(0.0, v_off - r, v_off + r)
    v_lo, v_hi = jnp.maximum(v_off - r, -big_r), jnp.minimum(v_off + r, big_r)
    lat = jnp.asarray(_lateral_fractions(k))
    vi = jnp.where(v_lo <= v_hi, v_lo + lat * (v_hi - v_lo), v_n)  # [k]
    h = jnp.sqrt(jnp.maximum((big_r - vi) * (big_r + vi), 0.0))
    seg_lo, seg_hi = u0, u0 + jnp.where(par, 0.0, length * sa)
    lo, hi = jnp.maximum(-h, seg_lo), jnp.minimum(h, seg_hi)
    empty = lo > hi
    mid = jnp.clip(0.0, seg_lo, seg_hi)
    lo, hi = jnp.where(empty, mid, lo), jnp.where(empty, mid, hi)
    frac = (jnp.arange(k, dtype=jnp.float32) + 0.5) / k
    ui = lo + frac * (hi - lo)  # [k]
    s = jnp.where(par, s_c, jnp.clip((ui - u0) / jnp.where(par, 1.0, sa), 0.0, length))
    c = tuple(p0[i] + s * w[i] for i in range(3))  # [k] points on the segment axis
    e = tuple(o[i] - c[i] for i in range(3))  # towards the apex
    ew = dot3(e, w)
    _, n_len, _ = normalize3(tuple(e[i] - ew * w[i] for i in range(3)))
    # end-on, or the apex on the segment's line: no side faces the apex, take the cap
    good = ~par & (n_len > 1e-6 * jnp.abs(ew))
    cap_n = jnp.where(b >= 0, -1.0, 1.0)  # the cap facing the apex
    # The point at lateral offset vi - v_off = r sin(theta) across the hair, on the side facing
    # the apex: c + r (sin(theta) nh + cos(theta) q), q = -(d - (d.w) w) / |d x w| (unit,
    # perpendicular to w and nh), so its disc-frame v is exactly vi.
    sin_t = jnp.clip((vi - v_off) / jnp.where(r > 0, r, 1.0), -1.0, 1.0)
    cos_t = jnp.sqrt(jnp.maximum(1.0 - sin_t * sin_t, 0.0))
    inv_sa = 1.0 / jnp.where(par, 1.0, sa)
    lift = tuple(sin_t * nh[i] - cos_t * (d[i] - b * w[i]) * inv_sa for i in range(3))
    n = tuple(jnp.where(good, lift[i], cap_n * w[i]) for i in range(3))
    rr = jnp.where(good, r, 0.0)
    p = tuple(c[i] + rr * n[i] for i in range(3))
    t = dot3(tuple(p[i] - o[i] for i in range(3)), d)
    u = s / jnp.where(length > 0, length, 1.0)
    return [t, u, *p, *n]

