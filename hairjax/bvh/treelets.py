"""Treelet restructuring (Karras & Aila 2013): LBVH -> TRBVH.

A treelet is a node and the 7 nodes reached by repeatedly opening the treelet leaf of largest
surface area. Its optimal topology over those 7 leaves comes from a dynamic programme over all
2^7 leaf subsets; the treelet's 6 internal node slots are then rewired to that topology.

Why the DP ignores the leaves' own costs: every topology of a treelet has the same 7 leaves, so
their subtree costs add the same constant to every candidate; only the internal nodes' areas
(C_i x A(subset)) differ. The argmin therefore needs areas alone, and since a subtree's box does
not change when the subtree is restructured, nothing has to be propagated upward between
treelets. SAH costs are computed separately, only to report them (``sah_cost``). A treelet is
written back only when its new internal area is strictly smaller, so no round raises the SAH.

Schedule: treelet roots of equal depth have disjoint subtrees, so all of them are restructured
at once, deepest first; a root is thus restructured after every treelet below it, as the paper
asks. One ``lax.while_loop`` takes up to ``chunk`` roots of the current depth per iteration; the
DP is vectorised over those roots, which sit on the minor (last) axis of every array.

Written for XLA:CPU's code generator, measured on a 150K-segment tree (~40K treelets a round;
one round ~70 ms of one core, the first version ~300 ms):
- elementwise chains over [rows, treelets] vectorise (~0.1 ns per element); reductions over a
  non-minor axis (``jnp.min``/``argmin``/``sum``) and concatenations do not (1-4 ns per
  element), so every small reduction here is an unrolled chain of ``where``/``minimum`` and
  growing arrays grow by in-place slice updates;
- gathers of constant rows ([q, m, C] from [127, C]) are cheap (~0.4 ns per element);
- a two-operand ``lax.sort`` of all 300K nodes took ~40 ms a round; the level order sorts one
  packed int32 key per internal node instead (~5 ms).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

TREELET_LEAVES = 7
_FULL = (1 << TREELET_LEAVES) - 1
_MAX_PARTS = 1 << (TREELET_LEAVES - 1)
C_INTERNAL = 1.2
C_LEAF = 1.0


def _tables():
    """Static tables for the 7-leaf DP.

    Subset costs live in (size, bitmask) order ("position"), so each DP stage (all subsets of one
    size) fills one contiguous block. Per stage: the block's masks [m], and for its partitions
    (p, s ^ p) with p holding s's lowest leaf (each unordered split once) the positions of p and
    of s ^ p, partition-major [q, m] so that partition j of every subset is one row slice.
    ``part_of[position, j]`` is partition j's mask p.
    """
    subsets = sorted(range(1, _FULL + 1), key=lambda s: (s.bit_count(), s))
    pos = np.zeros(_FULL + 1, np.int32)
    pos[subsets] = np.arange(len(subsets))
    stages = []
    part_of = np.zeros((_FULL, _MAX_PARTS), np.int32)
    for k in range(2, TREELET_LEAVES + 1):
        block = np.array([s for s in subsets if s.bit_count() == k], np.int32)
        parts = np.array([[p for p in range(1, s) if (p & s) == p and (p & s & -s)]
                          for s in block.tolist()], np.int32)  # [m, q]
        part_of[pos[block], : parts.shape[1]] = parts
        stages.append((block, pos[parts.T], pos[(block[:, None] ^ parts).T]))
    pop = np.array([s.bit_count() for s in range(_FULL + 1)], np.int32)
    low = np.array([(s & -s).bit_length() - 1 if s else 0 for s in range(_FULL + 1)], np.int32)
    return pos, stages, part_of, pop, low


_POS, _STAGES, _PART_OF, _POP, _LOW = _tables()


def box_area(lo, hi):
    e = jnp.maximum(hi - lo, 0.0)
    return 2.0 * (e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0])


def _lane_pick(table, rows):
    """table [R, C], rows [C] -> table[rows[c], c]: one flat 1-D gather (``take_along_axis``
    materialises broadcast index grids and ran ~10x slower)."""
    c = table.shape[1]
    return table.reshape(-1)[rows * c + jnp.arange(c, dtype=rows.dtype)]


def _form_one(root, children, area, n_int):
    """One treelet: leaves [7], internals [6] (root first), the internals' area sum.

    Nodes below ``n_int`` are internal (the builder's numbering), so no lookup is needed to
    know which treelet leaves can be opened; node areas come from a maintained [N] array.
    """
    slot = jnp.arange(TREELET_LEAVES)
    c = children[root]
    leaves = jnp.zeros((TREELET_LEAVES,), jnp.int32).at[0].set(c[0]).at[1].set(c[1])
    leaf_area = jnp.full((TREELET_LEAVES,), -1.0, area.dtype).at[:2].set(area[c])
    internals = jnp.full((TREELET_LEAVES - 1,), root, jnp.int32)
    total = area[root]
    for step in range(TREELET_LEAVES - 2):
        count = 2 + step
        pick = jnp.argmax(jnp.where((slot < count) & (leaves < n_int), leaf_area, -1.0))
        opened = leaves[pick]
        total = total + leaf_area[pick]
        kids = children[opened]
        kid_area = area[kids]
        leaves = leaves.at[pick].set(kids[0]).at[count].set(kids[1])
        leaf_area = leaf_area.at[pick].set(kid_area[0]).at[count].set(kid_area[1])
        internals = internals.at[step + 1].set(opened)
    return leaves, internals, total


def _subset_boxes(leaves, lo, hi):
    """Boxes of all 128 leaf subsets in mask order: (lo, hi), each 3 arrays [128, C].

    Doubling by broadcasting: row b * 2^j + r is row r with leaf j added where b = 1. Pure
    elementwise; the same doubling by concatenation or by in-place slice updates ran 3x slower.
    """
    num = leaves.shape[1]
    has = (jnp.arange(2) == 1)[:, None, None]
    out = []
    for arr, empty, op in ((lo, jnp.inf, jnp.minimum), (hi, -jnp.inf, jnp.maximum)):
        rows = arr[leaves]  # [7, C, 3]
        axes = []
        for axis in range(3):
            leaf = rows[:, :, axis]  # [7, C]
            t = jnp.full((1, num), empty, arr.dtype)
            for j in range(TREELET_LEAVES):
                t = jnp.where(has, op(t[None], leaf[j][None, None]), t[None]).reshape(-1, num)
            axes.append(t)
        out.append(axes)
    return out


def _best_partitions(sub_area):
    """[127, C] index j (into ``_PART_OF``) of each subset's best partition, by position.

    Costs grow by in-place slice updates of one preallocated array (a concatenation per stage
    made the DP ~3x slower); ties keep the first partition, as ``argmin`` would.
    """
    num = sub_area.shape[1]
    cost = jnp.zeros((_FULL, num), sub_area.dtype)  # singles: leaf costs drop out (see top)
    best = jnp.zeros((_FULL, num), jnp.int32)
    start = TREELET_LEAVES
    for block, part_pos, comp_pos in _STAGES:
        split = cost[part_pos] + cost[comp_pos]  # [q, m, C]
        acc = split[0]
        arg = jnp.zeros(acc.shape, jnp.int32)
        for j in range(1, split.shape[0]):
            take = split[j] < acc
            acc = jnp.where(take, split[j], acc)
            arg = jnp.where(take, j, arg)
        stop = start + block.shape[0]
        cost = cost.at[start:stop].set(C_INTERNAL * sub_area[block] + acc)
        best = best.at[start:stop].set(arg)
        start = stop
    return best


def _optimal_treelets(roots, children, lo, hi, area, size, n_int):
    """Rewire the treelets of ``roots`` [C]. Returns the internal nodes [6, C], their new
    children [6, 2, C], lo and hi [6, C, 3], area [6, C], size [6, C], and whether the
    treelet's internal area strictly shrank [C]."""
    leaves, internals, old = jax.vmap(_form_one, in_axes=(0, None, None, None))(
        roots, children, area, n_int)
    leaves, internals = leaves.T, internals.T  # [7, C], [6, C]
    num = roots.shape[0]
    sub_lo, sub_hi = _subset_boxes(leaves, lo, hi)
    ex, ey, ez = (jnp.maximum(h - low, 0.0) for low, h in zip(sub_lo, sub_hi))
    sub_area = 2.0 * (ex * ey + ey * ez + ez * ex)  # [128, C] by mask
    best = _best_partitions(sub_area)

    # Rebuild breadth first: slot k (node internals[k]) is always allocated before step k.
    pos, part_of, pop, low = (jnp.asarray(t) for t in (_POS, _PART_OF, _POP, _LOW))
    slot = [jnp.full((num,), _FULL, jnp.int32) for _ in range(TREELET_LEAVES - 1)]
    nxt = jnp.ones((num,), jnp.int32)
    new_children = []
    for k in range(TREELET_LEAVES - 1):
        s = slot[k]
        p = part_of.reshape(-1)[pos[s] * _MAX_PARTS + _lane_pick(best, pos[s])]
        pair = []
        for sub in (p, s ^ p):
            is_leaf = pop[sub] == 1
            inner = _lane_pick(internals, jnp.minimum(nxt, TREELET_LEAVES - 2))
            pair.append(jnp.where(is_leaf, _lane_pick(leaves, low[sub]), inner))
            for m in range(k + 1, TREELET_LEAVES - 1):
                slot[m] = jnp.where(~is_leaf & (nxt == m), sub, slot[m])
            nxt = nxt + jnp.where(is_leaf, 0, 1)
        new_children.append(jnp.stack(pair))
    slots = jnp.stack(slot)  # [6, C] subset masks
    flat = slots * num + jnp.arange(num, dtype=jnp.int32)[None, :]
    new_area = sub_area.reshape(-1)[flat]
    new_lo = jnp.stack([t.reshape(-1)[flat] for t in sub_lo], axis=-1)  # [6, C, 3]
    new_hi = jnp.stack([t.reshape(-1)[flat] for t in sub_hi], axis=-1)
    leaf_size = size[leaves]
    new_size = jnp.zeros(slots.shape, size.dtype)
    total = new_area[0]
    for j in range(TREELET_LEAVES):
        new_size = new_size + ((slots >> j) & 1) * leaf_size[j][None]
        if 0 < j < TREELET_LEAVES - 1:
            total = total + new_area[j]
    # Strictly smaller by more than rounding: equal-cost rewrites only renumber nodes.
    improved = total < old * (1.0 - 2.0**-20)
    return internals, jnp.stack(new_children), new_lo, new_hi, new_area, new_size, improved


def _level_order(depth, eligible):
    """Eligible internal nodes, deepest level first: (node [n_int], level key [n_int]).

    One packed int32 key (depth above the index bits) sorts ~6x faster than a key-and-index
    pair; the pair sort stays as the fallback for trees too deep for the packing.
    """
    n_int = depth.shape[0]
    bits = max(1, (n_int - 1).bit_length())
    idx = jnp.arange(n_int, dtype=jnp.int32)
    up = jnp.max(jnp.where(eligible, depth, 0)) - depth  # 0 for the deepest level
    never = jnp.iinfo(jnp.int32).max

    def packed():
        key = lax.sort(jnp.where(eligible, (up << bits) | idx, never))
        return key & ((1 << bits) - 1), key >> bits

    def pairs():
        key, node = lax.sort((jnp.where(eligible, up, never), idx), num_keys=1)
        return node, key

    fits = jnp.max(jnp.where(eligible, up, 0)) < (1 << (31 - bits)) - 1
    return lax.cond(fits, packed, pairs)


def _round(state, chunk, gamma, n_int):
    children, parent, lo, hi, area, size = state
    num_nodes = children.shape[0]
    eligible = size[:n_int] >= gamma
    # Internal nodes' parents are internal: their depths need no pass over the leaves.
    node, level = _level_order(node_depths(parent[:n_int]), eligible)
    count = jnp.sum(eligible.astype(jnp.int32))
    lanes = jnp.arange(chunk, dtype=jnp.int32)

    def body(st):
        ptr, children, parent, lo, hi, area, size = st
        at = jnp.minimum(ptr + lanes, n_int - 1)
        valid = (ptr + lanes < count) & (level[at] == level[ptr])
        roots = jnp.where(valid, node[at], node[ptr])  # spare lanes redo a real root
        nodes, kids, nlo, nhi, narea, nsize, improved = _optimal_treelets(
            roots, children, lo, hi, area, size, n_int)
        keep = valid & improved
        dst = jnp.where(keep[None, :], nodes, num_nodes).reshape(-1)  # out of range: dropped
        children = children.at[dst].set(jnp.moveaxis(kids, 1, 2).reshape(-1, 2), mode="drop")
        kid_dst = jnp.where(keep[None, None, :], kids, num_nodes).reshape(-1)
        kid_parent = jnp.broadcast_to(nodes[:, None, :], kids.shape).reshape(-1)
        parent = parent.at[kid_dst].set(kid_parent, mode="drop")
        lo = lo.at[dst].set(nlo.reshape(-1, 3), mode="drop")
        hi = hi.at[dst].set(nhi.reshape(-1, 3), mode="drop")
        area = area.at[dst].set(narea.reshape(-1), mode="drop")
        size = size.at[dst].set(nsize.reshape(-1), mode="drop")
        return ptr + jnp.sum(valid.astype(jnp.int32)), children, parent, lo, hi, area, size

    st = (jnp.int32(0), children, parent, lo, hi, area, size)
    return lax.while_loop(lambda s: s[0] < count, body, st)[1:]


# XLA:CPU splits every loop fusion that reads a large operand across its thread pool, even one
# producing 128 values inside a while loop; the ~35 such splits per treelet step cost a
# cross-thread handoff each, and on the 2-core box made a round ~2x slower in wall time (and
# ~2.5x in CPU time) than running on one thread. Disabling the pass (a no-op off CPU) keeps
# each step on one thread.
SERIAL_CPU = {"xla_disable_hlo_passes": "cpu-parallel-task-assigner"}


@functools.partial(jax.jit, static_argnames=("rounds", "chunk", "gamma"),
                   compiler_options=SERIAL_CPU)
def restructure(children, parent, lo, hi, size, *, rounds, chunk, gamma=TREELET_LEAVES):
    """``rounds`` TRBVH rounds over every node with at least ``gamma`` leaves, in one jitted
    call (no host round trip between rounds); returns the new children, parent, lo, hi, size.

    Needs the builder's numbering (internal nodes ``0 .. n-2``, then the leaves) and n >= 2.
    """
    n_int = (children.shape[0] - 1) // 2
    st = (children, parent, lo, hi, box_area(lo, hi), size)
    st = lax.fori_loop(0, rounds, lambda _, s: _round(s, chunk, gamma, n_int), st)
    children, parent, lo, hi, _, size = st
    return children, parent, lo, hi, size


def restructure_round(children, parent, lo, hi, size, *, chunk, gamma=TREELET_LEAVES):
    """One TRBVH round (``restructure`` with ``rounds=1``)."""
    return restructure(children, parent, lo, hi, size, rounds=1, chunk=chunk, gamma=gamma)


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


def default_chunk(num_prims):
    """Roots per loop step: 128 at every scale measured (150K and 3.4M segments). Wider steps
    lose more than they save on the ~20 us fixed cost of a step: their [127, chunk] DP arrays
    fall out of L2 (1024 ran ~1.8x slower per treelet, 2048 on 3.4M segments 1.4x); narrower
    ones pay that fixed cost too often."""
    del num_prims
    return 128


@jax.jit  # reported once per build: one compile, not one per eager op
def sah_cost(children, lo, hi):
    """SAH cost normalised by the root's area: sum of C_i A(internal) + C_t A(leaf) / A(root)."""
    area = box_area(lo, hi)
    weight = jnp.where(children[:, 0] >= 0, C_INTERNAL, C_LEAF)
    return jnp.sum(weight * area) / jnp.maximum(area[0], jnp.finfo(area.dtype).tiny)
