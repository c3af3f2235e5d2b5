"""Hybrid AABB/OBB leaves (the paper's rule).

A leaf becomes an OBB when its AABB's volume exceeds ``factor`` (15 in the paper) times the
volume of its segment's oriented box (-r, -r, 0)-(r, r, L) in the frame where the segment starts
at the origin along +z. Internal nodes stay AABBs. An AABB-only build never calls this module
and so holds no OBB data at all.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from hairjax.geometry.obb import obb_frame


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["leaf_slot", "matrix", "size"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ObbLeaves:
    """OBB data of the leaves that chose an OBB (K of the n leaves)."""

    leaf_slot: jax.Array  # [n] int32 per leaf k (build order): row into matrix/size, or -1
    matrix: jax.Array  # [K, 3, 4] float32 world-to-local frames (hairjax.geometry.obb convention)
    size: jax.Array  # [K, 2] float32 (r, L): the local box is (-r, -r, 0)-(r, r, L)

    @property
    def count(self) -> int:
        return int(self.matrix.shape[0])


@jax.jit
def obb_choice(leaf_lo, leaf_hi, p0, p1, radius, factor):
    """[n] bool: which leaves (primitive order given by the arrays) get an OBB."""
    ext = jnp.maximum(leaf_hi - leaf_lo, 0.0)
    v_aabb = ext[:, 0] * ext[:, 1] * ext[:, 2]
    length = jnp.sqrt(jnp.sum((p1 - p0) ** 2, axis=1))
    v_obb = (2.0 * radius) ** 2 * length
    # A zero-length segment keeps its AABB: its OBB would be a flat box of zero volume.
    return (length > 0) & (v_aabb > factor * v_obb)


def hybrid_leaves(perm, p0, p1, radius, factor=15.0) -> ObbLeaves:
    """OBB data for the leaves of a tree whose leaf k holds primitive ``perm[k]``.

    ``p0, p1`` [E, 3] and ``radius`` [E] are in primitive order. The leaf AABBs are recomputed
    from the same rule as ``Segments.bounds`` (endpoints grown by r).
    """
    p0, p1, radius = (jnp.asarray(a, jnp.float32) for a in (p0, p1, radius))
    a, b, r = p0[perm], p1[perm], radius[perm]
    lo = jnp.minimum(a, b) - r[:, None]
    hi = jnp.maximum(a, b) + r[:, None]
    choose = obb_choice(lo, hi, a, b, r, jnp.float32(factor))
    slot = jnp.cumsum(choose.astype(jnp.int32)) - 1
    leaf_slot = jnp.where(choose, slot, -1).astype(jnp.int32)
    idx = jnp.flatnonzero(choose)  # host-sized: K is data dependent, so this runs eagerly
    frames = jax.vmap(lambda q0, q1: obb_frame(tuple(q0), tuple(q1)))(a[idx], b[idx])
    length = jnp.sqrt(jnp.sum((b[idx] - a[idx]) ** 2, axis=1))
    return ObbLeaves(leaf_slot=leaf_slot, matrix=frames, size=jnp.stack([r[idx], length], 1))
