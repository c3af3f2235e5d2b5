"""shadows = "avsm": the adaptive volumetric shadow maps against a float64 light-space integral,
the lookup filter on a synthetic map with a known answer, the own-segment exclusion, the config
and an end-to-end render."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny import cfg

from hairjax import oracle
from hairjax.config import LightConfig
from hairjax.errors import ConfigError
from hairjax.geometry.lights import Lights
from hairjax.hair import Segments
from hairjax.renderer import driver
from hairjax.shadows import LightFrame, TransmitOptions, avsm, avsm_build
from hairjax.traverse.prims import Prims
from tests.test_volume_shadows import LOOKUP_ROWS, TILTED, pad_rows, random_slab, strands


def maps_of(seg, travel, r, nodes):
    prims = Prims.from_segments(seg)
    lights = Lights.from_config([LightConfig(direction=t) for t in travel])
    maps, _ = avsm_build.prepare_maps(prims, lights, r, nodes)
    return prims, maps


def lookup(prims, maps, pts, prim, ok=None):
    """[P, NL] map transmittance at points [P, 3] lying on segments ``prim`` [P], those where
    ``ok`` (default: all) selected (padded to LOOKUP_ROWS unselected points: one compiled lookup
    per map and scene shape)."""
    p = len(pts)
    pts, prim, ok = pad_rows(pts, prim, np.ones(p, bool) if ok is None else ok, LOOKUP_ROWS)
    tr, counts = jax.jit(maps.transmit, static_argnames=("opts",))(
        prims, None, jnp.asarray(pts, jnp.float32), jnp.asarray(prim, jnp.int32),
        jnp.asarray(ok), opts=TransmitOptions())
    assert not np.asarray(counts).any()  # no shadow rays
    return np.asarray(tr)[:p]


@functools.cache
def sparse_scene():
    """8 hairs along x, one per texel row of an 8 x 8 map (y = -0.875 + 0.25 k, r = 0.03), at
    random z, tau = 0.4. One hair per texel column: the texel's exact average is then the
    product the map keeps (hairs side by side in one texel block more than the product; that
    assumption is the map's, as in ``hairjax.shadows.volume``)."""
    rng = np.random.default_rng(3)
    return strands(-0.875 + 0.25 * np.arange(8), rng.uniform(-0.5, 0.5, 8), 0.03, 0.4, segs=3,
                   x=(-1.0, 1.0))


@pytest.mark.parametrize("travel", [(0.0, 0.0, -1.0), (0.4, 0.0, -1.0)])
def test_curves_match_the_float64_light_space_integral(travel):
    """Every texel's curve against the float64 average, over 200 x 16 rays across the texel's
    square, of the product of the transparencies they cross in front of a depth
    (``oracle.ray_cylinder_np``), at 7 depths (texels with their hair at that depth left out):
    within 0.012 everywhere, 0.006 on average (measured 0.0065 / 0.0028 straight down, 0.0084
    / 0.0045 tilted: the rays sample the ends and joints to ~0.004, a hair's width to ~0.001,
    and the map multiplies the two pieces at a joint). The tilted light slopes every segment
    in depth."""
    seg = sparse_scene()
    _, maps = maps_of(seg, [travel], 8, 16)
    axes, origin, cell = (np.asarray(a[0], np.float64) for a in (
        maps.frame.axes, maps.frame.origin, maps.frame.cell))
    r, mu, mv = 8, 200, 16  # rays per texel across u (across the hairs: u = y) and along v
    iu, iv, su, sv = np.meshgrid(np.arange(r), np.arange(r), (np.arange(mu) + 0.5) / mu,
                                 (np.arange(mv) + 0.5) / mv, indexing="ij")
    u = origin[0] + (iu + su) * cell[0]
    v = origin[1] + (iv + sv) * cell[1]
    o = (u[..., None] * axes[0] + v[..., None] * axes[1] + origin[2] * axes[2]).reshape(-1, 3)
    hit, t, _, _ = oracle.ray_cylinder_np(o[:, None, :], axes[2], seg.p0, seg.p1, seg.radius,
                                          0.0, np.inf)  # [R R M M, E]: entry t = depth
    zs = np.linspace(0.1, 1.0, 7) * float(cell[2])
    depth, trans = np.asarray(maps.depth[0]), np.asarray(maps.trans[0])
    assert (np.sort(depth, axis=-1) == depth).all()
    for z in zs:
        exact = (0.4 ** (hit & (t < z)).sum(axis=1)).reshape(r, r, mu * mv).mean(axis=-1)
        got = np.asarray(jax.vmap(jax.vmap(avsm.curve_at, in_axes=(0, 0, None)),
                                  in_axes=(0, 0, None))(depth, trans, np.float32(z)))
        # texels whose hair is within 2 r of z (its surface vs its axis) are left out
        near = (hit & (np.abs(t - z) < 2 * 0.03 + 0.02)).reshape(r, r, -1).any(axis=-1)
        assert near.mean() < 0.5
        err = np.abs(got - exact)[~near]
        assert err.max() < 0.012 and err.mean() < 0.006, (z, err.max(), err.mean())
    assert exact.min() < 0.9  # the last depth: every hair in front, the texels shadowed


def test_compression_keeps_the_total_and_bounds_the_curve():
    """On the 400-hair random slab (many hairs per texel), 2 nodes per texel keep the light
    behind the hair (the last node) of the 32-node map within 1e-5, and the compressed curve
    stays close to it on average over depth, though it differs."""
    seg = random_slab()
    _, full = maps_of(seg, [(0.0, 0.0, -1.0)], 8, 32)
    _, small = maps_of(seg, [(0.0, 0.0, -1.0)], 8, 2)
    np.testing.assert_allclose(small.trans[..., -1], full.trans[..., -1], atol=1e-5)
    assert np.isfinite(np.asarray(full.depth[..., 2])).all()  # > 2 fragments in every texel
    zs = np.linspace(0, float(full.frame.cell[0, 2]), 200, dtype=np.float32)
    curve = jax.vmap(jax.vmap(jax.vmap(avsm.curve_at, in_axes=(0, 0, None)),
                              in_axes=(0, 0, None)), in_axes=(None, None, 0))
    a = np.asarray(curve(full.depth[0], full.trans[0], zs))
    b = np.asarray(curve(small.depth[0], small.trans[0], zs))
    # AT's bound on the area between the curves: (fragments - K) span / (K + 1) per texel;
    # here 2 nodes for ~10 hairs per texel: 0.14 from the 32-node curve on average over depth
    assert np.abs(a - b).mean() < 0.2 and (a != b).any()


def test_lookup_filter_on_a_synthetic_map():
    """A 4 x 4 map with texel (i, j)'s curve: 1 in front of depth 1, then L(i, j) = 0.9 - 0.1 i
    - 0.05 j, then L / 2 behind depth 2. Bilinear across texels reproduces the linear L exactly
    between the texel centres, the edge texels' values beyond them; the steps are at the node
    depths."""
    r = 4
    i, j = np.meshgrid(np.arange(r), np.arange(r), indexing="ij")
    lin = 0.9 - 0.1 * i - 0.05 * j
    maps = avsm.ShadowMaps(
        frame=LightFrame(axes=jnp.eye(3, dtype=jnp.float32)[None],
                         origin=jnp.zeros((1, 3), jnp.float32),
                         cell=jnp.asarray([[1.0, 1.0, 3.0]], jnp.float32)),
        depth=jnp.asarray(np.broadcast_to([1.0, 2.0], (1, r, r, 2)), jnp.float32),
        trans=jnp.asarray(np.stack([lin, lin / 2], -1)[None], jnp.float32),
        counts=jnp.zeros((2,), jnp.int32))
    far = strands([50.0], [50.0], 0.01, 0.5, segs=1)  # the points' "own" hair: in no texel
    prims = Prims.from_segments(far)
    rng = np.random.default_rng(0)
    uv = rng.uniform(0.5, 3.5, (40, 2))  # between the outer texel centres
    want = 0.9 - 0.1 * (uv[:, 0] - 0.5) - 0.05 * (uv[:, 1] - 0.5)
    for z, scale in ((0.5, None), (1.5, 1.0), (2.5, 0.5)):
        pts = np.concatenate([uv, np.full((40, 1), z)], -1)
        got = lookup(prims, maps, pts, np.zeros(40))[:, 0]
        np.testing.assert_allclose(got, 1.0 if scale is None else scale * want, atol=1e-6)
    edge = lookup(prims, maps, [[-2.0, 0.2, 1.5], [9.0, 9.0, 1.5]], [0, 0])[:, 0]
    np.testing.assert_allclose(edge, [lin[0, 0], lin[-1, -1]], atol=1e-6)


def test_single_hair_own_segment_and_shadow_integral():
    """One hair (two segments, tau = 0.3, r = 0.02) along x, light from +z, two far hairs at
    y = +-1 framing the grid: points on its own surface see 1 (its own segment excluded, as
    the shadow rays skip it), and the shadow's integral across y below it, int (1 - T) dy,
    equals the closed form 2 r (1 - tau) within 5% (the map spreads the shadow over a texel,
    the area holds)."""
    seg = strands([0.0, -1.0, 1.0], [0.0, 0.0, 0.0], 0.02, 0.3, segs=2, x=(-1.0, 1.0))
    down = (0.0, 0.0, -1.0)
    prims, maps = maps_of(seg, [down], 32, 4)
    own = np.array([[0.5, 0.0, 0.02], [0.5, 0.0, -0.02], [-0.5, 0.0, 0.02],
                    [-0.5, 0.01, -0.017]])
    np.testing.assert_allclose(lookup(prims, maps, own, [1, 1, 0, 0]), 1.0, atol=1e-6)
    assert (lookup(prims, maps, own, [4, 4, 5, 5])[1::2] < 0.9).all()  # counted as another's
    ys = np.linspace(-0.3, 0.3, 2001)
    below = np.stack([np.full(ys.size, 0.5), ys, np.full(ys.size, -0.3)], -1)
    tr = lookup(prims, maps, below, np.full(ys.size, 2))[:, 0]
    exact = 2 * 0.02 * (1 - 0.3)
    assert abs(np.sum(1 - tr) * (ys[1] - ys[0]) - exact) < 0.05 * exact


def random_segments(n, seed):
    """n segments in [-1, 1]^3 of random directions and lengths 0.05-1.2, radii 0.005-0.06,
    tau 0.2-0.9, with one segment along the light (-z) and one across a texel diagonal."""
    rng = np.random.default_rng(seed)
    p0 = rng.uniform(-0.8, 0.8, (n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[0] = (0.0, 0.0, 1.0)
    d[1] = (0.70710678, 0.70710678, 0.0)
    p1 = p0 + d * rng.uniform(0.05, 1.2, (n, 1))
    f32 = np.float32
    return Segments(p0=p0.astype(f32), p1=p1.astype(f32), radius=rng.uniform(0.005, 0.06, n)
                    .astype(f32), transparency=rng.uniform(0.2, 0.9, n).astype(f32), colors=None,
                    default_transparency=0.0, default_color=(1.0, 1.0, 1.0),
                    strand=np.arange(n, dtype=np.int32))


@pytest.mark.parametrize("travel", [(0.0, 0.0, -1.0), (0.5, -0.3, -1.0)])
def test_splat_keeps_every_fragment_of_the_whole_grid(travel):
    """The splat against ``segment_fragment`` on every (segment, texel) pair of a 16 x 16 grid:
    with more nodes than any texel's fragments, each texel's curve is exactly its brute-force
    fragments, front to back, with the running product of their transmittances (no fragment
    missed or doubled; 23 depth bits at 16 texels: no merges)."""
    seg = random_segments(40, 7)
    prims, maps = maps_of(seg, [travel], 16, 64)
    axes, origin, cell = maps.frame.light(0)
    e, iu, iv = np.meshgrid(np.arange(40), np.arange(16), np.arange(16), indexing="ij")
    cov, depth, tr = (np.asarray(a).reshape(40, 16, 16) for a in jax.vmap(
        lambda s, a, b: avsm.segment_fragment(prims, s, axes, origin, cell, a, b))(
            *(jnp.asarray(x.ravel(), jnp.int32) for x in (e, iu, iv))))
    assert int(maps.counts[1]) == cov.sum() and cov.sum(axis=0).max() < 64
    assert (cov.sum(axis=0) > 3).any()  # texels where several hairs meet
    got_d, got_t = np.asarray(maps.depth[0]), np.asarray(maps.trans[0])
    for u in range(16):
        for v in range(16):
            d = depth[:, u, v][cov[:, u, v]]
            order = np.argsort(d, kind="stable")
            n = d.size
            np.testing.assert_allclose(got_d[u, v, :n], d[order], rtol=1e-6)
            assert np.isinf(got_d[u, v, n:]).all()
            want = np.cumprod(tr[:, u, v][cov[:, u, v]][order])
            np.testing.assert_allclose(got_t[u, v, :n], want, rtol=1e-5, atol=1e-7)
            np.testing.assert_allclose(got_t[u, v, n:], want[-1] if n else 1.0, rtol=1e-5)


def test_group_sorts_by_texel_and_merges_one_depth_bin():
    """``_group``: fragments of a texel come out front to back; two in one depth bin (extent /
    2^b) become one at the deeper depth with the product of the taus; no-fragment rows last."""
    r = 4
    b = avsm_build.depth_bits(r)  # 27
    tiny = 0.25 / 2 ** b  # a quarter bin
    texel = jnp.asarray([5, 2, 5, 16, 5, 2], jnp.int32)  # 16 = r * r: no fragment
    depth = jnp.asarray([0.5, 0.7, 0.25, 0.1, 0.5 + tiny, 0.2], jnp.float32)
    tau = jnp.asarray([0.5, 0.9, 0.8, 0.1, 0.4, 0.6], jnp.float32)
    t, d, tr = (np.asarray(a) for a in avsm_build._group(texel, depth, tau, 1.0, r))
    np.testing.assert_array_equal(t[:4], [2, 2, 5, 5])
    assert (t[4:] == r * r).all()
    np.testing.assert_allclose(d[:4], [0.2, 0.7, 0.25, np.float32(0.5 + tiny)])
    np.testing.assert_allclose(tr[:4], [0.6, 0.9, 0.8, 0.2], rtol=1e-6)


def test_lookup_runs_the_selected_points_only(monkeypatch):
    """Points outside ``point_sel`` get 0, the selected ones the value they get when all are
    selected, through several lookup chunks (chunk of 16 points for 300 selected)."""
    seg = random_slab()
    prims, maps = maps_of(seg, [TILTED], 8, 4)
    rng = np.random.default_rng(2)
    pts = rng.uniform([-1, -1, 0.0], [1, 1, 0.5], (600, 3))
    prim = rng.integers(0, 400, 600)
    full = lookup(prims, maps, pts, prim)
    monkeypatch.setattr(avsm, "LOOKUP_CHUNK", 16)
    sel = rng.random(600) < 0.5
    part = lookup(prims, maps, pts, prim, ok=sel)
    np.testing.assert_array_equal(part[sel], full[sel])
    assert (part[~sel] == 0).all() and (full[sel] < 1).any()


# --- the renderer ---------------------------------------------------------------------------



def test_avsm_render_runs_and_stays_close_to_ray_shadows():
    """End to end on a tiny procedural scene: finite, no shadow rays, the same alpha, an RMS to
    the ray-shadow image below 2% of [0, 1] and not identical."""
    scene = driver.prepare(cfg())
    rays = driver.render(cfg(), scene)
    out = driver.render(cfg(shadows="avsm", avsm_resolution=64, avsm_nodes=8), scene)
    img = out.image
    assert np.isfinite(img).all() and (img >= 0).all()
    assert out.counters["shadow_rays"] == 0 < rays.counters["shadow_rays"]
    assert out.shadows["bytes"] >= 2 * 64 * 64 * 8 * 8
    np.testing.assert_array_equal(out.alpha, rays.alpha)
    a, b = (np.clip(x.image, 0, 1) for x in (rays, out))
    rms = np.sqrt(np.mean((a - b) ** 2))
    assert 1e-5 < rms < 0.02, rms


def test_config_fields_and_errors():
    c = cfg(shadows="avsm")
    assert (c.render.avsm_resolution, c.render.avsm_nodes) == (256, 8)
    with pytest.raises(ConfigError, match=r"render\.avsm_nodes = 0: must be an integer"):
        cfg(shadows="avsm", avsm_nodes=0)
    with pytest.raises(ConfigError, match=r"render\.avsm_resolution = 1: must be an integer"):
        cfg(avsm_resolution=1)
