"""Extreme cases' trees (``hairjax.bench.extremes``): the suite's padded OBB leaves follow the
hybrid rule and match the library, and a radix-tree chain deeper than 64 walks exactly."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from extremes_util import fail_problems

from hairjax.bench.extremes.kernels import bvh_of, geo_of, hybrid_leaves_padded
from hairjax.bench.extremes.measure import measure_closest
from hairjax.bvh import hybrid


def _padded_and_bvh(name):
    g = geo_of(name)
    bvh, _ = bvh_of(name)
    ours = hybrid_leaves_padded(bvh.perm, jnp.asarray(g.p0), jnp.asarray(g.p1),
                                jnp.asarray(g.r), jnp.float32(15.0))
    return g, bvh, jax.tree_util.tree_map(np.asarray, ours)


def test_hybrid_padding_follows_the_rule():
    """The suite's padded OBB leaves: the paper's rule (AABB volume > 15 x OBB volume, never a
    zero-length segment) and the host frame builder's frames (``obb_frames_np``)."""
    from hairjax.geometry.obb import obb_frames_np

    g, bvh, ours = _padded_and_bvh("zero_length")
    perm = np.asarray(bvh.perm)
    a, b, r = g.p0[perm].astype(np.float64), g.p1[perm].astype(np.float64), g.r[perm]
    ext = np.maximum(a, b) - np.minimum(a, b) + 2 * r[:, None]
    length = np.linalg.norm(b - a, axis=1)
    choose = (length > 0) & (ext.prod(1) > 15.0 * (2 * r) ** 2 * length)
    np.testing.assert_array_equal(ours.leaf_slot >= 0, choose)
    k = int(choose.sum())
    assert 0 < k < len(perm)
    np.testing.assert_array_equal(ours.leaf_slot[choose], np.arange(k))
    np.testing.assert_allclose(ours.matrix[:k], obb_frames_np(a[choose], b[choose]), atol=1e-6)
    np.testing.assert_allclose(ours.size[:k], np.c_[r[choose], length[choose]], rtol=1e-6)
    assert not ours.matrix[k:].any()


@pytest.mark.slow
def test_hybrid_padding_matches_library():
    """... and equals ``hybrid.hybrid_leaves`` (rows 0..K-1); slow: the library's eager ops
    compile for the data-dependent K."""
    g, bvh, ours = _padded_and_bvh("zero_length")
    lib = hybrid.hybrid_leaves(bvh.perm, g.p0, g.p1, g.r, factor=15.0, storage="matrix")
    np.testing.assert_array_equal(ours.leaf_slot, np.asarray(lib.leaf_slot))
    k = lib.count
    np.testing.assert_allclose(ours.matrix[:k], np.asarray(lib.matrix), atol=1e-6)
    np.testing.assert_array_equal(ours.size[:k], np.asarray(lib.size))


def test_deep_tree_needs_no_stack():
    """The deep_tree case's radix tree is a chain deeper than a 64-entry stack would allow;
    the threaded walk's results (test_closest_k_matches_oracle[deep_tree-*]) are exact."""
    _, stats = bvh_of("deep_tree")
    assert stats["depth"] > 64, stats
    m = measure_closest("deep_tree", "aabb")
    fail_problems(m["problems"])
