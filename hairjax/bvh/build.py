"""The BVH builder: boxes and centres in, a flat tree and a primitive permutation out.

Passes (``PASSES``, each a jitted array pass; ``hairjax.bvh.pipeline`` times them one by one):
Morton codes -> sort -> Karras radix tree -> bounds (range queries) -> TRBVH rounds.
The hybrid AABB/OBB leaves are added by ``hairjax.bvh.hybrid``; the traversal layout by
``hairjax.bvh.layout``.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from hairjax.bvh import bounds, morton, radix_tree, treelets
from hairjax.errors import StatusError

PASSES = ("morton", "sort", "radix_tree", "bounds", "treelets")


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["children", "parent", "lo", "hi", "size", "perm"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class Bvh:
    """A binary BVH with one primitive per leaf, in build order.

    Internal nodes are ``0 .. n-2`` (root 0); leaf ``k`` is node ``n - 1 + k`` and holds
    primitive ``perm[k]``. TRBVH rewires internal nodes but never moves a leaf.
    """

    children: jax.Array  # [N, 2] int32 child node indices; -1 for leaves (N = 2n - 1)
    parent: jax.Array  # [N] int32 parent node index; -1 for the root
    lo: jax.Array  # [N, 3] float32 box minimum
    hi: jax.Array  # [N, 3] float32 box maximum
    size: jax.Array  # [N] int32 number of primitives under the node
    perm: jax.Array  # [n] int32 primitive held by leaf k

    @property
    def num_prims(self) -> int:
        return int(self.perm.shape[0])

    @property
    def num_nodes(self) -> int:
        return int(self.children.shape[0])


def check_inputs(lo, hi, centroids):
    """StatusError unless there is at least one primitive and all three are [n, 3]."""
    n = lo.shape[0]
    if n < 1:
        raise StatusError("bvh: no primitives to build a tree over")
    if lo.shape != (n, 3) or hi.shape != (n, 3) or centroids.shape != (n, 3):
        raise StatusError(
            f"bvh: boxes and centroids must all be [n, 3]; got {lo.shape}, {hi.shape}, "
            f"{centroids.shape}"
        )


@functools.partial(jax.jit, static_argnames=("bits",))
def morton_pass(centroids, *, bits=63):
    """Morton keys of the centroids (tuple of [n] uint32, most significant first)."""
    return (morton.morton30(centroids),) if bits == 30 else morton.morton63(centroids)


sort_pass = jax.jit(morton.sort_codes)  # (sorted keys, permutation [n] int32)
radix_pass = functools.partial(jax.jit, compiler_options=treelets.SERIAL_CPU)(  # 16 vs 24 ms
    radix_tree.radix_tree)  # on 150K keys: (children, parent, ranges)


@jax.jit
def bounds_pass(children, parent, ranges, perm, lo, hi):
    """The LBVH: node boxes by range queries over the leaves; ``lo, hi`` [n, 3] in primitive
    order."""
    node_lo, node_hi = bounds.range_bounds(lo[perm], hi[perm], ranges)
    size = (ranges[:, 1] - ranges[:, 0] + 1).astype(jnp.int32)
    return Bvh(children=children, parent=parent, lo=node_lo, hi=node_hi, size=size, perm=perm)


def run_pass(name, fn, *args, **kw):
    """The plain pass runner: ``fn(*args, **kw)`` (``hairjax.bvh.pipeline.PassClock`` is the
    timing one)."""
    del name
    return fn(*args, **kw)


def trbvh(bvh: Bvh, rounds: int = 3, gamma: int = treelets.TREELET_LEAVES, chunk=None) -> Bvh:
    """``rounds`` of treelet restructuring; the SAH cost never rises (the DP's optimum includes
    the current topology)."""
    if gamma < treelets.TREELET_LEAVES:
        raise StatusError(f"bvh: gamma = {gamma}: must be at least {treelets.TREELET_LEAVES}")
    if bvh.num_prims < treelets.TREELET_LEAVES or rounds == 0:
        return bvh
    chunk = chunk or treelets.default_chunk(bvh.num_prims)
    # All rounds in one jitted call: no dispatch or host round trip between rounds.
    children, parent, lo, hi, size = treelets.restructure(
        bvh.children, bvh.parent, bvh.lo, bvh.hi, bvh.size, rounds=rounds, chunk=chunk,
        gamma=gamma)
    return dataclasses.replace(bvh, children=children, parent=parent, lo=lo, hi=hi, size=size)


def build(lo, hi, centroids, *, bits=63, rounds=3, gamma=treelets.TREELET_LEAVES,
          run=run_pass) -> Bvh:
    """LBVH (+ TRBVH when ``rounds`` > 0) over primitive boxes ``lo, hi`` and ``centroids``.

    Each of ``PASSES`` runs through ``run(name, fn, *args, **kw)``: the timed build
    (``hairjax.bvh.pipeline``) passes a clock there, so that it times this very sequence."""
    lo, hi, centroids = (jnp.asarray(a, jnp.float32) for a in (lo, hi, centroids))
    check_inputs(lo, hi, centroids)
    keys = run("morton", morton_pass, centroids, bits=bits)
    keys, perm = run("sort", sort_pass, keys)
    children, parent, ranges = run("radix_tree", radix_pass, keys)
    lbvh = run("bounds", bounds_pass, children, parent, ranges, perm, lo, hi)
    return run("treelets", trbvh, lbvh, rounds=rounds, gamma=gamma)
