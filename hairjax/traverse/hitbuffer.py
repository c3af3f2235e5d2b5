"""The per-lane hit buffer of the closest-k walks (``closest_kernel``, ``cone_kernel``).

A step appends the hit it found to B slots of the lane (one masked write per buffer) instead of
inserting it into AT and the k-list, whose K+1-wide updates would otherwise run on every step
of every lane. The buffer is drained in found order: pool-wide when any lane's is full (the
pool's ``flush_due`` / ``flush``), and once per item after its walk (``finish``). A drain runs
the kernel's own per-hit insert over all B slots (fixed trip count, slots past the count
masked off), so the lists, AT states and counters are those of inserting each hit in its step.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from hairjax.traverse.pool import Kernel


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


def buffered_kernel(init, step, done, emit, *, state_fields, buf_fields, insert):
    """``pool.Kernel`` with the buffer's flush and finish, for a lane (a NamedTuple) holding
    ``state_fields`` (what a drain updates: the k-list, overflow, AT), ``buf_fields`` ([B]
    arrays) and ``buf_n``. ``emit`` returns the item's result without the buffer; the buffer is
    added to it here and drained by ``finish``. ``insert(state dict, ok, *entry) -> state
    dict`` inserts one buffered hit."""
    kept = (*buf_fields, "buf_n")

    def take(get):
        return drain({f: get(f) for f in state_fields}, tuple(get(f) for f in buf_fields),
                     get("buf_n"), insert)

    def emit_buffered(lane):
        return {**emit(lane), **{f: getattr(lane, f) for f in kept}}

    def flush_due(lane):  # checked after every step; a step adds at most one hit
        return lane.buf_n >= getattr(lane, buf_fields[0]).shape[0]

    def flush(lane):
        return lane._replace(**take(lambda f: getattr(lane, f)), buf_n=jnp.int32(0))

    def finish(res):
        drained = take(res.__getitem__)
        return {**{f: v for f, v in res.items() if f not in kept}, **drained}

    return Kernel(init, step, done, emit_buffered, flush_due, flush, finish)
