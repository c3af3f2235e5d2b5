"""The cone tracer: cone walk against brute force and the ray walk; coverage; end-to-end render.

One small strand scene (60 strands x 5 segments in the unit box) and one batch of C cones keep
every kernel to one compilation per configuration.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hairjax.bvh import build, hybrid, layout
from hairjax.config import config_from_dict
from hairjax.fragments import at as atmod
from hairjax.oracle import band_fraction_np, coverage_exact_np
from hairjax.renderer import driver
from hairjax.traverse.closest import FAR, closest_kernel
from hairjax.traverse.cone import (
    END0,
    END1,
    NODES_PER_STEP,
    cone_kernel,
    prim_coverage,
    strand_ends,
)
from hairjax.traverse.pool import run_plain, run_pool
from hairjax.traverse.prims import Prims, strand_end_flags

NS, SPS, C, K, Q = 60, 5, 96, 8, 4
E = NS * SPS


@functools.cache
def scene():
    rng = np.random.default_rng(7)
    pts = np.empty((NS, SPS + 1, 3))
    pts[:, 0] = rng.random((NS, 3))
    heading = rng.normal(size=(NS, 3))
    for j in range(SPS):
        heading = heading + 0.6 * rng.normal(size=(NS, 3))
        heading /= np.linalg.norm(heading, axis=1, keepdims=True)
        pts[:, j + 1] = pts[:, j] + heading * rng.uniform(0.05, 0.15, (NS, 1))
    pts = pts.astype(np.float32)
    p0 = pts[:, :-1].reshape(-1, 3)
    p1 = pts[:, 1:].reshape(-1, 3)
    r = np.repeat(rng.uniform(0.005, 0.03, NS), SPS).astype(np.float32)
    tau = rng.uniform(0.0, 0.9, E).astype(np.float32)
    strand = np.repeat(np.arange(NS), SPS).astype(np.int32)
    lo = np.minimum(p0, p1) - r[:, None]
    hi = np.maximum(p0, p1) + r[:, None]
    bvh = build.build(lo, hi, 0.5 * (p0 + p1))
    trees = {
        "aabb": layout.thread(bvh),
        "hybrid": layout.thread(bvh, hybrid.hybrid_leaves(bvh.perm, p0, p1, r)),
    }
    prims = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), jnp.asarray(tau), None)
    u = rng.normal(size=(C, 3))
    o = 0.5 + 2.5 * u / np.linalg.norm(u, axis=1, keepdims=True)
    # Two thirds of the cones aim near a random segment (so most see some hair), the rest anywhere.
    target = rng.random((C, 3))
    near = rng.integers(0, E, C)
    aim = 0.5 * (p0[near] + p1[near]) + 0.02 * rng.normal(size=(C, 3))
    target[: 2 * C // 3] = aim[: 2 * C // 3]
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # Cone radius at the box ~ 0.01 .. 0.1: from thinner than most hairs to several hairs wide.
    tan = rng.uniform(0.004, 0.04, C).astype(np.float32)
    return trees, prims, strand, (o.astype(np.float32), d.astype(np.float32), tan)


def run(kernel, plain=False):
    if plain:
        return run_plain(kernel, C, C)
    return run_pool(kernel, C, C, lanes=32, refill_every=3)[0]


@functools.cache
def _cone_walker(variant, coverage, cutoff, plain, rule, m):
    """The jitted cone walk for one setting of the statics; the cones are its inputs, so the
    zero-spread cones run the same compiled walk as the real ones."""
    trees, prims, _, _ = scene()

    def walk(o, d, tan):
        kern = cone_kernel(trees[variant], prims, o, d, tan, k=K, cutoff=cutoff,
                           coverage=coverage, coverage_rule=rule, q=Q, nodes_per_step=m)
        return run(kern, plain)

    return jax.jit(walk)


@functools.cache
def cone_walk(variant, coverage, cutoff="exact", zero=False, plain=False, rule=True,
              m=NODES_PER_STEP):
    _, _, _, (o, d, tan) = scene()
    tan = np.zeros_like(tan) if zero else tan
    walk = _cone_walker(variant, coverage, cutoff, plain, rule, m)
    return jax.tree_util.tree_map(np.asarray, walk(jnp.asarray(o), jnp.asarray(d),
                                                   jnp.asarray(tan)))


@functools.cache
def ray_walk(variant):
    """The closest-k ray walk of the cones' axes (the exact cut-off)."""
    trees, prims, _, (o, d, _) = scene()
    kern = closest_kernel(trees[variant], prims, jnp.asarray(o), jnp.asarray(d), k=K,
                          cutoff="exact")
    return jax.tree_util.tree_map(np.asarray, jax.jit(lambda: run(kern))())


# The prim_coverage settings checked here. They compile as one program (``_coverages``), for
# the scene's C x E cones and segments; smaller sets of cones and segments are padded to it.
COVERAGES = (("rays5", True), ("rays5", False), ("analytic", True))


@jax.jit
def _coverages(p0, p1, r, ends, o, d, tan):
    """Each COVERAGES setting's ``ConeHit`` of every cone [C] (apex o, axis d, tan) and segment
    [E]: a dict of [C, E, ...]."""
    prims = Prims(p0, p1, r, None, None, ends=ends)

    def one(o1, d1, t1, p):
        return {f"{c}_{rule}": prim_coverage(prims, ends, p, (o1[0], o1[1], o1[2]),
                                             (d1[0], d1[1], d1[2]), t1, coverage=c,
                                             coverage_rule=rule, q=Q)
                for c, rule in COVERAGES}

    return jax.vmap(jax.vmap(one, in_axes=(None, None, None, 0)),
                    in_axes=(0, 0, 0, None))(o, d, tan, jnp.arange(p0.shape[0]))


def coverages(prims, cones, coverage, rule):
    """``_coverages`` of ``prims`` (up to E segments) and ``cones`` (o, d, tan: up to C), padded
    to (C, E) by repeating the first ones; the ``ConeHit`` [cones, prims] of one setting."""
    ends = strand_ends(prims)
    n, m = prims.p0.shape[0], cones[0].shape[0]
    assert n <= E and m <= C
    pad = lambda a, size: np.concatenate([np.asarray(a), np.repeat(np.asarray(a)[:1],
                                                                   size - len(a), 0)])
    seg = [pad(a, E) for a in (prims.p0, prims.p1, prims.radius, ends)]
    res = _coverages(*seg, *(pad(a, C) for a in cones))[f"{coverage}_{rule}"]
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[:m, :n], res)


@functools.cache
def brute_force(coverage, rule=True):
    """Every cone's coverage of every segment: (hit [C, E], depth [C, E], f [C, E])."""
    _, prims, _, cones = scene()
    ch = coverages(prims, cones, coverage, rule)
    return ch.hit, ch.depth, ch.coverage


def test_strand_end_flags_from_adjacency_match_the_strand_index():
    _, prims, strand, _ = scene()
    flags = strand_end_flags(strand)
    np.testing.assert_array_equal(np.asarray(strand_ends(prims)), flags)
    assert (flags == END0).sum() == NS and (flags == END1).sum() == NS  # SPS > 1: no both
    with_ends = Prims(prims.p0, prims.p1, prims.radius, None, None, ends=jnp.asarray(flags))
    np.testing.assert_array_equal(np.asarray(strand_ends(with_ends)), flags)


@pytest.mark.parametrize("coverage", ["rays5", "analytic"])
def test_exact_cutoff_keeps_the_k_nearest_fragments_of_brute_force(coverage):
    """No fragment is lost by the conservative cone/box tests or the cut-off."""
    res = cone_walk("aabb", coverage)
    hit, depth, f = brute_force(coverage)
    with_frags = 0
    for i in range(C):
        idx = np.flatnonzero(hit[i])
        idx = idx[np.argsort(depth[i, idx], kind="stable")]
        n = min(K, len(idx))
        with_frags += n > 0
        got = res.frag_prim[i]
        assert (got[n:] == -1).all()
        assert sorted(got[:n].tolist()) == sorted(idx[:n].tolist()), i
        np.testing.assert_allclose(res.frag_t[i][:n], depth[i, idx[:n]], rtol=1e-6)
        order = np.argsort(got[:n])
        np.testing.assert_allclose(res.frag_f[i][:n][order],
                                   f[i, np.sort(got[:n])], rtol=1e-5, atol=1e-7)
        # Culled nodes hold fragments never found: only those found and dropped are counted.
        assert res.overflow[i] <= max(0, len(idx) - K)
        assert (res.overflow[i] > 0) <= (len(idx) > K)
        assert (res.frag_t[i][n:] == np.float32(FAR)).all()
    assert with_frags > C // 2


@pytest.mark.parametrize("coverage", ["rays5", "analytic"])
def test_at_gets_every_fragment_with_coverage_weighted_transmittance(coverage):
    _, prims, _, _ = scene()
    tau = np.asarray(prims.transparency, np.float64)
    res = cone_walk("aabb", coverage)
    hit, _, f = brute_force(coverage)
    checked = 0
    for i in range(C):
        idx = np.flatnonzero(hit[i])
        if not 0 < len(idx) <= K:  # more than K: the exact cut-off culls some (never in AT)
            continue
        checked += 1
        want = np.prod(1.0 - f[i, idx] + f[i, idx] * tau[idx])
        got = float(atmod.at_total(atmod.ATState(*(a[i] for a in res.at))))
        assert got == pytest.approx(want, rel=1e-5, abs=1e-7)
    assert checked > 10


def test_paper_cutoff_finds_the_nearest_and_only_real_fragments():
    res = cone_walk("aabb", "analytic", cutoff="paper")
    hit, depth, _ = brute_force("analytic")
    for i in range(C):
        idx = np.flatnonzero(hit[i])
        got = res.frag_prim[i]
        found = got[got >= 0]
        if len(idx) == 0:
            assert len(found) == 0
            continue
        idx = idx[np.argsort(depth[i, idx], kind="stable")]
        assert found[0] == idx[0]
        assert set(found.tolist()) <= set(idx.tolist())
        near = idx[depth[i, idx] <= depth[i, idx[0]] * 1.13][:K]
        assert set(near.tolist()) <= set(found.tolist())


# the hybrid case is slow: test_traverse and test_obb_storage check its OBB walks for the ray;
# without the paper's rule is slow: the walk is the same, only the leaf test differs, and
# test_single_cylinder_rays5_is_the_count_of_spiral_rays_in_the_band checks that leaf test
@pytest.mark.parametrize("rule", [True, pytest.param(False, marks=pytest.mark.slow)])
@pytest.mark.parametrize("variant", ["aabb", pytest.param("hybrid", marks=pytest.mark.slow)])
def test_zero_spread_rays5_is_the_ray_walk(variant, rule):
    """tan_half = 0: all 5 spiral rays are the axis ray, f = 1, the same walk as closest-k."""
    ray = ray_walk(variant)
    cone = cone_walk(variant, "rays5", zero=True, rule=rule)
    np.testing.assert_array_equal(cone.frag_prim, ray.frag_prim)
    # Depths within an ulp or two: a spiral ray's direction d + 0 v is re-normalised.
    np.testing.assert_allclose(cone.frag_t, ray.frag_t, rtol=1e-6)
    np.testing.assert_array_equal(cone.frag_f, (ray.frag_prim >= 0).astype(np.float32))
    np.testing.assert_array_equal(cone.tests, ray.tests)
    for a, b in zip(cone.at, ray.at):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    assert (ray.frag_prim[:, 0] >= 0).sum() > C // 3


def test_zero_spread_analytic_is_the_ray_walk():
    """tan_half = 0, analytic: f = 1 where the axis point lies in a segment's projected rectangle.

    The rectangles (the side silhouettes between the projected endpoints) tile a strand, while
    the capped cylinders' silhouettes differ from them near the joints and ends: a cap's
    half-ellipse (its area moved to the end strip, or left to the neighbour's rectangle at a
    joint), the wedge gap outside a bend. Both regions lie within r of a projected endpoint, so
    the lists agree except for rays passing that close to an endpoint of the segment at issue.
    """
    _, prims, _, (o, d, _) = scene()
    ray = ray_walk("aabb")
    cone = cone_walk("aabb", "analytic", zero=True)
    same = (cone.frag_prim == ray.frag_prim).all(axis=1)
    assert same.mean() >= 0.8, same.mean()
    np.testing.assert_allclose(cone.frag_t[same], ray.frag_t[same], rtol=1e-6)
    assert set(np.unique(cone.frag_f).tolist()) <= {0.0, 1.0}
    p0, p1, r = (np.asarray(a, np.float64) for a in (prims.p0, prims.p1, prims.radius))
    for i in np.flatnonzero(~same):
        want, got = ray.frag_prim[i], cone.frag_prim[i]
        for e in (set(want.tolist()) ^ set(got.tolist())) - {-1}:
            # Beyond the other list's full end: pushed in or out by a difference in front.
            mine, other = (cone, ray) if e in got else (ray, cone)
            if other.frag_prim[i][-1] >= 0 and (
                    mine.frag_t[i][mine.frag_prim[i] == e][0] >= other.frag_t[i][-1]):
                continue
            dist = []
            for pe in (p0[e], p1[e]):
                rel = pe - o[i]
                dist.append(np.linalg.norm(rel - np.dot(rel, d[i]) * d[i]))
            assert min(dist) <= 1.05 * r[e], (i, e)


# analytic is slow: the walk is the same for both coverages, only the leaf test differs
@pytest.mark.parametrize("coverage", ["rays5", pytest.param("analytic", marks=pytest.mark.slow)])
def test_hybrid_tree_plain_loop_and_one_node_per_step_give_the_same_fragments(coverage):
    aabb = cone_walk("aabb", coverage)
    hyb = cone_walk("hybrid", coverage)
    plain = cone_walk("aabb", coverage, plain=True)
    single = cone_walk("aabb", coverage, m=1)
    for key in ("frag_t", "frag_prim", "frag_f", "tests", "overflow"):
        np.testing.assert_array_equal(getattr(aabb, key), getattr(plain, key))
        np.testing.assert_array_equal(getattr(aabb, key), getattr(single, key))
    np.testing.assert_array_equal(aabb.frag_prim, hyb.frag_prim)
    np.testing.assert_array_equal(aabb.frag_f, hyb.frag_f)
    np.testing.assert_allclose(aabb.frag_t, hyb.frag_t, rtol=1e-6)
    # OBB leaves cull coverage tests that loose AABBs let through.
    assert hyb.tests[:, 1].sum() < aabb.tests[:, 1].sum()


# slow: one and NODES_PER_STEP node tests per step are checked against each other above (the
# cone query's part), and test_traverse checks three per step for the same walk engine
@pytest.mark.slow
def test_three_nodes_per_step_give_the_same_fragments():
    aabb = cone_walk("aabb", "rays5")
    three = cone_walk("aabb", "rays5", m=3)
    for key in ("frag_t", "frag_prim", "frag_f", "tests", "overflow"):
        np.testing.assert_array_equal(getattr(aabb, key), getattr(three, key))


# One cone (apex 0, axis +z, tan 0.01: disc radius R = 0.1 at depth 10) and a long cylinder of
# radius R/2 across it at depth 10, its axis at `off` R from the cone axis, direction phi.
D_CYL, TAN_CYL = 10.0, 0.01
R_CYL = D_CYL * TAN_CYL
CYL_CASES = [(off, phi) for off in (0.0, 0.25, 0.5, 0.9, 1.2)
             for phi in np.linspace(0.15, 2.9, 6)]  # no spiral ray within 1e-3 R of a rim


@functools.cache
def cylinder_cases():
    p0, p1 = [], []
    for off, phi in CYL_CASES:
        w = np.array([np.cos(phi), np.sin(phi), 0.0])
        n = np.array([-np.sin(phi), np.cos(phi), 0.0])
        c = np.array([0.0, 0.0, D_CYL]) + off * R_CYL * n
        p0.append(c - 2.0 * w)
        p1.append(c + 2.0 * w)
    p0, p1 = (np.asarray(a, np.float32) for a in (p0, p1))
    r = np.full(len(CYL_CASES), R_CYL / 2, np.float32)
    prims = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), None, None)
    cone = (np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, 1.0]], np.float32),
            np.full(1, TAN_CYL, np.float32))

    def cov(coverage, rule):
        return jax.tree_util.tree_map(lambda a: a[0], coverages(prims, cone, coverage, rule))

    exact = np.array([coverage_exact_np((np.zeros(3), np.array([0.0, 0, 1]), TAN_CYL, 0.0),
                                        p0[i], p1[i], r[i], n=1 << 17)
                      for i in range(len(r))])
    return cov("analytic", True), cov("rays5", False), cov("rays5", True), exact


def test_single_cylinder_analytic_coverage_matches_the_oracle():
    analytic, _, _, exact = cylinder_cases()
    closed = np.array([band_fraction_np(R_CYL, off * R_CYL, R_CYL / 2) for off, _ in CYL_CASES])
    np.testing.assert_allclose(closed[0], 0.609, atol=1e-3)  # band through the centre
    np.testing.assert_allclose(analytic.coverage, exact, atol=1e-3)
    np.testing.assert_allclose(analytic.coverage, closed, atol=1e-4)
    assert analytic.hit.all()


def test_single_cylinder_rays5_is_the_count_of_spiral_rays_in_the_band():
    """5 rays: f = (spiral points inside the band) / 5, i.e. the exact area up to its quantum."""
    from hairjax.geometry import spiral_offsets

    _, plain, rule, exact = cylinder_cases()
    v = spiral_offsets().astype(np.float64)  # onb(+z) is (x, y): disc offsets are world x, y
    for i, (off, phi) in enumerate(CYL_CASES):
        s = v @ np.array([-np.sin(phi), np.cos(phi)])  # offsets across the band, units of R
        assert np.min(np.abs(np.abs(s - off) - 0.5)) > 1e-3  # no ray on the rim: well posed
        inside = int(np.sum(np.abs(s - off) < 0.5))
        assert plain.hits[i] == inside
        assert plain.coverage[i] == pytest.approx(inside / 5)
        assert abs(inside / 5 - exact[i]) <= 0.3  # within 1.5 quanta of the true area
        if inside >= 2:  # the paper's rule: (hits + 0.2) / 5, and nothing below 2 hits
            assert rule.hit[i] and rule.coverage[i] == pytest.approx(min((inside + 0.2) / 5, 1))
        else:
            assert not rule.hit[i] and rule.coverage[i] == 0


# End-to-end: a tiny procedural groom with hair 5x thicker than the default (radius factor 2),
# so that at 32x32 a hair covers a sizeable part of a 2x2 sub-pixel cone (with the default
# radius a hair covers ~10% of a cone and the paper's rule drops almost all 5-ray fragments).
E2E = {"scene": {"procedural": "straight", "scale": 0.02, "radius_factor": 2.0},
       "image": {"width": 32, "height": 32}}


@functools.cache
def e2e_render(**render):
    cfg = config_from_dict({**E2E, "render": render})
    return driver.render(cfg, e2e_scene())


@functools.cache
def e2e_scene():
    return driver.prepare(config_from_dict(E2E))


# analytic is slow: its coverage is checked against the float64 oracle in the fast tests
@pytest.mark.parametrize("coverage,bound", [pytest.param("analytic", 0.025, marks=pytest.mark.slow),
                                            ("rays5", 0.06)])
def test_cone_render_is_close_to_the_ray_traced_reference(coverage, bound):
    """Mean |difference| of clip(image, 0, 1) to the 8x8 ray-traced render. Measured: analytic
    0.013, rays5 0.040 (its rule drops 1-hit fragments), the reference's seed-to-seed 0.008."""
    ref = e2e_render(method="ray", rate=8)
    out = e2e_render(method="cone", rate=2, coverage=coverage)
    img, alpha = out.image, out.alpha
    assert np.isfinite(img).all() and img.shape == (32, 32, 3)
    assert alpha.min() >= 0.0 and alpha.max() <= 1.0 and alpha.max() > 0.3
    assert out.status.samples == 32 * 32 * 4
    assert out.counters["node_tests_per_pixel"] > 0
    mad = np.abs(np.clip(img, 0, 1) - np.clip(ref.image, 0, 1)).mean()
    assert mad < bound, mad
