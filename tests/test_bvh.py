"""BVH construction: the Karras tree against a slow reference, invariants, TRBVH, OBB leaves."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hairjax.bvh import build, hybrid, layout, treelets
from hairjax.bvh.pipeline import PassClock
from hairjax.errors import StatusError
from hairjax.geometry.obb import point_to_local
from hairjax.traverse.prims import leaf_obb


def reference_ranges(keys, n):
    """Top-down radix split (Lauterbach 2009), index appended to the key as the tie-break.

    Returns the set of (first, last, split) of every internal node: an independent definition of
    the tree the Karras pass must reproduce.
    """
    bits = 32 * len(keys) + 32
    full = []
    for i in range(n):
        v = 0
        for w in keys:
            v = (v << 32) | int(w[i])
        full.append((v << 32) | i)
    out = set()
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if a == b:
            continue
        common = bits - (full[a] ^ full[b]).bit_length()
        split = a
        for k in range(a, b):  # last position sharing more than `common` bits with a
            if bits - (full[a] ^ full[k]).bit_length() > common:
                split = k
        out.add((a, b, split))
        stack += [(a, split), (split + 1, b)]
    return out


def tree_ranges(bvh):
    ch = np.asarray(bvh.children)
    n = bvh.num_prims
    memo = {}

    def rng(x):
        if x >= n - 1:
            return (x - (n - 1), x - (n - 1))
        if x not in memo:
            a, _ = rng(ch[x, 0])
            _, b = rng(ch[x, 1])
            memo[x] = (a, b)
        return memo[x]

    return {(*rng(i), rng(ch[i, 0])[1]) for i in range(n - 1)}


def random_prims(n, seed=0, spread=1.0, offset=0.0, dup=False):
    rng = np.random.default_rng(seed)
    c = rng.random((n, 3)) * spread + offset
    if dup:
        c = c[rng.integers(0, max(1, n // 4), n)]
    half = rng.random((n, 3)) * 0.01 * spread
    return (c - half).astype(np.float32), (c + half).astype(np.float32), c.astype(np.float32)


def check_tree(bvh, lo, hi):
    """A valid binary tree reaching every primitive once, with containing boxes."""
    n = bvh.num_prims
    ch = np.asarray(bvh.children)
    par = np.asarray(bvh.parent)
    perm = np.asarray(bvh.perm)
    assert sorted(perm.tolist()) == list(range(n))
    seen = np.zeros(2 * n - 1, int)
    stack = [0]
    while stack:
        x = stack.pop()
        seen[x] += 1
        if ch[x, 0] >= 0:
            assert par[ch[x, 0]] == x and par[ch[x, 1]] == x
            stack += [ch[x, 0], ch[x, 1]]
    assert (seen == 1).all()
    assert (ch[n - 1 :] == -1).all() and (ch[: n - 1] >= 0).all()
    blo, bhi = np.asarray(bvh.lo), np.asarray(bvh.hi)
    np.testing.assert_array_equal(blo[n - 1 :], lo[perm])
    np.testing.assert_array_equal(bhi[n - 1 :], hi[perm])
    for i in range(n - 1):
        for c in ch[i]:
            assert (blo[c] >= blo[i]).all() and (bhi[c] <= bhi[i]).all()
    assert (np.asarray(bvh.size)[0]) == n


@pytest.mark.parametrize("bits", [30, 63])
# 300: the primitive count of the SAH and layout tests below, whose builds then reuse these
# compiled passes
@pytest.mark.parametrize("n,dup", [(2, False), (3, False), (17, False), (300, False), (300, True)])
def test_karras_matches_reference(bits, n, dup):
    lo, hi, c = random_prims(n, seed=n, dup=dup)
    clock = PassClock()  # keeps each pass's output: the sorted keys
    bvh = build.build(lo, hi, c, bits=bits, rounds=0, run=clock)
    keys, _ = clock.outputs["sort"]
    assert tree_ranges(bvh) == reference_ranges([np.asarray(k) for k in keys], n)
    check_tree(bvh, lo, hi)


CASES = {
    "one": random_prims(1),
    "two": random_prims(2),
    "random": random_prims(300, seed=3),
    "duplicates": random_prims(300, seed=4, dup=True),
    "identical": tuple(np.repeat(a[:1], 300, axis=0) for a in random_prims(1, seed=5)),
    "collinear": (
        np.stack([np.linspace(0, 1, 300)] * 3, 1).astype(np.float32) - 0.001,
        np.stack([np.linspace(0, 1, 300)] * 3, 1).astype(np.float32) + 0.001,
        np.stack([np.linspace(0, 1, 300)] * 3, 1).astype(np.float32),
    ),
    "huge": random_prims(300, seed=6, spread=10.0, offset=1e6),
    "tiny": random_prims(300, seed=7, spread=1e-6),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_invariants_and_sah(case):
    lo, hi, c = CASES[case]
    lbvh = build.build(lo, hi, c, rounds=0)
    check_tree(lbvh, lo, hi)
    sah = float(treelets.sah_cost(lbvh.children, lbvh.lo, lbvh.hi))
    current = lbvh
    for _ in range(3):
        current = build.trbvh(current, rounds=1)
        check_tree(current, lo, hi)
        new = float(treelets.sah_cost(current.children, current.lo, current.hi))
        assert new <= sah * (1 + 1e-6)
        sah = new
    assert np.isfinite(sah)


def brute_force_sah(boxes):
    """Minimum sum of C_i * area over internal nodes, over every topology of the leaves."""
    def area(idx):
        lo = np.min([boxes[i][0] for i in idx], axis=0)
        hi = np.max([boxes[i][1] for i in idx], axis=0)
        e = hi - lo
        return 2 * (e[0] * e[1] + e[1] * e[2] + e[2] * e[0])

    def best(idx):
        if len(idx) == 1:
            return 0.0
        first, rest = idx[0], idx[1:]
        out = np.inf
        for k in range(len(rest)):
            for comb in itertools.combinations(rest, k):
                left = (first, *comb)
                right = tuple(i for i in rest if i not in comb)
                out = min(out, best(left) + best(right))
        return treelets.C_INTERNAL * area(idx) + out

    return best(tuple(range(len(boxes))))


def test_treelet_dp_is_optimal_on_a_seven_leaf_tree():
    rng = np.random.default_rng(11)
    for trial in range(3):
        lo, hi, c = random_prims(7, seed=20 + trial, spread=1.0)
        hi = hi + rng.random((7, 3)).astype(np.float32) * 0.3
        bvh = build.build(lo, hi, c, rounds=1)
        area = treelets.box_area(bvh.lo, bvh.hi)
        internal = float(jnp.sum(jnp.where(bvh.children[:, 0] >= 0, area, 0.0)))
        want = brute_force_sah([(lo[i], hi[i]) for i in range(7)]) / treelets.C_INTERNAL
        assert internal == pytest.approx(want, rel=1e-5)


def test_trbvh_improves_a_real_looking_tree():
    lo, hi, c = random_prims(300, seed=9)
    lbvh = build.build(lo, hi, c, rounds=0)
    # two rounds as two calls of one: the round count is static, and one round at 300
    # primitives is the restructure test_invariants_and_sah compiles
    tr = build.trbvh(build.trbvh(lbvh, rounds=1), rounds=1)
    before = float(treelets.sah_cost(lbvh.children, lbvh.lo, lbvh.hi))
    after = float(treelets.sah_cost(tr.children, tr.lo, tr.hi))
    assert after < 0.99 * before


def test_bad_inputs_raise_status():
    with pytest.raises(StatusError):
        build.build(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(StatusError):
        build.build(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(StatusError, match="gamma"):
        build.trbvh(build.build(*random_prims(20), rounds=0), gamma=3)


# The layout and OBB tests' trees: what they check holds for any topology, and one TRBVH round
# over 300 primitives is the restructure the SAH tests above already compiled.
ROUNDS = 1


def segments(n, seed=0):
    rng = np.random.default_rng(seed)
    p0 = rng.random((n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d[: n // 3] = [0, 0, 1]  # axis-aligned: an AABB fits these as well as an OBB
    p1 = (p0 + 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    r = np.full(n, 0.002, np.float32)
    lo = np.minimum(p0, p1) - r[:, None]
    hi = np.maximum(p0, p1) + r[:, None]
    return p0, p1, r, lo, hi


@functools.cache
def _leaf_local_points():
    """jit: each (node, world point) pair in the leaf's OBB frame, as the traversal forms it."""
    def one(tree, i, pt):
        frame, r, length, is_obb = leaf_obb(tree, i)
        x, y, z = point_to_local(frame, (pt[0], pt[1], pt[2]))
        return jnp.stack([x, y, z]), r, length, is_obb

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))


@pytest.mark.parametrize("storage", hybrid.STORAGES)
def test_obb_leaves_contain_their_cylinders_and_follow_the_rule(storage):
    p0, p1, r, lo, hi = segments(300)
    bvh = build.build(lo, hi, 0.5 * (p0 + p1), rounds=ROUNDS)
    obb = hybrid.hybrid_leaves(bvh.perm, p0, p1, r, factor=15.0, storage=storage)
    assert obb.storage == storage
    perm = np.asarray(bvh.perm)
    length = np.linalg.norm(p1 - p0, axis=1)
    v_aabb = np.prod(hi - lo, axis=1)
    want = (length > 0) & (v_aabb > 15.0 * (2 * r) ** 2 * length)
    got = np.asarray(obb.leaf_slot) >= 0
    np.testing.assert_array_equal(got, want[perm])
    assert not got[np.argsort(perm)[: 300 // 3]].any()  # axis-aligned segments keep AABBs
    assert 0 < obb.count < 300 and obb.count == got.sum()
    # The box the traversal tests (``leaf_obb``: stored matrix or rebuilt from the segment)
    # holds points sampled on each OBB leaf's cylinder surface, rims included.
    tree = layout.thread(bvh, obb)
    assert tree.storage == storage
    tprim = np.asarray(tree.prim)
    nodes = [i for i in np.flatnonzero(tprim >= 0) if got[np.argsort(perm)[tprim[i]]]]
    assert len(nodes) == obb.count
    rng = np.random.default_rng(1)
    idx, pts = [], []
    for i in nodes[:80]:
        prim = tprim[i]
        axis = (p1[prim] - p0[prim]) / length[prim]
        e1 = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        u = np.r_[0.0, 1.0, rng.random(18)]
        th = rng.random(20) * 2 * np.pi
        pts.append(p0[prim] + u[:, None] * (p1[prim] - p0[prim])
                   + r[prim] * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2))
        idx += [i] * 20
    loc, rr, ll, is_obb = (np.asarray(a) for a in _leaf_local_points()(
        tree, jnp.asarray(idx, jnp.int32), jnp.asarray(np.concatenate(pts), jnp.float32)))
    assert is_obb.all()
    np.testing.assert_array_equal(rr, r[tprim[idx]])
    np.testing.assert_allclose(ll, length[tprim[idx]], rtol=1e-6)
    tol = 1e-5
    assert (np.abs(loc[:, :2]) <= rr[:, None] + tol).all()
    assert ((loc[:, 2] >= -tol) & (loc[:, 2] <= ll + tol)).all()
    # ... and not loosely: some sampled point reaches the box's side (radius) in every frame
    assert (np.hypot(loc[:, 0], loc[:, 1]) >= rr * (1 - 1e-4)).all()


def test_aabb_layout_has_no_obb_data_and_threads_depth_first():
    p0, p1, r, lo, hi = segments(300, seed=2)
    bvh = build.build(lo, hi, 0.5 * (p0 + p1), rounds=ROUNDS)
    plain = layout.thread(bvh)
    assert plain.obb_slot is None and plain.obb_matrix is None and not plain.hybrid
    assert set(plain.nbytes()) == {"lo", "hi", "skip", "prim"}
    mixed = layout.thread(bvh, hybrid.hybrid_leaves(bvh.perm, p0, p1, r, storage="matrix"))
    derived = layout.thread(bvh, hybrid.hybrid_leaves(bvh.perm, p0, p1, r))
    assert (plain.storage, mixed.storage, derived.storage) == (None, "matrix", "derived")
    assert set(derived.nbytes()) == {"lo", "hi", "skip", "prim", "is_obb"}
    assert derived.obb_slot is None and derived.obb_matrix is None and derived.hybrid
    for t in (plain, mixed, derived):
        skip, prim = np.asarray(t.skip), np.asarray(t.prim)
        tlo, thi = np.asarray(t.lo), np.asarray(t.hi)
        assert sorted(prim[prim >= 0].tolist()) == list(range(300))
        leaves = np.flatnonzero(prim >= 0)
        np.testing.assert_array_equal(skip[leaves], leaves + 1)
        assert skip[0] == t.num_nodes
        for i in np.flatnonzero(prim < 0):
            sub = slice(i + 1, skip[i])
            assert (tlo[sub] >= tlo[i]).all() and (thi[sub] <= thi[i]).all()
            assert skip[i + 1] < skip[i]  # the left child's subtree ends inside i's
    slot = np.asarray(mixed.obb_slot)
    assert (slot[np.asarray(mixed.prim) < 0] == -1).all()
    np.testing.assert_array_equal(np.asarray(derived.is_obb), slot >= 0)


def test_near_first_layout_orders_children_by_distance_to_the_eye():
    p0, p1, _, lo, hi = segments(300, seed=3)
    bvh = build.build(lo, hi, 0.5 * (p0 + p1), rounds=ROUNDS)
    eye = np.array([3.0, -2.0, 0.5], np.float32)
    kids = np.asarray(layout.near_first(bvh.children, bvh.lo, bvh.hi, jnp.asarray(eye)))
    blo, bhi = np.asarray(bvh.lo), np.asarray(bvh.hi)

    def dist(c):
        return np.sum(np.maximum(np.maximum(blo[c] - eye, eye - bhi[c]), 0.0) ** 2)

    internal = kids[:, 0] >= 0
    assert all(dist(a) <= dist(b) for a, b in kids[internal])
    assert (np.sort(kids, axis=1) == np.sort(np.asarray(bvh.children), axis=1)).all()
    t = layout.thread(bvh, eye=eye)
    prim, skip = np.asarray(t.prim), np.asarray(t.skip)
    assert sorted(prim[prim >= 0].tolist()) == list(range(300))
    leaves = np.flatnonzero(prim >= 0)
    np.testing.assert_array_equal(skip[leaves], leaves + 1)
