"""Chord shading points, the coverage mask and the mask composite (cone tracer, beyond the paper).

Oracles: the float64 ray/cylinder test (``hairjax.oracle``) for the mask points, closed forms for
the chord positions and the visibilities of two hairs, and the ray-traced reference end to end.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cone_cases import ANALYTIC, CHORD, MASK, cases, check_points, finite, unit
from test_cone import E2E, e2e_render

from hairjax.config import ConfigError, config_from_dict
from hairjax.geometry.obb import onb
from hairjax.oracle import ray_cylinder_np
from hairjax.renderer.mask import MASK_POINTS, mask_offsets, mask_visibility
from hairjax.renderer.shade import composite
from hairjax.traverse.prims import Prims


def test_chord_points_same_fragment_as_spiral_and_on_the_visible_surface():
    rng = np.random.default_rng(11)
    n = 400
    args = cases(rng, n, rng.uniform(-1.2, 1.2, n), rng.uniform(0.01, 0.5, n),
                 beta=rng.uniform(-0.8, 0.8, n), s0=rng.uniform(-4, 0.5, n),
                 s1=rng.uniform(0.6, 4, n))
    ch, sp = CHORD(*args), ANALYTIC(*args)
    finite(ch)
    hit = np.asarray(ch.hit)
    assert hit.sum() > 100
    # the same fragment: only where it is shaded changes
    np.testing.assert_array_equal(hit, np.asarray(sp.hit))
    np.testing.assert_array_equal(np.asarray(ch.coverage), np.asarray(sp.coverage))
    valid = np.asarray(ch.valid)
    assert valid[hit].all() and not valid[~hit].any()  # every slot of a fragment is a point
    check_points(ch, args, valid)
    o = args[0].astype(np.float64)
    p = np.stack([np.asarray(x) for x in (ch.px, ch.py, ch.pz)], -1)
    nrm = np.stack([np.asarray(x) for x in (ch.nx, ch.ny, ch.nz)], -1)
    assert np.all(np.sum(nrm * (o[:, None] - p), -1)[valid] >= -1e-4)  # faces the apex
    t = np.asarray(ch.t)
    np.testing.assert_allclose(np.asarray(ch.depth)[hit], t[hit].min(1), rtol=1e-6)


def _disc_uv(args, ch):
    """Each chord point's (u, v) in the disc frame (float64): u along the hair from its closest
    point to the axis, v across it (the band's direction d x w), both from the cone axis."""
    o, d, p0, p1 = (args[i].astype(np.float64) for i in (0, 1, 4, 5))
    w = unit(p1 - p0)
    nh = unit(np.cross(d, w))
    p = np.stack([np.asarray(x) for x in (ch.px, ch.py, ch.pz)], -1)
    v = np.sum((p - o[:, None]) * nh[:, None], -1)
    v_off = np.sum((p0 - o) * nh, -1)
    return p, w, v, v_off


def test_chord_points_spread_along_and_across_the_covered_part():
    """A long hair across the disc, perpendicular to the axis, at offset |off| <= r: the band
    v in [off - r, off + r] (clipped to the disc) is split into k = 4 equal strips, one point
    on each (across the hair: ``_lateral_fractions``), and point i sits at the fraction
    (i + 1/2) / 4 of the chord the disc cuts along its strip's line, |u| <= sqrt(R^2 - v^2).
    Why both: shadows of neighbouring hairs fall as stripes along a straight hair, so points
    along one line of it (an earlier placement) saw one stripe or none for the whole fragment,
    a per-strand bias that no rate removed."""
    rng = np.random.default_rng(12)
    n = 64
    tau, tan_a = 100.0, 0.01
    big_r = tau * tan_a
    r = rng.uniform(0.05, 0.4, n) * big_r
    off = rng.uniform(-1, 1, n) * r
    args = cases(rng, n, off, r, tau=tau, tan_a=tan_a)
    ch = CHORD(*args)
    o, d, p0 = (args[i].astype(np.float64) for i in (0, 1, 4))
    p, w, v, v_off = _disc_uv(args, ch)
    v_lo, v_hi = np.maximum(v_off - r, -big_r), np.minimum(v_off + r, big_r)
    lat = np.sort((v - v_lo[:, None]) / (v_hi - v_lo)[:, None], axis=1)
    np.testing.assert_allclose(lat, np.broadcast_to([0.125, 0.375, 0.625, 0.875], (n, 4)),
                               atol=2e-3)
    closest = p0 + np.sum((o + tau * d - p0) * w, -1, keepdims=True) * w
    u = np.sum((p - closest[:, None]) * w[:, None], -1)
    h = np.sqrt(big_r**2 - v**2)
    np.testing.assert_allclose(u / h, np.broadcast_to([-0.75, -0.25, 0.25, 0.75], (n, 4)),
                               atol=5e-3)
    # neighbours along the hair are not neighbours across it
    order = np.argsort(v, axis=1)
    assert np.all(np.abs(np.diff(order, axis=1)) >= 1) and not np.all(order == np.arange(4))
    # a hair ending at the axis: along, its stretch is [0, sqrt(R^2 - v^2)] on each strip
    args = cases(rng, n, np.zeros(n), r, tau=tau, tan_a=tan_a, s0=0.0, s1=4.0)
    ch = CHORD(*args)
    _, _, v, _ = _disc_uv(args, ch)
    s = np.asarray(ch.u) * 4.0  # segment parameter from p0 = the axis
    h = np.sqrt(big_r**2 - v**2)
    np.testing.assert_allclose(s / h, np.broadcast_to([1, 3, 5, 7], (n, 4)) / 8, atol=3e-3)
    # off-centre, the band clipped by the rim on one side
    off = rng.uniform(0.3, 0.95, n) * big_r
    r = 0.1 * big_r * np.ones(n)
    args = cases(rng, n, off, r, tau=tau, tan_a=tan_a)
    ch = CHORD(*args)
    _, _, v, v_off = _disc_uv(args, ch)
    assert np.all(np.abs(v) <= big_r * (1 + 1e-4))
    assert np.all(np.abs(v - v_off[:, None]) <= r[:, None] * (1 + 1e-4))
    s = np.asarray(ch.u) * 8.0 - 4.0
    h = np.sqrt(big_r**2 - v**2)
    np.testing.assert_allclose(s / h, np.broadcast_to([-0.75, -0.25, 0.25, 0.75], (n, 4)),
                               atol=5e-3)


def test_chord_end_on_hair_is_shaded_at_its_cap():
    rng = np.random.default_rng(13)
    args = cases(rng, 8, np.zeros(8), np.full(8, 0.3), beta=np.pi / 2, s0=0.0, s1=2.0)
    ch = CHORD(*args)
    finite(ch)
    assert np.asarray(ch.hit).all()
    d, p0 = (args[i].astype(np.float64) for i in (1, 4))
    p = np.stack([np.asarray(x) for x in (ch.px, ch.py, ch.pz)], -1)
    np.testing.assert_allclose(p, np.broadcast_to(p0[:, None], p.shape), atol=1e-3)
    nrm = np.stack([np.asarray(x) for x in (ch.nx, ch.ny, ch.nz)], -1)
    np.testing.assert_allclose(nrm, np.broadcast_to(-d[:, None], p.shape), atol=1e-5)


def test_chord_needs_analytic_coverage():
    with pytest.raises(ConfigError, match="render.cone_points"):
        config_from_dict({"render": {"cone_points": "chord"}})
    cfg = config_from_dict({"render": {"cone_points": "chord", "coverage": "analytic",
                                       "composite": "mask"}})
    assert (cfg.render.cone_points, cfg.render.composite) == ("chord", "mask")
    with pytest.raises(ConfigError, match="render.composite"):
        config_from_dict({"render": {"composite": "masks"}})


def test_mask_offsets_are_equal_area_rings_in_the_unit_disc():
    off = mask_offsets()
    assert off.shape == (MASK_POINTS, 2) and off.dtype == np.float32
    rho = np.hypot(off[:, 0], off[:, 1])
    np.testing.assert_allclose(rho**2, (np.arange(MASK_POINTS) + 0.5) / MASK_POINTS, rtol=1e-5)
    # no two points coincide, and the quadrants share them out
    dist = np.linalg.norm(off[:, None] - off[None], axis=-1) + np.eye(MASK_POINTS)
    assert dist.min() > 0.1
    quads = np.bincount((off[:, 0] > 0) * 2 + (off[:, 1] > 0), minlength=4)
    assert quads.min() >= MASK_POINTS // 4 - 3


def _mask_rays(o, d, tan_a):
    """float64 directions [n, M, 3] of the mask points' rays (basis ``onb`` as the code)."""
    e1, e2 = (np.stack([np.asarray(c, np.float64) for c in e], -1)
              for e in onb(tuple(jnp.asarray(d[:, k]) for k in range(3))))
    off = mask_offsets().astype(np.float64)
    return d[:, None] + tan_a[:, None, None] * (off[None, :, :1] * e1[:, None]
                                                + off[None, :, 1:] * e2[:, None])


def test_disc_mask_points_are_the_rays_that_hit_the_hair():
    """A mask point is covered exactly when its ray from the apex hits the cylinder (float64
    oracle), except within a rounding margin of the silhouette and near the caps, where the
    orthographic rectangle and the real capped cylinder differ by O(r tan_a)."""
    rng = np.random.default_rng(14)
    n = 300
    args = cases(rng, n, rng.uniform(-1.2, 1.2, n), rng.uniform(0.02, 0.6, n),
                 beta=rng.uniform(-0.5, 0.5, n), s0=rng.uniform(-3, 0.5, n),
                 s1=rng.uniform(0.6, 3, n), end0=False, end1=False)
    o, d, tan_a, _, p0, p1, r = args[:7]
    got = MASK(*args)
    dirs = _mask_rays(o.astype(np.float64), d.astype(np.float64), tan_a.astype(np.float64))
    dn = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    hit, _, _, _ = ray_cylinder_np(np.broadcast_to(o[:, None], dn.shape), dn, p0[:, None],
                                   p1[:, None], r[:, None])
    # each mask ray's closest approach to the hair's axis line: distance and place along it
    w = unit(p1 - p0).astype(np.float64)
    c = np.cross(dn, w[:, None])
    c /= np.linalg.norm(c, axis=-1, keepdims=True)
    rel = p0[:, None] - o[:, None]
    radial = np.abs(np.sum(rel * c, -1))
    # s on the hair where ray and axis line are closest (both unit directions)
    b_ = np.sum(dn * w[:, None], -1)
    e, f = np.sum(dn * rel, -1), np.sum(w[:, None] * rel, -1)
    along = (b_ * e - f) / (1.0 - b_ * b_)
    length = np.linalg.norm(p1 - p0, axis=-1)[:, None]
    # the orthographic rectangle and the perspective rays differ by ~tan_a x (depth range of
    # the hair across the disc) <= 0.01 x 1.5 here: so compare points away from the silhouette
    # (0.03), and from the ends by more than the cap seen at the tilt can reach, r / tan
    tilt = np.abs(b_) / np.sqrt(1.0 - b_ * b_)
    sure = (np.abs(radial - r[:, None]) > 0.03) & \
        (np.minimum(np.abs(along), np.abs(along - length)) > r[:, None] * (1 + tilt) + 0.05)
    assert sure.mean() > 0.6 and hit[sure].sum() > 500, (sure.mean(), hit[sure].sum())
    np.testing.assert_array_equal(np.asarray(got)[sure], hit[sure])
    assert got.sum() > 0 and (~got).sum() > 0


def _two_hair_prims(depths, offsets, radii, tau):
    """Straight hairs across a cone (apex 0, axis +z, tan_a 0.01) perpendicular to it: hair i at
    depth ``depths[i]``, offset ``offsets[i]`` and radius ``radii[i]`` in disc radii."""
    p0, p1, rad = [], [], []
    for z, off, rr in zip(depths, offsets, radii, strict=True):
        big_r = 0.01 * z
        p0.append([-5 * big_r, off * big_r, z])
        p1.append([5 * big_r, off * big_r, z])
        rad.append(rr * big_r)
    f32 = lambda a: jnp.asarray(np.asarray(a, np.float32))
    return Prims(f32(p0), f32(p1), f32(rad), f32(tau), None,
                 ends=jnp.asarray(np.full(len(depths), 3, np.int8)))


HAIRS = 3  # every _vis call: this many hairs and one more slot, so one compile serves them all


def _mask_share(offset, radius):
    """n / M of a hair of ``_two_hair_prims``: the mask points in its band (it spans the disc)."""
    return float(np.mean(np.abs(mask_offsets()[:, 1] - offset) <= radius))


@functools.cache
def _vis(depths, offsets, radii, tau, f=None):
    """Visibilities [HAIRS + 1] of the hairs' fragments in depth order, then empty slots (-1),
    for the hairs' coverages ``f`` (default n / M, their share of the mask's points).

    Fewer hairs than HAIRS: copies of the first one fill the prims, referenced by no slot."""
    n = len(depths)
    if f is None:
        f = tuple(_mask_share(o, r) for o, r in zip(offsets, radii, strict=True))
    pad = lambda a: tuple(a) + (a[0],) * (HAIRS - n)
    prims = _two_hair_prims(pad(depths), pad(offsets), pad(radii), pad(tau))
    o = jnp.zeros((1, 3), jnp.float32)
    d = jnp.asarray([[0.0, 0.0, 1.0]], jnp.float32)
    prim = jnp.asarray([list(range(n)) + [-1] * (HAIRS + 1 - n)], jnp.int32)
    cov = jnp.asarray([list(f) + [0.0] * (HAIRS + 1 - n)], jnp.float32)
    return np.asarray(jax.jit(mask_visibility)(prims, o, d, jnp.full((1,), 0.01), prim, cov))[0]


def test_mask_visibility_tells_behind_from_side_by_side():
    """Two equal hairs at depths 10 and 20, each of coverage f = its share of the mask points.
    Behind (the same place in the disc): the back one sees exactly the front one's
    transparency. Side by side: it is fully visible. AT would give both 1 - f (1 - tau)."""
    tau = (0.25, 0.5)
    vis = _vis((10.0, 20.0), (0.3, 0.3), (0.2, 0.2), tau)
    assert vis.shape == (HAIRS + 1,)
    np.testing.assert_allclose(vis, [1.0, 0.25, 0.0, 0.0], atol=1e-6)
    vis = _vis((10.0, 20.0), (0.3, -0.3), (0.2, 0.2), tau)
    np.testing.assert_allclose(vis, [1.0, 1.0, 0.0, 0.0], atol=1e-6)
    # half behind: a wide front hair over both mask rows of a thin back one, then three hairs
    vis = _vis((10.0, 20.0, 30.0), (0.0, 0.0, 0.0), (1.0, 0.2, 0.2), (0.5, 0.5, 0.5))
    np.testing.assert_allclose(vis, [1.0, 0.5, 0.25, 0.0], atol=1e-6)


def test_mask_visibility_of_a_hair_between_the_points_is_the_mean():
    """A hair too thin to cover any mask point takes the mean over all points (AT's
    assumption): behind a front hair covering n of the M points, 1 - n/M (1 - tau)."""
    off = mask_offsets()
    prims_cover = None
    # find a thin back hair's offset that falls between the points' rows
    for v in np.linspace(-0.9, 0.9, 181):
        if np.min(np.abs(off[:, 1] - v)) > 0.004:
            prims_cover = v
            break
    assert prims_cover is not None
    vis = _vis((10.0, 20.0), (0.0, float(prims_cover)), (0.35, 0.001), (0.0, 0.5))
    covered = np.sum(np.abs(off[:, 1]) <= 0.35)
    np.testing.assert_allclose(vis[:2], [1.0, 1.0 - covered / MASK_POINTS], atol=1e-6)


def test_a_fragment_dims_the_points_behind_it_by_its_analytic_coverage():
    """A fragment's attenuation over the mask is AT's mean, f (1 - tau), whatever its point
    count n: on its n points up to 1 - tau each, the rest spread over the others. A wide back
    hair (every point) then sees 1 - f (1 - tau), as AT gives; a back hair on the front one's
    points or beside them sees where that attenuation went."""
    wide, front = (0.0, 2.0), (0.3, 0.1)  # offset, radius in disc radii
    share = _mask_share(*front)
    assert 0.0 < share < 0.5
    tau = (0.25, 0.5)
    for f in (0.0, 0.05, share / 2, share, 2 * share, 0.9):
        vis = _vis((10.0, 20.0), (front[0], wide[0]), (front[1], wide[1]), tau, (f, 1.0))
        np.testing.assert_allclose(vis[:2], [1.0, 1.0 - f * (1.0 - tau[0])], atol=1e-5)
    # a thin hair between the points (n = 0) still hides AT's share of what is behind it
    between = next(v for v in np.linspace(-0.9, 0.9, 181)
                   if np.min(np.abs(mask_offsets()[:, 1] - v)) > 0.004)
    vis = _vis((10.0, 20.0), (float(between), wide[0]), (0.001, wide[1]), tau, (0.2, 1.0))
    np.testing.assert_allclose(vis[1], 1.0 - 0.2 * 0.75, atol=1e-5)
    # behind the front hair's own points: dimmed by min(f / share, 1) (1 - tau); beside them
    # (its offset mirrored) by the rest, (f - share) / (1 - share) (1 - tau) where f > share
    m = MASK_POINTS
    n = round(share * m)
    for f, on in ((share / 2, 0.5), (2 * share, 1.0)):
        off = max(f * m - n, 0.0) / (m - n)
        behind = _vis((10.0, 20.0), (front[0], front[0]), (front[1], front[1]), tau, (f, share))
        np.testing.assert_allclose(behind[1], 1.0 - on * 0.75, atol=1e-5)
        beside = _vis((10.0, 20.0), (front[0], -0.7), (front[1], 0.05), tau,
                      (f, _mask_share(-0.7, 0.05)))
        assert _mask_share(-0.7, 0.05) > 0
        np.testing.assert_allclose(beside[1], 1.0 - off * 0.75, atol=1e-5)


def test_composite_normalize_makes_colour_weights_sum_to_alpha():
    colors = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 1.0], [9.0, 9.0, 9.0]], np.float32)
    alphas = np.array([0.4, 0.3, 0.0], np.float32)
    vis = np.array([1.0, 0.5, 0.1], np.float32)
    bg = np.array([0.2, 0.2, 0.2], np.float32)
    plain = np.asarray(composite(colors, alphas, vis, bg, 0.3))
    np.testing.assert_allclose(plain, 0.4 * colors[0] + 0.15 * colors[1] + 0.3 * bg, rtol=1e-6)
    norm = np.asarray(composite(colors, alphas, vis, bg, 0.3, normalize=True))
    scale = 0.7 / 0.55
    np.testing.assert_allclose(norm, scale * (0.4 * colors[0] + 0.15 * colors[1]) + 0.3 * bg,
                               rtol=1e-6)
    # nothing to scale: unchanged, finite
    zero = np.asarray(composite(colors, np.zeros(3, np.float32), vis, bg, 1.0, normalize=True))
    np.testing.assert_allclose(zero, bg)


def _mad(a, b):
    return float(np.abs(np.clip(a, 0, 1) - np.clip(b, 0, 1)).mean())


@pytest.mark.slow  # fast: the five-ray composite below, mask_visibility and chord points alone
def test_mask_composite_and_chord_points_end_to_end():
    """Against the 8x8 ray-traced render of test_cone's scene: the mask composite keeps AT's
    alpha bit for bit (it only reweights colours), and with or without chord points stays as
    close to the reference as the paper's composite."""
    ref = e2e_render(method="ray", rate=8)
    base = {"method": "cone", "rate": 2, "coverage": "analytic", "cutoff": "exact",
            "fragments": 16, "at_nodes": 16}
    at = e2e_render(**base)
    mask = e2e_render(**base, composite="mask")
    both = e2e_render(**base, composite="mask", cone_points="chord")
    np.testing.assert_array_equal(at.alpha, mask.alpha)
    # chord points move each fragment's depth (its nearest point), so AT compresses and the
    # exact cut-off culls slightly differently: alpha changes a little, not systematically
    assert np.abs(at.alpha - both.alpha).mean() < 0.01
    assert not np.array_equal(at.image, mask.image)
    for out in (mask, both):
        assert np.isfinite(out.image).all()
    errs = [_mad(x.image, ref.image) for x in (at, mask, both)]
    assert max(errs) < 0.025, errs
    assert errs[2] <= errs[0] * 1.1, errs
    # chord points: every fragment shaded at 4 points, so at least as many shadow rays
    assert both.counters["shadow_rays"] >= at.counters["shadow_rays"]
    assert E2E["image"]["width"] == at.image.shape[1]


def _frag_vis_checks(v, prim):
    """What a cone's mask visibilities [S, K] of its fragments ``prim`` [S, K] must satisfy."""
    ok = prim >= 0
    assert v.shape == ok.shape and np.all(v[~ok] == 0)
    assert ok.sum() > 100 and np.all((v >= 0) & (v <= 1))
    np.testing.assert_array_equal(v[ok[:, 0], 0], 1.0)  # nothing in front of the nearest
    assert v[ok].min() < 0.9


def _frag_vis_pass():
    """The whole 32x32 image of test_cone's end-to-end scene, one cone per pixel: the trace
    pass's inputs and the pass for a composite."""
    from test_cone import e2e_scene

    from hairjax.renderer.conetrace import cone_trace_fn

    scene = e2e_scene()
    px = jnp.arange(1024, dtype=jnp.int32) % 32
    py = jnp.arange(1024, dtype=jnp.int32) // 32
    args = (scene.tree, scene.prims, scene.camera, px, py, jnp.zeros_like(px), jnp.int32(1),
            jnp.int32(0))

    def trace(comp):
        return cone_trace_fn(config_from_dict({**E2E, "render": {
            "method": "cone", "rate": 1, "coverage": "analytic", "composite": comp}}))

    return args, trace


def test_frag_vis_only_when_the_mask_composite_is_asked_for():
    # the pass's output structure needs no compile (eval_shape traces only); the values are
    # checked on real fragments below and, through the pass itself, by the slow test after it
    args, trace = _frag_vis_pass()
    for comp, present in (("at", False), ("mask", True)):
        frags = jax.eval_shape(trace(comp), *args)
        assert (frags.frag_vis is not None) is present
        if present:
            assert frags.frag_vis.shape == frags.frag_prim.shape
            assert frags.frag_vis.dtype == jnp.float32


def test_mask_visibility_of_the_cone_walks_fragments():
    """mask_visibility (what the trace pass fills frag_vis with) of test_cone's cone walk."""
    from test_cone import cone_walk, scene

    _, prims, _, (o, d, tan) = scene()
    walk = cone_walk("aabb", "analytic")
    prim = walk.frag_prim
    f = np.where(np.asarray(prim) >= 0, np.asarray(walk.frag_f), 0.0).astype(np.float32)
    v = np.asarray(jax.jit(mask_visibility)(prims, jnp.asarray(o), jnp.asarray(d),
                                            jnp.asarray(tan), jnp.asarray(prim), jnp.asarray(f)))
    _frag_vis_checks(v, prim)


# slow (a compile of the whole trace pass): test_frag_vis_only_when_the_mask_composite_is_asked_for
# checks its output structure, test_mask_visibility_of_the_cone_walks_fragments the values of
# the function it calls, test_mask_composite_works_with_the_five_ray_coverage_too its use
@pytest.mark.slow
def test_frag_vis_values_of_the_trace_pass():
    args, trace = _frag_vis_pass()
    frags = trace("mask")(*args)
    _frag_vis_checks(np.asarray(frags.frag_vis), np.asarray(frags.frag_prim))


# slow: the mask reads only the segment geometry, whatever the coverage; the fast twin is
# test_mask_composite_and_chord_points_end_to_end (the same composite through the render)
@pytest.mark.slow
def test_mask_composite_works_with_the_five_ray_coverage_too():
    """The mask reads only the segment geometry, so it composites rays5 fragments as well; the
    alpha is again AT's, bit for bit."""
    at = e2e_render(method="cone", rate=2, coverage="rays5")
    mask = e2e_render(method="cone", rate=2, coverage="rays5", composite="mask")
    np.testing.assert_array_equal(at.alpha, mask.alpha)
    assert np.isfinite(mask.image).all() and not np.array_equal(at.image, mask.image)
