"""Hybrid AABB/OBB leaves (the paper's rule).

A leaf becomes an OBB when its AABB's volume exceeds ``factor`` (15 in the paper) times the
volume of its segment's oriented box (-r, -r, 0)-(r, r, L) in the frame where the segment starts
at the origin along +z. Internal nodes stay AABBs. An AABB-only build never calls this module
and so holds no OBB data at all.

Two storages of the OBB leaves (``STORAGES``; the layout, ``hairjax.bvh.layout``, follows):

* ``"derived"`` (default): only which leaves are OBBs (1 byte per node in the layout). A leaf
  holds exactly one segment and its frame and size (r, L) are a pure function of that segment's
  endpoints and radius, which the traversal loads anyway; it rebuilds them with the same
  function (``hairjax.geometry.obb.segment_frame``), so the box is the same box. Memory: +1/32
  of the AABB layout (+3.1%).
* ``"matrix"``: the paper's "store the world-to-local matrix": a [3, 4] float32 frame and the
  size (r, L) per OBB leaf plus a per-node slot, 56 bytes per OBB leaf and 4 per node
  (+65..83% over the AABB layout on the grooms, whose leaves are 60-81% OBBs).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.errors import ConfigError
from hairjax.geometry.obb import obb_frame, segment_length

STORAGES = ("derived", "matrix")


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["leaf_slot", "matrix", "size", "p0", "p1", "radius"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ObbLeaves:
    """OBB data of the leaves that chose an OBB (K of the n leaves).

    "matrix" storage: ``matrix`` and ``size`` set, ``p0, p1, radius`` None. "derived": the
    reverse, ``p0, p1, radius`` being the segment arrays the frames are rebuilt from (the
    layout references them, it does not copy them).
    """

    leaf_slot: jax.Array  # [n] int32 per leaf k (build order): row into matrix/size (or the
    # OBB's rank among the OBB leaves, derived), or -1 for an AABB leaf
    matrix: jax.Array | None  # [K, 3, 4] float32 world-to-local frames (geometry.obb convention)
    size: jax.Array | None  # [K, 2] float32 (r, L): the local box is (-r, -r, 0)-(r, r, L)
    p0: jax.Array | None = None  # [E, 3] float32 segment starts, primitive order (derived)
    p1: jax.Array | None = None  # [E, 3] float32 segment ends (derived)
    radius: jax.Array | None = None  # [E] float32 radii (derived)

    @property
    def storage(self) -> str:
        return "matrix" if self.matrix is not None else "derived"

    @property
    def count(self) -> int:
        if self.matrix is not None:
            return int(self.matrix.shape[0])
        # on the host: slots are 0..K-1 in order, -1 elsewhere (an eager jnp reduction here was
        # two more XLA compiles per scene size)
        slot = np.asarray(self.leaf_slot)
        return int(slot.max()) + 1 if slot.size else 0


@jax.jit
def obb_choice(leaf_lo, leaf_hi, p0, p1, radius, factor):
    """[n] bool: which leaves (primitive order given by the arrays) get an OBB."""
    ext = jnp.maximum(leaf_hi - leaf_lo, 0.0)
    v_aabb = ext[:, 0] * ext[:, 1] * ext[:, 2]
    length = jnp.sqrt(jnp.sum((p1 - p0) ** 2, axis=1))
    v_obb = (2.0 * radius) ** 2 * length
    # A zero-length segment keeps its AABB: its OBB would be a flat box of zero volume.
    return (length > 0) & (v_aabb > factor * v_obb)


@jax.jit
def _leaf_slots(perm, p0, p1, radius, factor):
    """[n] int32 leaf slots (row among the OBB leaves, or -1) of the leaves in build order.

    The leaf AABBs are recomputed from the same rule as ``Segments.bounds`` (endpoints grown by
    r). Fixed shapes: one compilation per scene size, whatever K.
    """
    a, b, r = p0[perm], p1[perm], radius[perm]
    lo = jnp.minimum(a, b) - r[:, None]
    hi = jnp.maximum(a, b) + r[:, None]
    choose = obb_choice(lo, hi, a, b, r, factor)
    slot = jnp.cumsum(choose.astype(jnp.int32)) - 1
    return jnp.where(choose, slot, -1).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("k",))
def _matrix_rows(leaf_slot, perm, p0, p1, radius, *, k):
    """The K = ``k`` OBB leaves' frames [k, 3, 4] and sizes [k, 2], in slot order.

    K is data dependent, so it is static here (one compilation per K: the "matrix" storage's
    price; "derived" never needs K).
    """
    idx = jnp.nonzero(leaf_slot >= 0, size=k)[0]
    q = perm[idx]
    a, b, r = p0[q], p1[q], radius[q]
    frames = jax.vmap(lambda q0, q1: obb_frame(tuple(q0), tuple(q1)))(a, b)
    length = jax.vmap(lambda q0, q1: segment_length(tuple(q0), tuple(q1)))(a, b)
    return frames, jnp.stack([r, length], 1)


def hybrid_leaves(perm, p0, p1, radius, factor=15.0, storage: str = "derived") -> ObbLeaves:
    """OBB data for the leaves of a tree whose leaf k holds primitive ``perm[k]``.

    ``p0, p1`` [E, 3] and ``radius`` [E] are in primitive order; ``storage`` one of
    ``STORAGES``. For "derived" pass the very arrays the traversal's ``Prims`` hold (float32
    device arrays are used as they are, not copied), so that the layout shares their memory.
    """
    if storage not in STORAGES:
        raise ConfigError(f"OBB storage {storage!r}: must be one of {', '.join(STORAGES)}")
    p0, p1, radius = (jnp.asarray(a, jnp.float32) for a in (p0, p1, radius))
    leaf_slot = _leaf_slots(perm, p0, p1, radius, jnp.float32(factor))
    if storage == "derived":
        return ObbLeaves(leaf_slot=leaf_slot, matrix=None, size=None, p0=p0, p1=p1,
                         radius=radius)
    k = int(jnp.max(leaf_slot)) + 1 if leaf_slot.shape[0] else 0
    frames, size = _matrix_rows(leaf_slot, perm, p0, p1, radius, k=k)
    return ObbLeaves(leaf_slot=leaf_slot, matrix=frames, size=size)
