"""The traversal layout: nodes in depth-first order with a skip index per node.

A stackless ("threaded") walk visits node i; on a box hit it goes to i + 1 (the first child, or
the next node after a leaf's test), on a miss to ``skip[i]``, the first node after i's subtree;
it ends at N. No stack means no stack overflow and a small per-lane state, which is what lets a
pool of lanes take new rays cheaply (``hairjax.traverse``). The price: children are visited in a
fixed order, not nearest first; the cut-off distance (paper section 2) recovers most of that.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from hairjax.bvh.build import Bvh
from hairjax.bvh.hybrid import ObbLeaves
from hairjax.bvh.treelets import path_sums


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["lo", "hi", "skip", "prim", "obb_slot", "obb_matrix", "obb_size"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class Threaded:
    """A BVH ready for traversal (N nodes in depth-first order, K OBB leaves)."""

    lo: jax.Array  # [N, 3] float32 AABB minimum (an OBB leaf keeps its world AABB here too)
    hi: jax.Array  # [N, 3] float32 AABB maximum
    skip: jax.Array  # [N] int32 first node after this node's subtree (N: the walk ends)
    prim: jax.Array  # [N] int32 primitive of a leaf; -1 for internal nodes
    obb_slot: jax.Array | None  # [N] int32 row of obb_matrix for an OBB leaf, else -1
    obb_matrix: jax.Array | None  # [K, 3, 4] float32 world-to-local leaf frames
    obb_size: jax.Array | None  # [K, 2] float32 (r, L) of each OBB leaf's local box

    @property
    def num_nodes(self) -> int:
        return int(self.skip.shape[0])

    @property
    def hybrid(self) -> bool:
        return self.obb_slot is not None

    def nbytes(self) -> dict[str, int]:
        out = {}
        for f in dataclasses.fields(self):
            a = getattr(self, f.name)
            if a is not None:
                out[f.name] = int(a.size * a.dtype.itemsize)
        return out


@jax.jit
def preorder(children, parent, size):
    """[N] int32 depth-first (left first) position of every node, by pointer jumping.

    A node's position is the sum, along its path from the root, of each step's offset: 1 into
    a left child, 1 + (nodes under the left sibling) into a right child.
    """
    num = children.shape[0]
    p = jnp.maximum(parent, 0)
    is_left = children[p, 0] == jnp.arange(num)
    left_nodes = 2 * size[children[p, 0]] - 1
    step = jnp.where(parent < 0, 0, jnp.where(is_left, 1, 1 + left_nodes)).astype(jnp.int32)
    return path_sums(parent, step)


@jax.jit
def near_first(children, lo, hi, eye):
    """Children swapped so the one nearer ``eye`` [3] comes first (ties: nearer centre).

    A stackless walk cannot choose the near child per ray, but every primary ray starts at the
    eye: visiting the nearer subtree first finds near hits early, and the cut-off distance then
    culls the far subtree. For the rays of one pinhole camera this is the order a per-ray
    ordered traversal would take at almost every node.
    """
    c = jnp.maximum(children, 0)
    e = eye[None, None, :]
    gap = jnp.maximum(jnp.maximum(lo[c] - e, e - hi[c]), 0.0)  # [N, 2, 3]
    dist = jnp.sum(gap * gap, axis=-1)
    centre = 0.5 * (lo[c] + hi[c]) - e
    cdist = jnp.sum(centre * centre, axis=-1)
    swap = (dist[:, 1] < dist[:, 0]) | ((dist[:, 1] == dist[:, 0]) & (cdist[:, 1] < cdist[:, 0]))
    swap = swap & (children[:, 0] >= 0)
    return jnp.where(swap[:, None], children[:, ::-1], children)


def thread(bvh: Bvh, obb: ObbLeaves | None = None, eye=None) -> Threaded:
    """Reorder ``bvh`` depth-first and attach OBB leaf data (hybrid) or none (AABB).

    With ``eye`` (a camera position), each node's nearer child comes first (``near_first``).
    """
    n = bvh.num_prims
    num = bvh.num_nodes
    children = bvh.children
    if eye is not None:
        children = near_first(children, bvh.lo, bvh.hi, jnp.asarray(eye, jnp.float32))
    pos = preorder(children, bvh.parent, bvh.size)
    skip_of = pos + 2 * bvh.size - 1  # a subtree of s leaves spans 2s - 1 nodes
    leaf_prim = jnp.concatenate([jnp.full((n - 1,), -1, jnp.int32), bvh.perm])
    scatter = lambda a: jnp.zeros_like(a).at[pos].set(a)
    obb_slot = obb_matrix = obb_size = None
    if obb is not None:
        slot = jnp.concatenate([jnp.full((n - 1,), -1, jnp.int32), obb.leaf_slot])
        obb_slot, obb_matrix, obb_size = scatter(slot), obb.matrix, obb.size
    del num
    return Threaded(
        lo=scatter(bvh.lo),
        hi=scatter(bvh.hi),
        skip=scatter(skip_of.astype(jnp.int32)),
        prim=scatter(leaf_prim),
        obb_slot=obb_slot,
        obb_matrix=obb_matrix,
        obb_size=obb_size,
    )
