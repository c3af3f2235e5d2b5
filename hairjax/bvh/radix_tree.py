"""Karras (2012) parallel binary radix tree over sorted Morton codes.

Node numbering (shared by every BVH pass): with ``n`` primitives, internal nodes are
``0 .. n-2`` (node 0 is the root) and leaf ``k`` (the primitive at sorted position ``k``) is node
``n - 1 + k``. A single primitive gives a tree of one leaf, node 0.

Each internal node is found independently of all others (a function of one index, vmapped), so
the pass is one data-parallel kernel with three short data-dependent loops
(``lax.while_loop``): the exponential search for the far end of its key range, the binary search
for that end, and the binary search for the split.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def _delta(keys, n, i, j):
    """Length of the common prefix of the codes at sorted positions i and j; -1 if j is outside.

    Equal codes fall back to the positions themselves (``bits + clz(i ^ j)``), which makes every
    key distinct and the tree well defined for duplicate centroids (Karras 2012, section 4).
    """
    valid = (j >= 0) & (j < n)
    jc = jnp.clip(j, 0, n - 1)
    tie = lax.clz((i ^ jc).astype(jnp.uint32)).astype(jnp.int32)
    bits = 32 * len(keys)
    d = bits + tie
    # Walk from the least to the most significant word so the first differing word wins.
    for w in reversed(range(len(keys))):
        x = keys[w][i] ^ keys[w][jc]
        d = jnp.where(x != 0, 32 * w + lax.clz(x).astype(jnp.int32), d)
    return jnp.where(valid, d, -1)


def _internal_node(keys, n, i):
    """Children and key range of internal node ``i`` (one node; vmapped by ``radix_tree``)."""
    delta = lambda j: _delta(keys, n, i, j)
    d = jnp.where(delta(i + 1) - delta(i - 1) >= 0, 1, -1).astype(jnp.int32)
    delta_min = delta(i - d)

    # Exponential search for an upper bound on the length of the range.
    l_max = lax.while_loop(lambda lm: delta(i + lm * d) > delta_min, lambda lm: lm * 2, jnp.int32(2))

    def bsearch_len(state):
        l, t = state
        l = jnp.where(delta(i + (l + t) * d) > delta_min, l + t, l)
        return l, t // 2

    length, _ = lax.while_loop(lambda s: s[1] >= 1, bsearch_len, (jnp.int32(0), l_max // 2))
    j = i + length * d
    delta_node = delta(j)

    # Binary search for the split: the last position whose prefix with i exceeds delta_node.
    def bsearch_split(state):
        s, div, _ = state
        t = (length + div - 1) // div
        s = jnp.where(delta(i + (s + t) * d) > delta_node, s + t, s)
        return s, div * 2, t

    split, _, _ = lax.while_loop(
        lambda st: st[2] > 1, bsearch_split, (jnp.int32(0), jnp.int32(2), length + 1)
    )
    gamma = i + split * d + jnp.minimum(d, 0)
    first = jnp.minimum(i, j)
    last = jnp.maximum(i, j)
    left = jnp.where(first == gamma, n - 1 + gamma, gamma)
    right = jnp.where(last == gamma + 1, n - 1 + gamma + 1, gamma + 1)
    return left, right, first, last


def radix_tree(keys):
    """Build the tree over sorted codes ``keys`` (tuple of [n] uint32, most significant first).

    Returns ``children [2n-1, 2]`` int32 (-1 for leaves), ``parent [2n-1]`` int32 (-1 for the
    root) and ``leaf_range [2n-1, 2]`` int32 (first and last sorted position under each node).
    """
    n = keys[0].shape[0]
    num_nodes = 2 * n - 1
    leaf_pos = jnp.arange(n, dtype=jnp.int32)
    leaf_children = jnp.full((n, 2), -1, jnp.int32)
    leaf_range = jnp.stack([leaf_pos, leaf_pos], axis=1)
    if n == 1:
        return leaf_children, jnp.full((1,), -1, jnp.int32), leaf_range
    idx = jnp.arange(n - 1, dtype=jnp.int32)
    left, right, first, last = jax.vmap(lambda i: _internal_node(keys, n, i))(idx)
    children = jnp.concatenate([jnp.stack([left, right], axis=1), leaf_children], axis=0)
    ranges = jnp.concatenate([jnp.stack([first, last], axis=1), leaf_range], axis=0)
    parent = jnp.full((num_nodes,), -1, jnp.int32)
    parent = parent.at[left].set(idx).at[right].set(idx)
    return children, parent, ranges
