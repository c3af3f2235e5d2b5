"""Run a per-lane traversal kernel over many items: the lane pool, and the plain reference.

A kernel is four functions written for ONE lane (one ray, one shadow ray, one cone):
``init(item) -> lane`` (item -1: an idle lane, already done), ``step(lane) -> lane`` (a no-op
once the lane is done), ``done(lane)`` and ``emit(lane) -> result pytree``. A kernel that buffers
work (``Kernel``'s optional ``flush_due``, ``flush``, ``finish``; the closest-k kernels' hit
buffer) has it flushed for the whole pool at once, under a ``lax.cond`` whose predicate is
pool-wide (any lane due), so the flush is a real branch, skipped on most steps; per lane it
would be a select, paid on every step. ``finish`` runs once, on all items' emitted results.

``run_pool`` keeps a fixed pool of lanes busy: every ``refill_every`` steps, lanes whose item is
finished write their result and take the next item from the queue. A plain vmapped while_loop
over all items (``run_plain``, kept as the reference the tests compare against) runs every lane
until the slowest item in the batch finishes; hair rays differ in length by orders of magnitude
(a ray through the groom visits thousands of nodes, one beside it a handful), so most lanes
would idle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax


class Kernel(NamedTuple):
    """A per-lane kernel; a plain 4-tuple (init, step, done, emit) is one without a buffer."""

    init: Callable
    step: Callable
    done: Callable
    emit: Callable
    flush_due: Callable | None = None  # lane -> bool: its buffer must be flushed before a step
    flush: Callable | None = None  # lane -> lane, the buffer emptied into the lane's state
    finish: Callable | None = None  # all items' emitted results [C, ...] -> final (last flush)


def _flusher(kern):
    """Pool state -> pool state: flush every lane's buffer if any lane's is due (a real branch:
    the predicate is one scalar for the pool). Identity for a kernel without a buffer."""
    if kern.flush is None:
        return lambda state: state
    vdue, vflush = jax.vmap(kern.flush_due), jax.vmap(kern.flush)
    return lambda state: lax.cond(jnp.any(vdue(state)), vflush, lambda s: s, state)


def _finisher(kern):
    return (lambda res: res) if kern.finish is None else kern.finish


def _select(mask, new, old):
    """Per-lane select over a pytree of [L, ...] arrays."""

    def sel(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - 1))
        return jnp.where(m, a, b)

    return jax.tree_util.tree_map(sel, new, old)


def _idle_rows(emit, init, capacity):
    """[capacity, ...] copies of what a lane that never started emits (``init(-1)``)."""
    idle = emit(init(jnp.int32(-1)))
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (capacity,) + a.shape), idle)


def run_pool(kernel, num_items, capacity, *, lanes=2048, refill_every=4, idle=False):
    """Results of ``kernel`` for items ``0 .. num_items-1`` (``num_items`` may be traced).

    ``capacity`` (static) sizes the output arrays; items at or beyond ``num_items`` are never
    started and their output rows stay zero, or, with ``idle``, hold an idle lane's result (an
    empty sample: no fragments, as a ray that hit nothing). Returns (results pytree
    [capacity, ...], steps): steps is the number of pool steps taken (for utilisation reports).
    """
    kern = Kernel(*kernel)
    init, step, done, emit = kern[:4]
    maybe_flush = _flusher(kern)
    lanes = int(min(lanes, capacity))
    num_items = jnp.minimum(jnp.asarray(num_items, jnp.int32), capacity)
    lane_ids = jnp.arange(lanes, dtype=jnp.int32)
    item = lane_ids
    valid = item < num_items
    state = jax.vmap(init)(jnp.where(valid, item, -1))
    template = jax.eval_shape(emit, jax.tree_util.tree_map(lambda a: a[0], state))
    out = (_idle_rows(emit, init, capacity) if idle else
           jax.tree_util.tree_map(lambda s: jnp.zeros((capacity,) + s.shape, s.dtype), template))
    vstep, vdone, vemit, vinit = (jax.vmap(f) for f in (step, done, emit, init))

    def cond(carry):
        return jnp.any(carry[2])

    def body(carry):
        state, item, valid, nxt, out, steps = carry
        state = lax.fori_loop(0, refill_every, lambda _, s: maybe_flush(vstep(s)), state)
        finished = valid & vdone(state)
        dst = jnp.where(finished, item, capacity)  # out of range: dropped
        res = vemit(state)
        out = jax.tree_util.tree_map(lambda o, r: o.at[dst].set(r, mode="drop"), out, res)
        free = finished | ~valid
        new_item = nxt + jnp.cumsum(free.astype(jnp.int32)) - 1
        take = free & (new_item < num_items)
        state = _select(take, vinit(jnp.where(take, new_item, -1)), state)
        item = jnp.where(take, new_item, item)
        valid = (valid & ~finished) | take
        nxt = nxt + jnp.sum(take.astype(jnp.int32))
        return state, item, valid, nxt, out, steps + refill_every

    carry = (state, item, valid, jnp.minimum(jnp.int32(lanes), num_items), out, jnp.int32(0))
    carry = lax.while_loop(cond, body, carry)
    return _finisher(kern)(carry[4]), carry[5]


def run_plain(kernel, num_items, capacity, *, idle=False):
    """Reference path: every item its own vmapped while_loop (all lanes wait for the slowest).

    Items at or beyond ``num_items`` are not run; their rows are zero, or an idle lane's result
    with ``idle``, as in ``run_pool``.
    A buffered kernel runs the same loop written out (vmap of a while_loop is a while_loop
    over the batch that keeps finished lanes unchanged), so that its flush is pool-wide.
    """
    kern = Kernel(*kernel)
    init, step, done, emit = kern[:4]
    idx = jnp.arange(capacity, dtype=jnp.int32)
    keep = idx < num_items
    if kern.flush is None:
        res = jax.vmap(lambda i: emit(lax.while_loop(lambda s: ~done(s), step, init(i))))(
            jnp.where(keep, idx, -1))
    else:
        vstep, vdone = jax.vmap(step), jax.vmap(done)
        maybe_flush = _flusher(kern)

        def body(state):
            return maybe_flush(_select(~vdone(state), vstep(state), state))

        state = lax.while_loop(lambda s: jnp.any(~vdone(s)), body,
                               jax.vmap(init)(jnp.where(keep, idx, -1)))
        res = _finisher(kern)(jax.vmap(emit)(state))
    if idle:  # the items not run started as idle lanes (init(-1)): their rows are that already
        return res
    return jax.tree_util.tree_map(
        lambda a: jnp.where(keep.reshape((-1,) + (1,) * (a.ndim - 1)), a, jnp.zeros_like(a)), res
    )


def run_leading(kernel, live, *, plain=False, lanes=2048, refill_every=4):
    """Results [C, ...] of ``kernel`` for the leading items where ``live`` [C] is True (the rest,
    a tile's padding, never run: their rows are an idle lane's), by the lane pool, or by the
    plain reference with ``plain``."""
    num = live.shape[0]
    real = jnp.sum(live.astype(jnp.int32))
    if plain:
        return run_plain(kernel, real, num, idle=True)
    return run_pool(kernel, real, num, lanes=lanes, refill_every=refill_every, idle=True)[0]
