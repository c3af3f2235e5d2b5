"""Primitive arrays on the device, and the per-primitive queries every kernel shares."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.geometry.aabb import ray_aabb
from hairjax.geometry.cylinder import ray_cylinder
from hairjax.geometry.obb import matrix_frame, ray_obb, segment_frame, segment_length
from hairjax.hair import Segments


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["p0", "p1", "radius", "transparency", "colors", "ends"],
    meta_fields=["default_transparency", "default_color", "may_be_opaque"],
)
@dataclasses.dataclass(frozen=True)
class Prims:
    """Segments as device arrays; per-segment colour/transparency only where the hair has them."""

    p0: jax.Array  # [E, 3] float32
    p1: jax.Array  # [E, 3] float32
    radius: jax.Array  # [E] float32
    transparency: jax.Array | None  # [E] float32, or None: default_transparency everywhere
    colors: jax.Array | None  # [E, 3] float32, or None: default_color everywhere
    default_transparency: float = 0.0
    default_color: tuple = (1.0, 1.0, 1.0)
    # [E] int8 strand-end flags (bit 1: p0 is a strand end, bit 2: p1 is), or None: only the
    # cone tracer's analytic coverage reads them (``hairjax.traverse.cone.strand_ends`` derives
    # them from segment adjacency when absent).
    ends: jax.Array | None = None
    # False only where ``transparency`` is known to hold no 0 (checked on the host when the arrays
    # are made): then no traversal looks for opaque hits (``opacity``). True is always safe.
    may_be_opaque: bool = True

    @classmethod
    def from_segments(cls, seg: Segments, with_ends: bool = False) -> Prims:
        opt = lambda a: None if a is None else jnp.asarray(a, jnp.float32)
        ends = jnp.asarray(strand_end_flags(seg.strand)) if with_ends else None
        return cls(
            p0=jnp.asarray(seg.p0, jnp.float32),
            p1=jnp.asarray(seg.p1, jnp.float32),
            radius=jnp.asarray(seg.radius, jnp.float32),
            transparency=opt(seg.transparency),
            colors=opt(seg.colors),
            default_transparency=float(seg.default_transparency),
            default_color=tuple(float(c) for c in seg.default_color),
            ends=ends,
            may_be_opaque=seg.transparency is None or bool(np.any(seg.transparency <= 0)),
        )

    def tau(self, prim):
        """Transmittance of one crossing of segment ``prim`` (its transparency)."""
        if self.transparency is None:
            return jnp.float32(self.default_transparency)
        return self.transparency[prim]

    @property
    def opacity(self) -> str:
        """"never", "always" or "per-segment": which segments may be opaque (transparency 0).

        Static, so that a kernel for hair without opaque segments does no work for them, and one
        for all-opaque hair (the peer comparison's) needs no per-hit lookup.
        """
        if self.transparency is None:
            return "always" if self.default_transparency <= 0 else "never"
        return "per-segment" if self.may_be_opaque else "never"

    def is_opaque(self, prim):
        """True where a crossing of segment ``prim`` lets no light through (tau <= 0)."""
        kind = self.opacity
        if kind == "per-segment":
            return self.transparency[prim] <= 0
        return jnp.bool_(kind == "always")

    def color(self, prim):
        if self.colors is None:
            return jnp.asarray(self.default_color, jnp.float32)
        return self.colors[prim]

    def tangent(self, prim):
        """Unit axis of segment ``prim`` as a 3-tuple (zero-length: +z)."""
        a = self.p1[prim] - self.p0[prim]
        n = jnp.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        ok = n > 0
        s = jnp.where(ok, n, 1.0)
        return tuple(jnp.where(ok, a[i] / s, jnp.float32(i == 2)) for i in range(3))


def strand_end_flags(strand) -> np.ndarray:
    """[E] int8 from the per-segment strand index: bit 1 if a segment is the first of its strand
    (its p0 is a strand end), bit 2 if it is the last (its p1 is)."""
    strand = np.asarray(strand)
    n = strand.shape[0]
    first = np.ones(n, bool)
    last = np.ones(n, bool)
    if n > 1:
        same = strand[1:] == strand[:-1]
        first[1:] = ~same
        last[:-1] = ~same
    return (first.astype(np.int8) + 2 * last.astype(np.int8)).astype(np.int8)


def leaf_obb(tree, i):
    """The OBB of node ``i`` of a hybrid tree: ``(frame, r, L, is_obb)``.

    ``frame`` is ``((e1, e2, w), p0)`` (``hairjax.geometry.obb.segment_frame``), meaningful only
    where ``is_obb``. "matrix" storage reads it from the stored matrix; "derived" rebuilds it
    from the leaf's segment with the function that built the matrix, so the two give the same
    box (bit for bit when compiled alone; inside a fused walk XLA:CPU may contract a*b + c into
    an FMA differently for a computed than for a loaded frame, moving the box by an ulp, far
    inside OBB_PAD: both hold the cylinder). Float32: the frame is relative to the segment's
    own float32 p0 (local x = R (x - p0), as the matrix convention), so the only large
    quantity, |o - p0| for a far camera, enters through one subtraction against the exact
    endpoint, never through a precomputed R p0; w comes from p1 - p0, exact per coordinate for
    endpoints within a factor 2 of each other (Sterbenz). The box is as accurate as the stored
    one, and is the box of the very numbers ``ray_cylinder`` tests (L as it measures it).
    An internal node gets segment 0's box (``prim`` -1, clamped), which ``is_obb`` discards.
    """
    if tree.obb_slot is not None:
        slot = tree.obb_slot[i]
        k = jnp.maximum(slot, 0)
        size = tree.obb_size[k]
        return matrix_frame(tree.obb_matrix[k]), size[0], size[1], slot >= 0
    p = jnp.maximum(tree.prim[i], 0)
    a, b = tree.seg_p0[p], tree.seg_p1[p]
    a, b = (a[0], a[1], a[2]), (b[0], b[1], b[2])
    return segment_frame(a, b), tree.seg_radius[p], segment_length(a, b), tree.is_obb[i]


def node_aabb_hit(tree, i, o, inv, tmax):
    """The AABB test of node ``i`` (every node has one, an OBB leaf too): (hit, t_enter)."""
    lo, hi = tree.lo[i], tree.hi[i]
    return ray_aabb(o, inv, (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]), 0.0, tmax)


def node_box_hit(tree, i, o, d, inv, tmax):
    """Box test of node ``i`` for a ray: its AABB, or its OBB for a hybrid OBB leaf.

    Returns (hit, t_enter). For a hybrid tree both tests are evaluated and one is selected
    (under vmap a branch would run both anyway).
    """
    hit, t_enter = node_aabb_hit(tree, i, o, inv, tmax)
    if not tree.hybrid:
        return hit, t_enter
    frame, r, length, is_obb = leaf_obb(tree, i)
    ohit, ot = ray_obb(frame, r, length, o, d, 0.0, tmax)
    return jnp.where(is_obb, ohit, hit), jnp.where(is_obb, ot, t_enter)


def prim_hit(prims, prim, o, d, tmin, tmax):
    """Ray vs segment ``prim``: (hit, t)."""
    a, b = prims.p0[prim], prims.p1[prim]
    hit, t, _, _, _, _ = ray_cylinder(
        o, d, (a[0], a[1], a[2]), (b[0], b[1], b[2]), prims.radius[prim], tmin, tmax
    )
    return hit, t
