"""The k-closest list of one sample: ascending depths with per-entry payloads, fixed length k.

A list is a tuple of [k] arrays: the depths first (ascending, an empty slot holds a depth no hit
reaches), then any payloads (segment, coverage, ...) in step. An insert is elementwise work on k
entries, with no sort and no scatter, so that it can run in every step of a vmapped walk.
"""

from __future__ import annotations

import jax.numpy as jnp


def insert_sorted(lists, values, ok):
    """``lists`` with ``values`` inserted behind the entries of depth <= ``values[0]``; the
    farthest entry falls off. No-op where ``ok`` is False.

    ``lists``: a tuple of [k] arrays, depths first; ``values``: one scalar per array. A new
    entry goes behind existing ones of equal depth, so equal depths keep their found order.
    """
    ts = lists[0]
    k = ts.shape[0]
    pos = jnp.sum((ts <= values[0]).astype(jnp.int32))
    idx = jnp.arange(k)

    def put(xs, x):
        prev = jnp.concatenate([xs[:1], xs[:-1]])
        new = jnp.where(idx < pos, xs, jnp.where(idx == pos, x, prev))
        return jnp.where(ok, new, xs)

    return tuple(put(xs, x) for xs, x in zip(lists, values))
