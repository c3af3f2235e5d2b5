"""Fragment-list overflow on the extreme cases (``hairjax.bench.extremes``): more than k hits
per ray keep the k nearest, every such sample reports it (kernel and render status), every hit
reaches adaptive transparency, and the paper cut-off counts its overflow exactly."""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
import pytest
from extremes_util import fail_problems

from hairjax.bench.extremes.geo import IMAGE, K
from hairjax.bench.extremes.kernels import (
    geo_of,
    np_tree,
    prims_of,
    run_closest,
    segments_of_geo,
    tree_of,
    truth_primary,
)
from hairjax.bench.extremes.measure import measure_closest, overflow_run
from hairjax.bench.extremes.renders import measure_render, render_config
from hairjax.bench.extremes.truth import oracle_truth
from hairjax.camera import camera_from_config
from hairjax.traverse.closest import FAR


def test_one_point_same_ties_are_counted_as_overflow():
    """256 hits at one distance: the list keeps k of them (any k is exact) and every ray with
    more than k hits reports its overflow (the ties are tested, then fall off the list)."""
    m = measure_closest("one_point_same", "aabb")
    fail_problems(m["problems"])
    many = np.array([len(t.exact) > K for t in truth_primary("one_point_same")])
    assert many.sum() > 10
    assert (m["overflow"][many] > 0).all()



_OVERFLOW_PARAMS = [(k, n) for k in ("ray", "cone")
                    for n in ("overflow_far_first", "overflow_near_first")]


def test_overflow_scenes_keep_the_k_nearest():
    """More than k hits along every ray: the kept list is still exactly the k nearest."""
    for name in ("overflow_far_first", "overflow_near_first"):
        assert min(len(t.exact) for t in truth_primary(name)) > K
        for kernel in ("ray", "cone"):
            fail_problems(overflow_run(name, kernel)["problems"])


@pytest.mark.parametrize("kernel, name", _OVERFLOW_PARAMS)
def test_fragment_overflow_is_counted_per_sample(kernel, name):
    """Every ray meets 16+ hairs, k = 8: each must report it (never a silent drop): a hit that
    found the list full (overflow) or, under the exact cut-off, a node culled beyond the k-th."""
    m = overflow_run(name, kernel)
    assert ((m["overflow"] > 0) | (m["culled"] > 0)).all(), (m["overflow"], m["culled"])


@pytest.mark.parametrize("kernel, name", _OVERFLOW_PARAMS)
def test_fragments_beyond_k_reach_adaptive_transparency(kernel, name):
    """Every hit the walk finds reaches AT, kept in the list or not: AT's total transmittance is
    the product over all hits, except on a ray that reports nodes culled beyond its full list
    (the exact cut-off's price), whose total can only be higher."""
    m = overflow_run(name, kernel)
    total = np.asarray(m["res"].at.trans)[:, -1].astype(np.float64)
    want = np.array([np.prod(geo_of(name).tau[list(t.exact)].astype(np.float64))
                     for t in truth_primary(name)])
    culled = m["culled"] > 0
    np.testing.assert_allclose(total[~culled], want[~culled], rtol=1e-4)
    assert (total[culled] >= want[culled] * (1 - 1e-4)).all()
    if name == "overflow_far_first":  # far hits come first: nothing left to cull
        assert not culled.any()


def samples_over_k(name, cutoff="exact"):
    """How many of the render's sample rays (its camera, jitter and seed) have more than K
    exact oracle hits: the samples whose fragment list must overflow."""
    from hairjax.camera import tile_rays

    g = geo_of(name)
    cfg = render_config(name, cutoff=cutoff)
    lo, hi = segments_of_geo(g).bounds()
    cam = camera_from_config(cfg.camera, IMAGE, IMAGE, lo.min(0), hi.max(0))
    ids = np.arange(IMAGE * IMAGE)
    origin, dirs = tile_rays(cam, jnp.asarray(ids % IMAGE, jnp.int32),
                             jnp.asarray(ids // IMAGE, jnp.int32), cfg.render.rate,
                             seed=cfg.render.seed)
    dirs = np.asarray(dirs).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(origin), dirs.shape)
    truth = oracle_truth(o, dirs, g.p0, g.p1, g.r, 0.0, FAR, 0.0)
    return sum(len(t.exact) > K for t in truth)


@pytest.mark.parametrize("name", ["overflow_far_first", "overflow_near_first"])
def test_fragment_overflow_reported_in_render_status(name):
    """The render's status counts every sample with more than k hits (exact cut-off; the
    renderer orders the tree near-first for its camera, so both scenes are near-first): as a
    list overflow or as nodes culled beyond the k-th hit."""
    m = measure_render(name)
    fail_problems(m["problems"])
    want = samples_over_k(name)
    assert want > 50
    st = m["out"].status
    flagged = st.fragment_overflow_samples + st.culled_beyond_k_samples
    assert flagged >= want, (st, want)
    assert flagged <= 2 * st.samples


@functools.cache
def _paper_walls():
    """The walls seen from 20 away with the paper's cut-off (1.13): every hit lies within 1.13 x
    the nearest, so all are found; (result, [(hits within 1.13 x, nearest first)] per ray)."""
    name = "overflow_near_first"
    g = geo_of(name)
    o = g.o.copy()
    o[:, 0] = -20.0
    res = np_tree(run_closest(tree_of(name, "aabb"), prims_of(name), jnp.asarray(o),
                              jnp.asarray(g.d), cutoff="paper"))
    within = []
    for tr in oracle_truth(o, g.d, g.p0, g.p1, g.r, 0.0, FAR, 0.0):
        near = sorted(tr.exact, key=lambda p: (tr.exact[p], p))
        within.append([p for p in near if tr.exact[p] <= 1.13 * tr.exact[near[0]] * (1 - 1e-6)])
    return res, within


def test_paper_cutoff_reports_the_overflow():
    res, within = _paper_walls()
    for i, w in enumerate(within):
        assert len(w) > K
        np.testing.assert_array_equal(res.frag_prim[i], w[:K])
        assert res.overflow[i] > 0


def test_paper_cutoff_overflow_count_is_exact():
    """Every hit found beyond the list is counted once: overflow = hits found - k (the walls'
    two hairs per wall are met in either order, so some nearer hits displace kept ones)."""
    res, within = _paper_walls()
    np.testing.assert_array_equal(res.overflow, [len(w) - K for w in within])

