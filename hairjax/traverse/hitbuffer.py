"""The per-lane hit buffer of the k-closest sink (``sinks.k_closest``), and its drains.

A step appends the hit it found to B slots of the lane (one masked write per field,
``put``) instead of inserting it into AT and the k-list, whose K+1-wide updates would otherwise
run on every step of every lane. The buffer is drained in found order: pool-wide when any lane's
is full (``HitBuffer.due`` / ``flush``, the pool's ``flush_due`` / ``flush``), and for every
item after the walks (``HitBuffer.finish``). A drain runs the sink's own per-hit insert over all
B slots (fixed trip count, slots past the count masked off), so the lists, AT states and
counters are those of inserting each hit in its step.

The final drain (``drain_all``) first gathers the items holding any buffered hit (rays whose
buffer the walk already flushed, missed rays and a tile's padding hold none), then takes slot j
only into the items that hold a j-th hit, gathered, when few do. A drain over every item at once
inserts B slots into each, nearly all masked off: on opaque straight.hair most rays end with a
hit or two buffered, and that drain was 21% of the ray trace pass; gathered, it is ~12%
(``python -m hairjax.bench.profile_passes``; docs/notes/hit-buffer.md). The items
skipped are the ones the full drain masks, so the results are the same.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from hairjax.fragments import sparse


def put(bufs, n, hit, values):
    """``bufs`` (a pytree of [B] arrays) with ``values`` (the same pytree of scalars) written at
    slot ``n`` where ``hit``, and the new count."""
    slot = hit & (jnp.arange(_slots(bufs)) == n)
    return (jax.tree_util.tree_map(lambda b, v: jnp.where(slot, v, b), bufs, values),
            n + hit.astype(jnp.int32))


def _slots(bufs):
    return jax.tree_util.tree_leaves(bufs)[0].shape[-1]


def drain(state, bufs, n, insert):
    """``insert(state, ok, entry) -> state`` over the buffered entries in found order (``entry``:
    slot j of the pytree ``bufs``)."""

    def one(j, s):
        return insert(s, j < n, jax.tree_util.tree_map(lambda b: b[j], bufs))

    return lax.fori_loop(0, _slots(bufs), one, state)


def drain_all(state, bufs, n, insert):
    """``drain`` for a batch of items: ``state`` a pytree of [C, ...] arrays, ``bufs`` of [C, B]
    arrays, ``n`` [C]. Only the items holding a buffered hit are drained, gathered
    (``sparse.map_where``): a tile's padding and the rays with nothing left buffered then cost
    one pass over the counts, not B."""

    def rows(tree, r):
        return jax.tree_util.tree_map(lambda a: a[r], tree)

    def rows_with_hits(r):
        return _drain_rows(rows(state, r), rows(bufs, r), n[r], insert)

    return sparse.map_where(n > 0, rows_with_hits, state)


def _drain_rows(state, bufs, n, insert):
    """``drain_all`` of gathered items: slot j goes into the items holding a j-th entry
    (``sparse.map_where``) when at most 1/8 of them do (a branch for them all), else into all
    under the mask, as ``drain`` does."""
    num = jax.tree_util.tree_leaves(bufs)[0].shape[0]
    width = max(1, num // 8)
    vinsert = jax.vmap(insert)

    def one(j, st):
        ok = j < n
        entry = jax.tree_util.tree_map(
            lambda b: lax.dynamic_index_in_dim(b, j, axis=1, keepdims=False), bufs)

        def few(st):
            def take(r):
                return vinsert(*jax.tree_util.tree_map(lambda a: a[r], (st, ok, entry)))

            return sparse.map_where(ok, take, st)

        return lax.cond(jnp.sum(ok.astype(jnp.int32)) <= width, few,
                        lambda st: vinsert(st, ok, entry), st)

    return lax.fori_loop(0, _slots(bufs), one, state)


class HitBuffer(NamedTuple):
    """A sink's hit buffer, as the walk and the pool drive it (``walk.walk_kernel``); the sink
    (``sinks.k_closest``) writes its state's buffer in ``start`` (``put``)."""

    held: Callable  # sink state -> the buffer, emitted with the item's result for ``finish``
    due: Callable  # sink state -> bool: full; the pool flushes it before the next step, which
    #                may add one hit
    flush: Callable  # sink state -> sink state with the buffer drained into it (``drain``)
    finish: Callable  # (results [C, ...], held [C, ...]) -> results with every buffer drained
    #                   (``drain_all``)
