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

# Fields that reference the scene's segment arrays rather than own memory (``nbytes`` leaves
# them out): the renderer passes the arrays its ``Prims`` hold, the same device buffers.
SHARED_FIELDS = ("seg_p0", "seg_p1", "seg_radius")


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["lo", "hi", "skip", "prim", "obb_slot", "obb_matrix", "obb_size", "is_obb",
                 "seg_p0", "seg_p1", "seg_radius"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class Threaded:
    """A BVH ready for traversal (N nodes in depth-first order, K OBB leaves, E segments).

    Three kinds (``storage``): AABB (every OBB field None), hybrid "matrix" (``obb_slot``,
    ``obb_matrix``, ``obb_size``) and hybrid "derived" (``is_obb`` and the ``seg_*`` references:
    the traversal rebuilds an OBB leaf's frame from its segment, ``hairjax.bvh.hybrid``).
    """

    lo: jax.Array  # [N, 3] float32 AABB minimum (an OBB leaf keeps its world AABB here too)
    hi: jax.Array  # [N, 3] float32 AABB maximum
    skip: jax.Array  # [N] int32 first node after this node's subtree (N: the walk ends)
    prim: jax.Array  # [N] int32 primitive of a leaf; -1 for internal nodes
    obb_slot: jax.Array | None = None  # matrix: [N] int32 obb_matrix row of an OBB leaf, else -1
    obb_matrix: jax.Array | None = None  # matrix: [K, 3, 4] float32 world-to-local leaf frames
    obb_size: jax.Array | None = None  # matrix: [K, 2] float32 (r, L) of each OBB leaf's box
    is_obb: jax.Array | None = None  # derived: [N] bool, True for an OBB leaf (1 byte per node)
    seg_p0: jax.Array | None = None  # derived: [E, 3] float32 segment starts (shared, not owned)
    seg_p1: jax.Array | None = None  # derived: [E, 3] float32 segment ends (shared)
    seg_radius: jax.Array | None = None  # derived: [E] float32 radii (shared)

    @property
    def num_nodes(self) -> int:
        return int(self.skip.shape[0])

    @property
    def hybrid(self) -> bool:
        return self.obb_slot is not None or self.is_obb is not None

    @property
    def storage(self) -> str | None:
        """"matrix" or "derived" for a hybrid layout, None for an AABB one."""
        if self.obb_slot is not None:
            return "matrix"
        return "derived" if self.is_obb is not None else None

    def owned(self) -> Threaded:
        """This layout without the shared ``seg_*`` references: the arrays that are the BVH's
        own (what ``nbytes`` counts, what moving the BVH to a device copies)."""
        return dataclasses.replace(self, **{f: None for f in SHARED_FIELDS})

    def nbytes(self) -> dict[str, int]:
        """Bytes of each array the layout owns (the shared ``seg_*`` references excluded)."""
        out = {}
        for f in dataclasses.fields(self):
            a = getattr(self, f.name)
            if a is not None and f.name not in SHARED_FIELDS:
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

    The hybrid storage is ``obb``'s (``hairjax.bvh.hybrid.hybrid_leaves``). With ``eye`` (a
    camera position), each node's nearer child comes first (``near_first``).
    """
    eye = None if eye is None else jnp.asarray(eye, jnp.float32)
    slot = None if obb is None else obb.leaf_slot
    flag = obb is not None and obb.storage == "derived"
    lo, hi, skip, prim, node_slot = _thread_arrays(bvh, slot, eye, flag=flag)
    extra = {}
    if obb is not None:
        if obb.storage == "matrix":
            extra = {"obb_slot": node_slot, "obb_matrix": obb.matrix, "obb_size": obb.size}
        else:
            # the segment arrays are attached here, outside the jit, so that they stay the
            # very buffers the render's Prims hold (``SHARED_FIELDS``)
            extra = {"is_obb": node_slot, "seg_p0": obb.p0, "seg_p1": obb.p1,
                     "seg_radius": obb.radius}
    return Threaded(lo=lo, hi=hi, skip=skip, prim=prim, **extra)


# One jitted pass, not ~15 eager ops: each eager op on new shapes is its own XLA compile (25-180
# ms each on the 2-core CPU, ~1.5 s of a cold default render's set-up).
@functools.partial(jax.jit, static_argnames=("flag",))
def _thread_arrays(bvh: Bvh, leaf_slot, eye, *, flag):
    """(lo, hi, skip, prim, node slot) in depth-first order; the slot [N] int32 (-1: no OBB), or
    with ``flag`` the bool [N] "is an OBB leaf"; None without ``leaf_slot``."""
    n = bvh.num_prims
    children = bvh.children
    if eye is not None:
        children = near_first(children, bvh.lo, bvh.hi, eye)
    pos = preorder(children, bvh.parent, bvh.size)
    skip_of = pos + 2 * bvh.size - 1  # a subtree of s leaves spans 2s - 1 nodes
    internal = jnp.full((n - 1,), -1, jnp.int32)
    scatter = lambda a: jnp.zeros_like(a).at[pos].set(a)
    slot = None if leaf_slot is None else scatter(jnp.concatenate([internal, leaf_slot]))
    if flag:
        slot = slot >= 0
    return (scatter(bvh.lo), scatter(bvh.hi), scatter(skip_of.astype(jnp.int32)),
            scatter(jnp.concatenate([internal, bvh.perm])), slot)

