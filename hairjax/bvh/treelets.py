"""Treelet restructuring (Karras & Aila 2013): LBVH -> TRBVH.

A treelet is a node and the 7 nodes reached by repeatedly opening the treelet leaf of largest
surface area. Its optimal topology over those 7 leaves comes from a dynamic programme over all
2^7 leaf subsets; the treelet's 6 internal node slots are then rewired to that topology.

Why the DP ignores the leaves' own costs: every topology of a treelet has the same 7 leaves, so
their subtree costs add the same constant to every candidate; only the internal nodes' areas
(C_i x A(subset)) differ. The argmin therefore needs areas alone, and since a subtree's box does
not change when the subtree is restructured, nothing has to be propagated upward between
treelets. SAH costs are computed separately, only to report them (``sah_cost``).

Schedule: treelet roots of equal depth have disjoint subtrees, so all of them are restructured
at once, deepest first; a root is thus restructured after every treelet below it, as the paper
asks. One round is one jitted ``lax.while_loop`` that takes up to ``chunk`` roots of the current
depth per iteration; the DP is vectorised over those roots.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

TREELET_LEAVES = 7
_FULL = (1 << TREELET_LEAVES) - 1
C_INTERNAL = 1.2
C_LEAF = 1.0


def _tables():
    """Static tables for the 7-leaf DP.

    Subsets are numbered by position in (size, bitmask) order, so each DP stage (all subsets of
    one size) fills one contiguous block and the cost array grows by concatenation: the pass
    has only gathers with constant indices, no scatters (XLA:CPU scatters run element by
    element and were the bulk of an earlier version's time).
    """
    subsets = sorted(range(1, _FULL + 1), key=lambda s: (s.bit_count(), s))
    pos = np.zeros(_FULL + 1, np.int32)
    pos[subsets] = np.arange(len(subsets))
    stages = []
    for k in range(2, TREELET_LEAVES + 1):
        block = [s for s in subsets if s.bit_count() == k]
        parts = []
        for s in block:
            lowbit = s & -s
            # Partitions (p, s ^ p) with p holding s's lowest leaf: each unordered split once.
            parts.append([p for p in range(1, s) if (p & s) == p and (p & lowbit)])
        width = max(len(p) for p in parts)
        ids = np.array([p + [p[0]] * (width - len(p)) for p in parts], np.int32)  # [m, q]
        comp = np.array(block, np.int32)[:, None] ^ ids
        stages.append((pos[block], pos[ids], pos[comp], ids))
    pop = np.array([s.bit_count() for s in range(_FULL + 1)], np.int32)
    low = np.array([(s & -s).bit_length() - 1 if s else 0 for s in range(_FULL + 1)], np.int32)
    grow = []
    for k in range(2, TREELET_LEAVES + 1):
        block = np.array([s for s in subsets if s.bit_count() == k], np.int32)
        grow.append((pos[block & (block - 1)], low[block]))
    return pos, stages, pop, low, grow


_POS, _STAGES, _POP, _LOW, _GROW = _tables()


def box_area(lo, hi):
    e = jnp.maximum(hi - lo, 0.0)
    return 2.0 * (e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0])


def _form_treelet(root, children, lo, hi):
    """Treelet leaves [7] and internal nodes [6] (root first) of one root."""
    leaves = jnp.full((TREELET_LEAVES,), -1, jnp.int32)
    leaves = leaves.at[0].set(children[root, 0]).at[1].set(children[root, 1])
    internals = jnp.full((TREELET_LEAVES - 1,), root, jnp.int32)
    for step in range(TREELET_LEAVES - 2):
        count = 2 + step
        node = jnp.maximum(leaves, 0)
        can_open = (jnp.arange(TREELET_LEAVES) < count) & (children[node, 0] >= 0)
        area = jnp.where(can_open, box_area(lo[node], hi[node]), -1.0)
        pick = jnp.argmax(area)
        opened = leaves[pick]
        leaves = leaves.at[pick].set(children[opened, 0]).at[count].set(children[opened, 1])
        internals = internals.at[step + 1].set(opened)
    return leaves, internals


def _pick_rows(table, rows):
    """table [R, ..., C], rows [C] -> table[rows[c], ..., c] for each lane c.

    A flat 1-D gather: ``take_along_axis`` materialises broadcast index grids and ran ~10x
    slower here.
    """
    r, c = table.shape[0], table.shape[-1]
    mid = table.shape[1:-1]
    inner = int(np.prod(mid)) if mid else 1
    flat = table.reshape(r * inner * c)
    lane = jnp.arange(c)
    if not mid:
        return flat[rows * c + lane]
    offs = jnp.arange(inner).reshape(mid + (1,)) * c
    lead = (1,) * len(mid) + (c,)
    return flat[rows.reshape(lead) * (inner * c) + offs + lane.reshape(lead)]


def _optimal_treelets(roots, children, lo, hi, size):
    """Rewire the treelets of ``roots`` [C]; returns nodes [6, C], children [6, 2, C],
    lo [6, 3, C], hi [6, 3, C], size [6, C].

    Written for a batch, treelets on the last axis, rather than for one treelet and vmapped:
    the DP's gathers use constant subset indices, and with treelets minor each one copies a
    contiguous row, where a vmapped version gathers element by element (measured 40x slower
    on XLA:CPU).
    """
    leaves, internals = jax.vmap(_form_treelet, in_axes=(0, None, None, None))(
        roots, children, lo, hi
    )
    leaves, internals = leaves.T, internals.T  # [7, C], [6, C]
    leaf_lo = jnp.moveaxis(lo[leaves], -1, 1)  # [7, 3, C]
    leaf_hi = jnp.moveaxis(hi[leaves], -1, 1)
    num = roots.shape[0]
    # Preallocated and filled by static slices (in place), not grown by concatenation.
    sub_lo = jnp.zeros((_FULL, 3, num), lo.dtype).at[:TREELET_LEAVES].set(leaf_lo)
    sub_hi = jnp.zeros((_FULL, 3, num), hi.dtype).at[:TREELET_LEAVES].set(leaf_hi)
    sub_size = jnp.zeros((_FULL, num), size.dtype).at[:TREELET_LEAVES].set(size[leaves])
    start = TREELET_LEAVES
    for rest, low in _GROW:  # one stage per subset size: s = (s minus its lowest leaf) + leaf
        stop = start + rest.shape[0]
        sub_lo = sub_lo.at[start:stop].set(jnp.minimum(sub_lo[rest], leaf_lo[low]))
        sub_hi = sub_hi.at[start:stop].set(jnp.maximum(sub_hi[rest], leaf_hi[low]))
        sub_size = sub_size.at[start:stop].set(sub_size[rest] + sub_size[low])
        start = stop
    ext = jnp.maximum(sub_hi - sub_lo, 0.0)
    area = 2.0 * (ext[:, 0] * ext[:, 1] + ext[:, 1] * ext[:, 2] + ext[:, 2] * ext[:, 0])
    cost = jnp.zeros((TREELET_LEAVES, num), lo.dtype)  # singles: leaf costs drop out (see top)
    best = [jnp.zeros((TREELET_LEAVES, num), jnp.int32)]
    for block, part_pos, comp_pos, part_ids in _STAGES:
        split_cost = cost[part_pos] + cost[comp_pos]  # [m, q, C]
        pick = jnp.argmin(split_cost, axis=1)  # [m, C]
        onehot = jnp.arange(part_ids.shape[1])[None, :, None] == pick[:, None, :]
        best.append(jnp.sum(jnp.where(onehot, jnp.asarray(part_ids)[:, :, None], 0), axis=1))
        cost = jnp.concatenate([cost, C_INTERNAL * area[block] + jnp.min(split_cost, axis=1)])
    best = jnp.concatenate(best)  # [127, C] best left part (a subset id) by subset position

    # Rebuild breadth first: slot k (node internals[k]) is always allocated before step k.
    pos, pop, low = jnp.asarray(_POS), jnp.asarray(_POP), jnp.asarray(_LOW)
    slots = jnp.arange(TREELET_LEAVES - 1)[:, None]
    slot_subset = jnp.full((TREELET_LEAVES - 1, num), _FULL, jnp.int32)
    new_children = []
    nxt = jnp.ones((num,), jnp.int32)
    for k in range(TREELET_LEAVES - 1):
        s = slot_subset[k]
        p = _pick_rows(best, pos[s])
        pair = []
        for sub in (p, s ^ p):
            is_leaf = pop[sub] == 1
            leaf = _pick_rows(leaves, low[sub])
            pair.append(jnp.where(is_leaf, leaf, _pick_rows(internals, jnp.minimum(nxt, 5))))
            slot_subset = jnp.where(~is_leaf[None] & (slots == nxt[None]), sub[None], slot_subset)
            nxt = nxt + jnp.where(is_leaf, 0, 1)
        new_children.append(jnp.stack(pair))
    at = pos[slot_subset]  # [6, C]
    take = jax.vmap(_pick_rows, in_axes=(None, 0))
    return internals, jnp.stack(new_children), take(sub_lo, at), take(sub_hi, at), take(sub_size, at)


def path_sums(parent, step):
    """[N] sum of ``step`` over each node's path to the root (the root's own step included),
    by pointer jumping: O(N log depth) work, no pass per tree level."""

    def body(state):
        anc, val = state
        has = anc >= 0
        a = jnp.maximum(anc, 0)
        return jnp.where(has, anc[a], -1), val + jnp.where(has, val[a], 0)

    _, total = lax.while_loop(lambda s: jnp.any(s[0] >= 0), body, (parent, step))
    return total


def node_depths(parent):
    """[N] int32 depth of every node (root 0)."""
    return path_sums(parent, (parent >= 0).astype(jnp.int32))


@functools.partial(jax.jit, static_argnames=("chunk", "gamma"))
def restructure_round(children, parent, lo, hi, size, *, chunk, gamma=TREELET_LEAVES):
    """One TRBVH round over every node with at least ``gamma`` leaves; returns the new arrays."""
    num_nodes = children.shape[0]
    depth = node_depths(parent)
    eligible = (children[:, 0] >= 0) & (size >= gamma)
    key = jnp.where(eligible, -depth, jnp.iinfo(jnp.int32).max)
    key, order = lax.sort((key, jnp.arange(num_nodes, dtype=jnp.int32)), num_keys=2)
    count = jnp.sum(eligible.astype(jnp.int32))
    lanes = jnp.arange(chunk, dtype=jnp.int32)

    def body(state):
        ptr, children, parent, lo, hi, size = state
        at = jnp.minimum(ptr + lanes, num_nodes - 1)
        valid = (ptr + lanes < count) & (key[at] == key[ptr])
        nodes, kids, nlo, nhi, nsize = _optimal_treelets(order[at], children, lo, hi, size)
        dst = jnp.where(valid[None, :], nodes, num_nodes).reshape(-1)  # out of range: dropped
        children = children.at[dst].set(jnp.moveaxis(kids, 1, 2).reshape(-1, 2), mode="drop")
        kid_dst = jnp.where(valid[None, None, :], kids, num_nodes).reshape(-1)
        kid_parent = jnp.broadcast_to(nodes[:, None, :], kids.shape).reshape(-1)
        parent = parent.at[kid_dst].set(kid_parent, mode="drop")
        lo = lo.at[dst].set(jnp.moveaxis(nlo, 1, 2).reshape(-1, 3), mode="drop")
        hi = hi.at[dst].set(jnp.moveaxis(nhi, 1, 2).reshape(-1, 3), mode="drop")
        size = size.at[dst].set(nsize.reshape(-1), mode="drop")
        return ptr + jnp.sum(valid.astype(jnp.int32)), children, parent, lo, hi, size

    state = (jnp.int32(0), children, parent, lo, hi, size)
    _, children, parent, lo, hi, size = lax.while_loop(lambda s: s[0] < count, body, state)
    return children, parent, lo, hi, size


def default_chunk(num_prims):
    """Roots per loop step: large enough to fill the wide levels, small enough that the
    narrow levels near the root (one iteration each) do not waste much work."""
    return int(min(4096, max(64, 1 << max(0, (num_prims // 256)).bit_length())))


def sah_cost(children, lo, hi):
    """SAH cost normalised by the root's area: sum of C_i A(internal) + C_t A(leaf) / A(root)."""
    area = box_area(lo, hi)
    weight = jnp.where(children[:, 0] >= 0, C_INTERNAL, C_LEAF)
    return jnp.sum(weight * area) / jnp.maximum(area[0], jnp.finfo(area.dtype).tiny)
