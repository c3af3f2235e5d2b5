"""Traversal kernels against the float64 brute-force oracle; the lane pool against the plain loop."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from walks import run

from hairjax.bvh import build, hybrid, layout
from hairjax.fragments import at as atmod
from hairjax.oracle import all_hits_np
from hairjax.traverse.anyhit import NODES_PER_STEP, shadow_kernel
from hairjax.traverse.closest import FAR, HIT_BUFFER, VISITS_PER_STEP, closest_kernel
from hairjax.traverse.prims import Prims
from hairjax.traverse.walk import walk_kernel

# E segments, as in test_obb_storage (one BVH build compile, and its hybrid tree's walks are
# these, shared), R rays, lists of K.
E, R, K = 300, 192, 8


@functools.cache
def scene():
    rng = np.random.default_rng(42)
    p0 = rng.random((E, 3))
    d = rng.normal(size=(E, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[: E // 4] = [0.0, 0.0, 1.0]
    p1 = p0 + d * rng.uniform(0.05, 0.2, (E, 1))
    r = rng.uniform(0.005, 0.03, E)
    tau = rng.uniform(0.0, 0.9, E)
    p0, p1, r, tau = (a.astype(np.float32) for a in (p0, p1, r, tau))
    lo = np.minimum(p0, p1) - r[:, None]
    hi = np.maximum(p0, p1) + r[:, None]
    bvh = build.build(lo, hi, 0.5 * (p0 + p1))
    trees = {
        "aabb": layout.thread(bvh),
        "hybrid": layout.thread(bvh, hybrid.hybrid_leaves(bvh.perm, p0, p1, r)),
    }
    prims = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), jnp.asarray(tau), None)
    # Rays from a sphere around the box towards points inside it.
    u = rng.normal(size=(R, 3))
    o = 0.5 + 2.5 * u / np.linalg.norm(u, axis=1, keepdims=True)
    target = rng.random((R, 3))
    dirs = target - o
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return trees, prims, (p0, p1, r, tau), o.astype(np.float32), dirs.astype(np.float32)


@functools.cache
def closest(variant, cutoff, num=R, plain=False, idle=False, k=K, visits=VISITS_PER_STEP):
    """The closest-k walk of items 0 .. num-1 of the rays on the lane pool (or the plain loop);
    every call with the same settings but ``num`` runs one compiled program."""
    trees, prims, _, o, d = scene()
    return run(closest_kernel, trees[variant], prims, o, d, capacity=R, num=num, plain=plain,
               idle=idle, k=k, cutoff=cutoff, visits_per_step=visits)


def shadow(variant, tmax, threshold, nodes_per_step=NODES_PER_STEP):
    """The shadow walk of the rays to ``tmax`` [R], each skipping segment item % E; the
    threshold is traced, so one program serves every threshold."""
    trees, prims, _, o, d = scene()
    skip = (np.arange(R) % E).astype(np.int32)
    return run(shadow_kernel, trees[variant], prims, o, d, np.asarray(tmax, np.float32), skip,
               capacity=R, traced={"threshold": np.float32(threshold)},
               nodes_per_step=nodes_per_step)


def oracle_hits(i):
    _, _, (p0, p1, r, _), o, d = scene()
    return all_hits_np(o[i], d[i], p0, p1, r)


@pytest.mark.parametrize("variant", ["aabb", "hybrid"])
def test_exact_cutoff_keeps_the_k_closest(variant):
    res = closest(variant, "exact")
    rays_with_hits = 0
    for i in range(R):
        t, idx = oracle_hits(i)
        n = min(K, len(t))
        rays_with_hits += n > 0
        got = res.frag_prim[i]
        assert (got[n:] == -1).all()
        np.testing.assert_array_equal(got[:n], idx[:n])
        np.testing.assert_allclose(res.frag_t[i][:n], t[:n], rtol=1e-5, atol=1e-6)
        assert (res.frag_t[i][n:] == np.float32(FAR)).all()
    assert rays_with_hits > R // 2  # the scene is dense enough for the test to mean something


@pytest.mark.parametrize("variant", ["aabb", "hybrid"])
def test_paper_cutoff_finds_the_nearest_and_only_real_hits(variant):
    res = closest(variant, "paper")
    for i in range(R):
        t, idx = oracle_hits(i)
        got = res.frag_prim[i]
        found = got[got >= 0]
        if len(t) == 0:
            assert len(found) == 0
            continue
        assert found[0] == idx[0]
        assert set(found.tolist()) <= set(idx.tolist())
        ft = res.frag_t[i][: len(found)]
        assert (np.diff(ft) >= 0).all()
        # Everything within factor x nearest hit is found (the rule's guarantee).
        assert set(idx[t <= t[0] * 1.13][:K].tolist()) <= set(found.tolist())


def test_pool_matches_plain_loop_and_variants_agree():
    pool = closest("aabb", "exact")
    plain = closest("aabb", "exact", plain=True, idle=True)  # all items run: idle rows none
    for key in ("frag_t", "frag_prim", "tests", "overflow"):
        np.testing.assert_array_equal(getattr(pool, key), getattr(plain, key))
    hyb = closest("hybrid", "exact")
    np.testing.assert_array_equal(pool.frag_prim, hyb.frag_prim)
    # OBB leaves cull primitive tests that loose AABBs let through.
    assert hyb.tests[:, 1].sum() < pool.tests[:, 1].sum()


def test_at_total_is_the_product_of_all_hits_when_all_are_found():
    res = closest("aabb", "exact")
    _, _, (_, _, _, tau), _, _ = scene()
    checked = 0
    for i in range(R):
        t, idx = oracle_hits(i)
        if 0 < len(t) <= K:
            at_state = atmod.ATState(*(a[i] for a in res.at))
            total = float(atmod.at_total(at_state))
            assert total == pytest.approx(float(np.prod(tau[idx].astype(np.float64))), rel=1e-5)
            checked += 1
    assert checked > 10


@pytest.mark.parametrize("variant", ["aabb", "hybrid"])
def test_shadow_transmittance_matches_oracle(variant):
    _, _, (p0, p1, r, tau), o, d = scene()
    tmax = np.full(R, 4.0, np.float32)
    tmax[::3] = 2.0  # some rays end before the box's far side: lights inside the scene
    skip = (np.arange(R) % E).astype(np.int32)
    res = shadow(variant, tmax, 0.05)
    for i in range(R):
        _, idx = all_hits_np(o[i], d[i], p0, p1, r, 0.0, float(tmax[i]))
        keep = idx != skip[i]
        want = float(np.prod(tau[idx[keep]].astype(np.float64)))
        got = float(res["trans"][i])
        if want >= 0.05:
            assert got == pytest.approx(want, rel=1e-5, abs=1e-7)
        else:
            assert got < 0.05


def test_shadow_walk_is_the_same_for_aabb_and_hybrid_leaves():
    # The any-hit walk tests a leaf's cylinder, never its box (anyhit's docstring): trees of one
    # topology that differ only in their leaf boxes walk alike, counters included.
    res = {v: shadow(v, np.full(R, 4.0), 1e-30) for v in ("aabb", "hybrid")}
    np.testing.assert_array_equal(res["hybrid"]["trans"], res["aabb"]["trans"])
    np.testing.assert_array_equal(res["hybrid"]["tests"], res["aabb"]["tests"])
    assert (res["aabb"]["trans"] < 1).sum() > R // 4  # most rays cross some hair
    assert (res["aabb"]["tests"][:, 1] > 0).sum() > R // 2  # and reach leaves


def test_shadow_node_visits_per_step_change_no_bit():
    # Several node visits per step (stopping at a leaf) before the step's one cylinder test:
    # the same nodes in the same order, so the same transmittance and counters as one per step.
    trees, prims, _, o, d = scene()
    tmax = jnp.full((R,), 4.0, jnp.float32)
    skip = jnp.asarray((np.arange(R) % E).astype(np.int32))
    with pytest.raises(ValueError, match="nodes_per_step"):
        shadow_kernel(trees["hybrid"], prims, jnp.asarray(o), jnp.asarray(d), tmax, skip,
                      nodes_per_step=0)
    assert NODES_PER_STEP == 4  # the default's program is the other tests'
    res = {m: shadow("hybrid", np.full(R, 4.0), 0.05, m) for m in (1, 3, 4)}
    for m in (3, 4):
        np.testing.assert_array_equal(res[m]["trans"], res[1]["trans"])
        np.testing.assert_array_equal(res[m]["tests"], res[1]["tests"])
    assert 0 < (res[1]["trans"] < 0.05).sum() < R  # some rays stop at the threshold, some not
    assert (res[1]["tests"][:, 0] > 3 * res[1]["tests"][:, 1]).any()  # many visits per test


# hybrid is slow: the visit loop is the same code for both trees (test_obb_storage checks OBBs)
@pytest.mark.parametrize("variant", ["aabb", pytest.param("hybrid", marks=pytest.mark.slow)])
@pytest.mark.parametrize("cutoff", ["paper", pytest.param("exact", marks=pytest.mark.slow)])
def test_closest_visits_per_step_change_no_bit(variant, cutoff):
    # Several node visits per step, stopping at a leaf whose box is hit, before the step's one
    # cylinder test: the same nodes in the same order with the same cut-offs, so the same lists,
    # AT states and counters as one visit per step.
    trees, prims, _, o, d = scene()
    with pytest.raises(ValueError, match="visits_per_step"):
        closest_kernel(trees[variant], prims, jnp.asarray(o), jnp.asarray(d), visits_per_step=0)
    # k = 2 for the exact rule: its list fills. (4 visits is the default: the paper rule's run
    # is the one the oracle tests check.)
    assert VISITS_PER_STEP == 4
    k = 2 if cutoff == "exact" else K
    res = {v: closest(variant, cutoff, k=k, visits=v) for v in (1, 3, 4)}
    for v in (3, 4):
        for a, b in zip(jax.tree_util.tree_leaves(res[v]), jax.tree_util.tree_leaves(res[1])):
            np.testing.assert_array_equal(a, b)
    tests = res[1].tests
    assert (tests[:, 0] > 3 * tests[:, 1]).any() and tests[:, 1].sum() > 0  # many visits per leaf
    if cutoff == "exact":
        assert res[1].culled_full.sum() > 0  # the counter the visit loop carries is exercised


def test_pool_with_fewer_items_than_capacity_leaves_zeros():
    res = closest("aabb", "exact", num=50)
    full = closest("aabb", "exact")
    np.testing.assert_array_equal(res.frag_prim[:50], full.frag_prim[:50])
    assert (res.frag_prim[:50] >= 0).any()
    assert (res.tests[50:] == 0).all() and (res.frag_prim[50:] == 0).all()


@pytest.mark.parametrize("plain", [False, True])
def test_items_not_run_hold_an_idle_lanes_result_with_idle(plain):
    # The trace passes' padding samples: no fragment (frag_prim -1, not segment 0 as a zero
    # row would say), nothing tested, the real items as without padding.
    # (A buffered kernel, as by default: its final flush sees the idle rows too.)
    assert HIT_BUFFER > 0
    res = closest("aabb", "exact", num=50, plain=plain, idle=True)
    full = closest("aabb", "exact")
    np.testing.assert_array_equal(res.frag_prim[:50], full.frag_prim[:50])
    assert (res.frag_prim[:50] >= 0).any()
    assert (res.frag_prim[50:] == -1).all() and (res.tests[50:] == 0).all()
    assert (res.frag_t[50:] == FAR).all() and (res.overflow[50:] == 0).all()


def test_walk_engine_with_a_collecting_sink_finds_every_hit_whatever_the_visits_per_step():
    # The engine alone: the ray query into a sink that culls nothing and records every segment
    # hit. It must see exactly the oracle's hits, and make the same visits and tests with one
    # node visit per step as with several.
    from hairjax.traverse.closest import ray_query
    from hairjax.traverse.walk import Sink

    trees, prims, _, o, d = scene()

    def put(s, hit, t, p, payload):
        return {"seen": s["seen"].at[p].set(s["seen"][p] | hit)}, None

    sink = Sink(init=lambda: {"seen": jnp.zeros((E,), bool)},
                start=lambda s: (s, lambda probe, i: (probe.box(i, FAR)[0], None)),
                put=put, emit=lambda s, tests, culled: {**s, "tests": tests, "culled": culled})

    def collecting(tree, prims, o, d, *, visits):
        return walk_kernel(tree, ray_query(tree, prims, o, d), sink, visits)

    one, many = (run(collecting, trees["hybrid"], prims, o, d, capacity=R, visits=v)
                 for v in (1, 5))
    np.testing.assert_array_equal(one["tests"], many["tests"])
    np.testing.assert_array_equal(one["seen"], many["seen"])
    assert one["culled"] is None  # a sink that neither culls nor tallies counts nothing
    for i in range(R):
        _, idx = oracle_hits(i)
        assert set(np.flatnonzero(one["seen"][i]).tolist()) == set(idx.tolist())
    assert one["seen"].any(axis=1).sum() > R // 2
