"""Node bounds of a radix tree as range queries over the sorted leaves.

Every node of a Karras tree covers a contiguous range [first, last] of sorted primitives, so its
box is a range-union of leaf boxes. A sparse table answers every such query with two lookups at
level k = floor(log2(len)); building the table one level at a time and answering the queries of
that level as it passes keeps memory at O(n) (a full table would be O(n log n): 1.8 GB for the
3.4M-segment curly scene) and does O(n log n) work in log n flat, fully parallel passes. The
alternative, bottom-up passes that wait for both children, needs one pass per tree level
(each touching every node), and the depth of a hair LBVH is several times log n.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax


def _floor_log2(x):
    """floor(log2(x)) for int32 x >= 1."""
    return 31 - lax.clz(x.astype(jnp.uint32)).astype(jnp.int32)


def range_bounds(lo, hi, ranges):
    """Union of leaf boxes over each range.

    ``lo, hi`` [n, 3] float32 boxes in sorted order; ``ranges`` [m, 2] int32 inclusive
    [first, last]. Returns ([m, 3], [m, 3]).
    """
    n = lo.shape[0]
    first, last = ranges[:, 0], ranges[:, 1]
    level = _floor_log2(last - first + 1)  # [m]
    levels = max(1, int(n).bit_length())

    def body(k, state):
        tlo, thi, qlo, qhi = state
        width = jnp.left_shift(jnp.int32(1), k)
        a = first
        b = jnp.clip(last - width + 1, 0, n - 1)
        here = (level == k)[:, None]
        qlo = jnp.where(here, jnp.minimum(tlo[a], tlo[b]), qlo)
        qhi = jnp.where(here, jnp.maximum(thi[a], thi[b]), qhi)
        # Next level: entry i covers [i, i + 2 * width); entries running off the end keep
        # their own value, which is never read for a query of that level.
        nxt = jnp.clip(jnp.arange(n) + width, 0, n - 1)
        tlo = jnp.minimum(tlo, tlo[nxt])
        thi = jnp.maximum(thi, thi[nxt])
        return tlo, thi, qlo, qhi

    m = ranges.shape[0]
    init = (lo, hi, jnp.zeros((m, 3), lo.dtype), jnp.zeros((m, 3), hi.dtype))
    _, _, qlo, qhi = lax.fori_loop(0, levels, body, init)
    return qlo, qhi


def refit(children, lo, hi):
    """Recompute every internal box from the leaf boxes, for any topology.

    Iterates ``box = union(children's boxes)`` over all nodes to the fixed point, which is
    reached after (tree height) passes whatever the internal boxes held before.
    """

    def cond(state):
        return state[2]

    def body(state):
        lo, hi, _ = state
        internal = children[:, 0] >= 0
        c0 = jnp.maximum(children[:, 0], 0)
        c1 = jnp.maximum(children[:, 1], 0)
        nlo = jnp.where(internal[:, None], jnp.minimum(lo[c0], lo[c1]), lo)
        nhi = jnp.where(internal[:, None], jnp.maximum(hi[c0], hi[c1]), hi)
        changed = jnp.any(nlo != lo) | jnp.any(nhi != hi)
        return nlo, nhi, changed

    lo, hi, _ = lax.while_loop(cond, body, (lo, hi, jnp.bool_(True)))
    return lo, hi
