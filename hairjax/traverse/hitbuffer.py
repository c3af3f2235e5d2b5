"""The per-lane hit buffer of the k-closest sink (``sinks.k_closest``), and its drains.

A step appends the hit it found to B slots of the lane (one masked write per payload,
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
    """``bufs`` (a tuple of [B] arrays) with ``values`` written at slot ``n`` where ``hit``,
    and the new count."""
    slot = hit & (jnp.arange(bufs[0].shape[0]) == n)
    return tuple(jnp.where(slot, v, b) for b, v in zip(bufs, values)), n + hit.astype(jnp.int32)


def drain(state, bufs, n, insert):
    """``insert(state, ok, *entry) -> state`` over the buffered entries in found order."""

    def one(j, s):
        return insert(s, j < n, *(b[j] for b in bufs))

    return lax.fori_loop(0, bufs[0].shape[0], one, state)


def drain_all(state, bufs, n, insert):
    """``drain`` for a batch of items: ``state`` a dict of [C, ...] arrays, ``bufs`` [C, B]
    arrays, ``n`` [C]. Only the items holding a buffered hit are drained, gathered
    (``sparse.map_where``): a tile's padding and the rays with nothing left buffered then cost
    one pass over the counts, not B."""

    def rows_with_hits(rows):
        return _drain_rows(jax.tree_util.tree_map(lambda a: a[rows], state),
                           tuple(b[rows] for b in bufs), n[rows], insert)

    return sparse.map_where(n > 0, rows_with_hits, state)


def _drain_rows(state, bufs, n, insert):
    """``drain_all`` of gathered items: slot j goes into the items holding a j-th entry
    (``sparse.map_where``) when at most 1/8 of them do (a branch for them all), else into all
    under the mask, as ``drain`` does."""
    num, slots = bufs[0].shape
    width = max(1, num // 8)
    vinsert = jax.vmap(insert)

    def one(j, st):
        ok = j < n
        entry = tuple(lax.dynamic_index_in_dim(b, j, axis=1, keepdims=False) for b in bufs)

        def few(st):
            def take(rows):
                return vinsert(jax.tree_util.tree_map(lambda a: a[rows], st), ok[rows],
                               *(e[rows] for e in entry))

            return sparse.map_where(ok, take, st)

        return lax.cond(jnp.sum(ok.astype(jnp.int32)) <= width, few,
                        lambda st: vinsert(st, ok, *entry), st)

    return lax.fori_loop(0, slots, one, state)


class HitBuffer(NamedTuple):
    """A sink's hit buffer: its state dict holds ``state_fields`` (what a drain updates: the
    k-list, overflow, AT), ``buf_fields`` ([B] arrays, in the order ``put`` writes them) and
    ``buf_n``. ``insert(state dict, ok, *entry) -> state dict`` takes in one buffered hit."""

    state_fields: tuple
    buf_fields: tuple
    insert: Callable

    def held(self, hits):
        """The buffer, emitted with the item's result for ``finish`` to drain."""
        return {f: hits[f] for f in (*self.buf_fields, "buf_n")}

    def due(self, hits):
        """Full: the pool flushes it before the next step, which may add one hit."""
        return hits["buf_n"] >= hits[self.buf_fields[0]].shape[0]

    def flush(self, hits):
        drained = drain({f: hits[f] for f in self.state_fields},
                        tuple(hits[f] for f in self.buf_fields), hits["buf_n"], self.insert)
        return {**hits, **drained, "buf_n": jnp.int32(0)}

    def finish(self, res):
        """All items' results at once ([C, ...]): the buffers drained, and dropped."""
        kept = (*self.buf_fields, "buf_n")
        drained = drain_all({f: res[f] for f in self.state_fields},
                            tuple(res[f] for f in self.buf_fields), res["buf_n"], self.insert)
        return {**{f: v for f, v in res.items() if f not in kept}, **drained}
