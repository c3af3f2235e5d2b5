"""experiments/proto_wide_bvh.py: the wide-node collapse and walk against the float64 oracle."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_traverse import E, R
from test_traverse import scene as traverse_scene

from hairjax.oracle import all_hits_np
from hairjax.traverse.pool import run_pool
from hairjax.traverse.prims import Prims


def scene():
    """test_traverse's segments and rays (its AABB tree): (tree, (p0, p1, r), o, d)."""
    trees, _, (p0, p1, r, _), o, d = traverse_scene()
    return trees["aabb"], (p0, p1, r), o, d


@pytest.mark.parametrize("width", [2, 4, 8])
def test_collapse_keeps_every_segment_once_and_every_node_one_parent(experiment_script, width):
    wide = experiment_script("proto_wide_bvh")
    tree, (p0, p1, r), _, _ = scene()
    lo, hi, child = wide.collapse(tree, width)
    real = lo[..., 0] < wide.EMPTY_LO  # an unused slot has the empty box
    leaf = real & (child < 0)
    assert sorted((-child[leaf] - 1).tolist()) == list(range(E))
    assert sorted(child[real & (child >= 0)].tolist()) == list(range(1, child.shape[0]))
    assert (real.sum(axis=1) >= 2).all() and (real[:, :2]).all()  # slots fill from the front
    # a leaf child's box holds its cylinder
    k, j = np.nonzero(leaf)
    s = -child[k, j] - 1
    np.testing.assert_array_less(lo[k, j], np.minimum(p0[s], p1[s]) - r[s, None] + 1e-6)
    np.testing.assert_array_less(np.maximum(p0[s], p1[s]) + r[s, None] - 1e-6, hi[k, j])


@pytest.mark.parametrize("width,stack", [(2, 32), (4, 24), (8, 24)])
def test_wide_walk_finds_the_oracles_closest_hit(experiment_script, width, stack):
    wide = experiment_script("proto_wide_bvh")
    tree, (p0, p1, r), o, d = scene()
    arrays = [jnp.asarray(a) for a in wide.collapse(tree, width)]
    prims = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), None, None)
    kern = wide.wide_kernel(*arrays, prims, jnp.asarray(o), jnp.asarray(d), stack=stack)
    res = jax.tree_util.tree_map(np.asarray, jax.jit(
        lambda: run_pool(kern, R, R, lanes=32, refill_every=3)[0])())
    assert (res["overflow"] == 0).all()
    hits = 0
    for i in range(R):
        t, idx = all_hits_np(o[i], d[i], p0, p1, r)
        if len(t) == 0:
            assert res["prim"][i] == -1
            continue
        hits += 1
        assert res["prim"][i] == idx[0]
        np.testing.assert_allclose(res["t"][i], t[0], rtol=1e-5, atol=1e-6)
    assert hits > R // 4  # the rays aim into the hair: most of them must hit


def test_a_tiny_stack_counts_its_overflow(experiment_script):
    wide = experiment_script("proto_wide_bvh")
    tree, (p0, p1, r), o, d = scene()
    arrays = [jnp.asarray(a) for a in wide.collapse(tree, 8)]
    prims = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), None, None)
    kern = wide.wide_kernel(*arrays, prims, jnp.asarray(o), jnp.asarray(d), stack=1)
    res = jax.jit(lambda: run_pool(kern, R, R, lanes=32, refill_every=3)[0])()
    assert int(np.asarray(res["overflow"]).sum()) > 0


def test_quick_run_prints_the_table_and_bad_arguments_exit_2(experiment_script, capsys):
    wide = experiment_script("proto_wide_bvh")
    assert wide.main(["--quick", "--size", "24", "--widths", "4", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    assert "W=4 S=24" in out and "| binary |" in out and "overflow 0" in out
    assert wide.main(["--quick", "--widths", "1"]) == 2
    assert "widths must be >= 2" in capsys.readouterr().err
