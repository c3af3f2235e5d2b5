"""Shadow rays through the light grid (hairjax.shadows.grid): every texel's list holds
each segment whose shadow meets it (float64 brute force over all (segment, texel) pairs), and
the transmittance is the BVH any-hit walk's and the float64 oracle's."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_traverse import E, scene
from tiny import cfg

from hairjax.errors import ConfigError
from hairjax.geometry.lights import Lights
from hairjax.oracle import all_hits_np
from hairjax.renderer import driver
from hairjax.shadows import grid as lg
from hairjax.shadows.grid import prepare_grid
from hairjax.traverse.anyhit import shadow_kernel_of
from hairjax.traverse.closest import FAR
from hairjax.traverse.pool import run_pool

# Two travel directions: straight down (a quarter of the scene's segments lie along it, so
# their shadows are points) and a diagonal.
TRAVELS = ([0.0, 0.0, -1.0], [0.3, -0.8, -0.5])
RES = 16  # texels per axis of the brute-force grid


def lights():
    vec = np.asarray(TRAVELS, np.float32)
    n = len(TRAVELS)
    return Lights(jnp.zeros(n, bool), jnp.asarray(vec), jnp.ones((n, 3), jnp.float32))


def shifted(prims, offset):
    """The scene's segments moved by ``offset``: far from the origin, float32 keeps ~3 digits
    of a hair's radius."""
    off = jnp.asarray(offset, jnp.float32)
    return dataclasses.replace(prims, p0=prims.p0 + off[None], p1=prims.p1 + off[None])


@functools.cache
def grid(r=RES, offset=(0.0, 0.0, 0.0), packed=None):
    _, prims, *_ = scene()
    prims = shifted(prims, offset)
    n = int(jnp.max(lg.count_entries(prims, lights(), r)))
    return prims, lg.build_grid(prims, lights(), r=r, capacity=lg.grid_capacity(n),
                                packed=packed)


def _point_box(p, lo, hi):
    return np.hypot(*np.maximum(np.maximum(lo - p, 0.0), p - hi).T)


def _segment_box_distance(a, b, lo, hi):
    """[T] float64 distance from the 2D segment a -> b to each box [lo, hi] ([T, 2] each): 0
    where the segment crosses the box (Liang-Barsky), else attained at a vertex of one of the
    two (an end of the segment, or a corner of the box)."""
    d = b - a
    t0, t1 = np.zeros(len(lo)), np.ones(len(lo))
    for k in range(2):
        if abs(d[k]) < 1e-300:
            out = (a[k] < lo[:, k]) | (a[k] > hi[:, k])
            t0, t1 = np.where(out, 1.0, t0), np.where(out, 0.0, t1)
            continue
        ta, tb = (lo[:, k] - a[k]) / d[k], (hi[:, k] - a[k]) / d[k]
        t0, t1 = np.maximum(t0, np.minimum(ta, tb)), np.minimum(t1, np.maximum(ta, tb))
    best = np.minimum(_point_box(a, lo, hi), _point_box(b, lo, hi))
    for corner in (lo, hi, np.stack([lo[:, 0], hi[:, 1]], 1), np.stack([hi[:, 0], lo[:, 1]], 1)):
        t = np.clip(((corner - a) @ d) / max(d @ d, 1e-300), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(a + t[:, None] * d - corner).T))
    return np.where(t0 <= t1, 0.0, best)


@pytest.mark.parametrize(("offset", "packed"), [((0.0, 0.0, 0.0), None),
                                               ((0.0, 0.0, 0.0), False),
                                               ((1.0e4, -2.0e4, 3.0e4), None)])
def test_lists_hold_every_segment_whose_shadow_meets_the_texel(offset, packed):
    """Both sorts: (texel, depth rank) keys alone (``packs``: 300 segments fit) and (texel,
    depth bin) keys with the segment as payload."""
    assert lg.packs(RES, E)
    prims, g = grid(RES, offset, packed)
    # the float32 segments the grid was built from, in float64
    p0, p1, rad = (np.asarray(a, np.float64) for a in (prims.p0, prims.p1, prims.radius))
    scale = np.abs(np.concatenate([p0, p1])).max()
    rho = rad * (1 + 1e-4) + lg.COORD_MARGIN * scale
    iu, iv = np.meshgrid(np.arange(RES), np.arange(RES), indexing="ij")
    cells = np.stack([iu.ravel(), iv.ravel()], 1).astype(np.float64)  # texel t = iu * R + iv
    for j in range(len(TRAVELS)):
        axes, origin, cell = (np.asarray(a, np.float64) for a in g.frame.light(j))
        start = np.asarray(g.start[j])
        prim, near_e = np.asarray(g.prim[j]), np.asarray(g.near[j])
        assert np.isfinite(near_e[: start[-1]]).all() and np.isinf(near_e[start[-1]:]).all()
        a = (p0 @ axes.T - origin) / cell  # [E, 3] texel units, depth in extents
        z = (p1 @ axes.T - origin) / cell
        du = cell[:2]  # distances in world units: the texels need not be square
        diag = np.hypot(du[0], du[1])
        texel = np.repeat(np.arange(RES * RES), np.diff(start))
        listed = 0
        for e in range(E):
            dist = _segment_box_distance(a[e, :2] * du, z[e, :2] * du, cells * du,
                                         (cells + 1.0) * du)
            must = np.flatnonzero(dist < rad[e] * (1 - 1e-3))
            mine = texel[prim[: start[-1]] == e]
            assert set(must) <= set(mine), (j, e)  # conservative: no hit can be missed
            # and not much more: the rho-square's corners and one texel of slope
            assert (dist[mine] <= np.sqrt(2.0) * rho[e] + diag * 1.01).all(), (j, e)
            listed += len(mine)
            # an entry's depth is at or in front of its capsule's nearest depth
            near = min(a[e, 2], z[e, 2]) - rad[e] / cell[2]
            assert (near_e[: start[-1]][prim[: start[-1]] == e] <= near + 1e-6).all()
        assert listed == start[-1]
        for t in range(RES * RES):  # within each texel, front to back
            assert (np.diff(near_e[start[t]:start[t + 1]]) >= 0).all()


def _rays(n=256, seed=7):
    """Shadow-ray origins: half on segment surfaces (the own segment skipped, as a shading
    point's), half anywhere in the scene's box (no skip)."""
    _, _, (p0, p1, rad, _), _, _ = scene()
    rng = np.random.default_rng(seed)
    seg = rng.integers(0, E, n // 2)
    t = rng.random(n // 2)[:, None]
    axis = p1[seg] - p0[seg]
    side = np.cross(axis, rng.normal(size=(n // 2, 3)))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    on = p0[seg] + t * axis + 0.999 * rad[seg, None] * side
    free = rng.random((n - n // 2, 3))
    o = np.concatenate([on, free]).astype(np.float32)
    skip = np.concatenate([seg, np.full(n - n // 2, -1)]).astype(np.int32)
    return o, skip


@functools.cache
def _walks(threshold, offset=(0.0, 0.0, 0.0), packed=None):
    """(grid, BVH) transmittance [NL, n] of ``_rays`` towards each light."""
    trees, _, _, _, _ = scene()
    prims, g = grid(64, offset, packed)
    o, skip = _rays()
    o = o + np.asarray(offset, np.float32)
    n = o.shape[0]
    out = []
    for j, travel in enumerate(TRAVELS):
        d = -np.asarray(travel, np.float32) / np.linalg.norm(travel)
        oo, dd = jnp.asarray(o), jnp.asarray(np.broadcast_to(d, o.shape).copy())
        tmax, sk = jnp.full(n, FAR, jnp.float32), jnp.asarray(skip)

        def ray_of(i, oo=oo, dd=dd, tmax=tmax, sk=sk):
            return oo[i], dd[i], tmax[i], sk[i]

        grid_res, _ = run_pool(lg.shadow_kernel_of(g, prims, ray_of, lambda i, j=j: j,
                                                   threshold=threshold), n, n, lanes=64,
                               refill_every=1)
        if offset == (0.0, 0.0, 0.0):
            tree = trees["aabb"]
        else:  # the BVH of the moved segments
            from hairjax.bvh import build, layout

            a, b = np.asarray(prims.p0), np.asarray(prims.p1)
            r = np.asarray(prims.radius)[:, None]
            tree = layout.thread(build.build(np.minimum(a, b) - r, np.maximum(a, b) + r,
                                             0.5 * (a + b)))
        bvh_res, _ = run_pool(shadow_kernel_of(tree, prims, ray_of, threshold=threshold), n, n,
                              lanes=64, refill_every=1)
        out.append((np.asarray(grid_res["trans"]), np.asarray(bvh_res["trans"]),
                    np.asarray(grid_res["tests"])))
    return out


def test_transmittance_is_the_bvh_walks_and_the_oracles():
    _, _, (p0, p1, rad, tau), _, _ = scene()
    o, skip = _rays()
    lit = shadowed = 0
    for j, (got, bvh, tests) in enumerate(_walks(0.0)):
        d = -np.asarray(TRAVELS[j], np.float64) / np.linalg.norm(TRAVELS[j])
        want = np.ones(o.shape[0])
        for i in range(o.shape[0]):
            _, idx = all_hits_np(o[i].astype(np.float64), d, p0, p1, rad)
            want[i] = np.prod(tau[idx[idx != skip[i]]].astype(np.float64))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(got, bvh, rtol=1e-6, atol=0)  # the same hits
        assert (tests[:, 0] == 0).all() and (tests[:, 1] > 0).any()
        lit += (got == 1).sum()
        shadowed += (got < 0.5).sum()
    assert lit > 20 and shadowed > 20  # rays that reach the light and rays well in shadow
    # the depth-bin sort stops on its bins' front edges: the same hits
    for (got, _, _), (other, _, _) in zip(_walks(0.0), _walks(0.0, packed=False)):
        np.testing.assert_array_equal(other, got)


def test_threshold_stop_and_a_scene_far_from_the_origin():
    """With the threshold the two walks count the hits in different orders, so below it they may
    differ; above it they agree. Far from the origin the lists stay conservative: the grid's
    transmittance is the BVH walk's of the same float32 segments."""
    for got, bvh, _ in _walks(0.05):
        both = (got >= 0.05) & (bvh >= 0.05)
        np.testing.assert_array_equal(got >= 0.05, bvh >= 0.05)
        np.testing.assert_allclose(got[both], bvh[both], rtol=1e-6)
        assert (~both).sum() > 5
    far = _walks(0.0, (1.0e4, -2.0e4, 3.0e4))
    for got, bvh, _ in far:
        np.testing.assert_allclose(got, bvh, rtol=1e-6, atol=0)
        assert (got < 1).sum() > 20


def test_auto_resolution_is_the_finest_within_the_candidate_budget():
    _, prims, *_ = scene()
    counts = np.asarray(lg.count_entries_at(prims, lights(), jnp.asarray(lg.RESOLUTIONS)))
    for k, res in enumerate(lg.RESOLUTIONS):  # the one pass is the per-resolution count's
        np.testing.assert_array_equal(counts[k], lg.count_entries(prims, lights(), res))
    r = lg.auto_resolution(counts, E)
    k = lg.RESOLUTIONS.index(r)
    assert 0 < k < len(lg.RESOLUTIONS) - 1  # the choice is at neither end here
    assert counts[k].max() <= lg.AUTO_CANDIDATES * E < counts[k + 1].max()
    assert lg.auto_resolution(counts * 0, E) == 1024
    assert lg.auto_resolution(counts * 0 + 10**9, E) == 16
    # keys that do not pack (texel, rank) into 32 bits sort with a payload, ~6x the cost per
    # entry: half the candidates are allowed there
    big = 1 << 22
    assert lg.packs(16, big) and not lg.packs(32, big)
    n = len(lg.RESOLUTIONS)
    assert lg.auto_resolution(np.full((n, 2), 15 * big), big) == 16
    assert lg.auto_resolution(np.full((n, 2), 10 * big), big) == 1024


def test_grid_render_is_the_bvh_render_and_errors():
    """End to end on the tiny scene: the same image, no node tests, the same shadow rays; a
    point light, and a grid over the memory budget, are one-line config errors."""
    scene_ = driver.prepare(cfg())
    bvh = driver.render(cfg(shadow_rays="bvh"), scene_)
    got = driver.render(cfg(shadow_rays="grid"), scene_)
    assert (bvh.shadows["kind"], got.shadows["kind"]) == ("bvh", "grid")
    np.testing.assert_allclose(got.image, bvh.image, rtol=0, atol=1e-6)
    assert got.counters["shadow_node_tests"] == 0 < bvh.counters["shadow_node_tests"]
    assert got.counters["shadow_rays"] == bvh.counters["shadow_rays"]
    counts = lg.count_entries_at(scene_.prims, scene_.lights, jnp.asarray(lg.RESOLUTIONS))
    assert got.shadows["resolution"] == lg.auto_resolution(
        np.asarray(counts), scene_.prims.p0.shape[0])
    assert got.shadows["bytes"] > 0 and bvh.shadows["bytes"] == 0
    from hairjax.config import config_from_dict

    raw = {"name": "p", "scene": {"procedural": "straight", "scale": 0.02},
           "render": {"shadow_rays": "grid"},
           "lights": [{"kind": "point", "position": [0.0, 1.0, 0.0]}]}
    with pytest.raises(ConfigError, match=r"lights\.0\.kind.*shadow_rays = \"grid\""):
        config_from_dict(raw)
    with pytest.raises(ConfigError, match=r"render\.shadow_rays"):
        cfg(shadow_rays="octree")
    # "auto" (the default) never errs: the grid where every light is directional, else the BVH
    # resolved when the config loads, so the config (and a render's JSON) names the walk
    assert cfg().shadow_source == "grid" and cfg().render.shadow_rays == "grid"
    raw["render"] = {}
    point = config_from_dict(raw)
    assert point.shadow_source == "bvh" and point.render.shadow_rays == "bvh"
    assert config_from_dict(point.to_dict()).render.shadow_rays == "bvh"  # a fixed point
    for shadows in ("volume", "avsm"):
        assert cfg(shadows=shadows).shadow_source == shadows
    with pytest.raises(ConfigError, match=r"render\.light_grid: a 2048 x 2048 light grid needs"):
        prepare_grid(scene_.prims, scene_.lights, 2048, 1)


def test_kernel_result_does_not_depend_on_the_pool():
    """Lanes and refills only schedule: a pool of 3 lanes refilled every 2 steps gives the
    64-lane pool's transmittance bit for bit."""
    prims, g = grid(64)
    o, skip = _rays()
    n = o.shape[0]
    d = jnp.asarray(np.broadcast_to(np.float32([0.0, 0.0, 1.0]), o.shape).copy())
    oo, sk, tmax = jnp.asarray(o), jnp.asarray(skip), jnp.full(n, FAR, jnp.float32)

    def ray_of(i):
        return oo[i], d[i], tmax[i], sk[i]

    kern = lg.shadow_kernel_of(g, prims, ray_of, lambda i: 0, threshold=0.05)
    a, _ = run_pool(kern, n, n, lanes=64, refill_every=1)
    b, _ = run_pool(kern, n, n, lanes=3, refill_every=2)
    np.testing.assert_array_equal(np.asarray(a["trans"]), np.asarray(b["trans"]))
    jax.block_until_ready(b)


def test_depth_stop_skips_only_hair_behind_the_origin():
    """A ray stops at its texel's first entry of a later depth bin than its origin's. Points
    inside a thin hair, within one bin (1/512 of the depth extent at 2048 texels) of its nearest
    depth, still count it and never test the hair behind them; points below both see both."""
    xs = np.linspace(-0.4, 0.4, 9)
    p0 = np.float32([[-0.5, 0.0, 0.0], [-0.5, 0.0, -1.0]])  # a thin hair, and one far below it
    p1 = np.float32([[0.5, 0.0, 0.0], [0.5, 0.0, -1.0]])
    rad = np.float32([5e-4, 5e-4])
    from hairjax.traverse.prims import Prims

    prims = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(rad), jnp.float32([0.5, 0.5]),
                  None)
    light = Lights(jnp.zeros(1, bool), jnp.float32([[0.0, 0.0, -1.0]]), jnp.ones((1, 3)))
    n = int(jnp.max(lg.count_entries(prims, light, 2048)))
    g = lg.build_grid(prims, light, r=2048, capacity=lg.grid_capacity(n))
    zs = np.linspace(-4e-4, 4e-4, 9)  # inside the hair, from its bottom to its top
    o = np.float32([[x, 0.0, z] for x in xs for z in zs] + [[x, 0.0, -1.5] for x in xs])
    oo = jnp.asarray(o)
    up = jnp.float32([0.0, 0.0, 1.0])

    def ray_of(i):
        return oo[i], up, jnp.float32(FAR), jnp.int32(-1)

    res, _ = run_pool(lg.shadow_kernel_of(g, prims, ray_of, lambda i: 0, threshold=0.0),
                      o.shape[0], o.shape[0], lanes=16, refill_every=1)
    trans, tests = np.asarray(res["trans"]), np.asarray(res["tests"][:, 1])
    inside = len(xs) * len(zs)
    np.testing.assert_array_equal(trans[:inside], 0.5)  # the hair counted, never the far one
    assert (tests[:inside] == 1).all()
    np.testing.assert_array_equal(trans[inside:], 0.25)  # below both: both in front
