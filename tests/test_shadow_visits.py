"""The shadow-ray visit counters (hairjax.traverse.visits): the same walk as the any-hit
kernel, and counts that add up to its own ``tests`` counters; the renderer's walk, whose leaf
boxes gate their cylinder tests, against the walk that tests every leaf's cylinder."""

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.traverse import visits
from hairjax.traverse.anyhit import shadow_kernel_of
from hairjax.traverse.pool import run_pool
from tests.test_traverse import E, R, scene


def test_counts_add_up_to_the_walks_own_counters():
    trees, prims, (p0, p1, r, _), o, d = scene()
    tree = trees["hybrid"]
    tmax = np.full(R, 4.0, np.float32)
    tmax[::3] = 2.0
    skip = (np.arange(R) % E).astype(np.int32)
    o, d, tmax, skip = (jnp.asarray(a) for a in (o, d, tmax, skip))

    def ray_of(i):
        return o[i], d[i], tmax[i], skip[i]

    depth = visits.node_depths(tree)
    dmax = int(depth.max()) + 1
    run = jax.jit(lambda kern: run_pool(kern, R, R, lanes=64, refill_every=3)[0],
                  static_argnums=0)
    base = jax.tree_util.tree_map(np.asarray, run(shadow_kernel_of(tree, prims, ray_of,
                                                                   leaf_box=False)))
    got = jax.tree_util.tree_map(np.asarray, run(visits.shadow_visit_kernel(
        tree, prims, ray_of, depth, dmax)))
    np.testing.assert_array_equal(got["trans"], base["trans"])  # the same walk
    np.testing.assert_array_equal(got["tests"], base["tests"])
    tally = got["tally"].reshape(R, 4, dmax)
    np.testing.assert_array_equal(tally.sum(axis=(1, 2)), got["tests"][:, 0])
    leaf_visits = tally[:, 2:].sum(axis=(1, 2))
    np.testing.assert_array_equal(leaf_visits, got["leaves"])
    # every leaf reached is tested but the own segment's, at most one per ray
    assert ((got["leaves"] - got["tests"][:, 1]) >= 0).all()
    assert ((got["leaves"] - got["tests"][:, 1]) <= 1).all()
    # a hit lies in its leaf's box: entered boxes = hits + entered boxes without a hit
    np.testing.assert_array_equal(tally[:, 2].sum(axis=1), got["hits"] + got["leaf_box_no_hit"])
    assert (got["leaf_box_no_hit"] > 0).any() and (tally[:, 3].sum(axis=1) > 0).any()
    # depths: the root is the only node at 0, every internal node has two children one deeper
    assert (depth == 0).sum() == 1 and (tally[:, 0, 0] + tally[:, 1, 0] == 1).all()
    # The renderer's walk: a leaf's cylinder is tested only inside its AABB. The same visits
    # and the same transmittance, bit for bit (a box holds its cylinder, and the order of the
    # hits is the walk's, which the gate does not change), with one cylinder test per leaf box
    # entered, but the own segment's.
    gated = jax.tree_util.tree_map(np.asarray, run(shadow_kernel_of(tree, prims, ray_of)))
    np.testing.assert_array_equal(gated["trans"], base["trans"])
    np.testing.assert_array_equal(gated["tests"][:, 0], base["tests"][:, 0])
    entered = tally[:, 2].sum(axis=1)
    assert ((entered - gated["tests"][:, 1] >= 0) & (entered - gated["tests"][:, 1] <= 1)).all()
    assert gated["tests"][:, 1].sum() < base["tests"][:, 1].sum()
    assert (base["trans"] < 1).any() and (base["trans"] > 0).any()  # hits, and light through
    ratio = visits.volume_ratios(tree, p0, p1, r)
    leaf = np.asarray(tree.prim) >= 0
    assert (ratio[leaf] >= 4 / np.pi * 0.999).all()  # a box holds its cylinder
