"""OBB leaf storage of the hybrid BVH: "derived" (frames rebuilt from the leaf's segment at
traversal) against "matrix" (stored 3x4 frames, the paper's): the same boxes, hence the same
hits, fragments and images; and the layout memory each costs.

"The same box": one function builds both, and compiled alone the two agree bit for bit. Inside a
fused walk XLA:CPU may contract a*b + c into an FMA differently for a frame it computes than for
one it loads, so a box can move by an ulp (both are padded by OBB_PAD, 1e-6 relative, so both
hold the cylinder); a node whose entry lies within that ulp of the cut-off may then be tested in
one walk and not the other (measured: 1 primitive test in 1.26M on straight.hair's cones). The
walks' test counts are therefore compared to within 2; hits, fragments and images exactly.

One strand scene (50 strands x 6 segments in the unit box), one batch of rays and of cones: each
kernel compiles once per storage. (300 segments and 192 rays, as test_traverse's scene: the
BVH build and the derived tree's closest-k walk share its compiled programs, tests/walks.py.)
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from walks import run

from hairjax.bvh import build, hybrid, layout, stats
from hairjax.config import config_from_dict
from hairjax.hair import segments_of
from hairjax.renderer import driver
from hairjax.scenes import make_scene
from hairjax.traverse.anyhit import shadow_kernel
from hairjax.traverse.closest import FAR, closest_kernel
from hairjax.traverse.cone import cone_kernel
from hairjax.traverse.prims import Prims, leaf_obb

NS, SPS, R, K = 50, 6, 192, 8
E = NS * SPS
# leaf_obb on every node of a tree: one program per tree shape and storage
leaf_frames = jax.jit(jax.vmap(leaf_obb, in_axes=(None, 0)))


@functools.cache
def scene():
    rng = np.random.default_rng(11)
    pts = np.empty((NS, SPS + 1, 3))
    pts[:, 0] = rng.random((NS, 3))
    heading = rng.normal(size=(NS, 3))
    for j in range(SPS):
        heading = heading + 0.6 * rng.normal(size=(NS, 3))
        heading /= np.linalg.norm(heading, axis=1, keepdims=True)
        pts[:, j + 1] = pts[:, j] + heading * rng.uniform(0.05, 0.15, (NS, 1))
    pts = pts.astype(np.float32)
    p0 = pts[:, :-1].reshape(-1, 3)
    p1 = pts[:, 1:].reshape(-1, 3)
    r = np.repeat(rng.uniform(0.0015, 0.006, NS), SPS).astype(np.float32)
    tau = rng.uniform(0.0, 0.9, E).astype(np.float32)
    lo = np.minimum(p0, p1) - r[:, None]
    hi = np.maximum(p0, p1) + r[:, None]
    bvh = build.build(lo, hi, 0.5 * (p0 + p1))
    prims = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), jnp.asarray(tau), None)
    trees = {s: layout.thread(bvh, hybrid.hybrid_leaves(bvh.perm, prims.p0, prims.p1,
                                                        prims.radius, storage=s))
             for s in hybrid.STORAGES}
    u = rng.normal(size=(R, 3))
    o = 0.5 + 2.5 * u / np.linalg.norm(u, axis=1, keepdims=True)
    near = rng.integers(0, E, R)
    target = 0.5 * (p0[near] + p1[near]) + 0.003 * rng.normal(size=(R, 3))
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tan = rng.uniform(0.002, 0.02, R).astype(np.float32)
    return trees, prims, (jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32),
                          jnp.asarray(tan))


def np_tree(x):
    return jax.tree_util.tree_map(np.asarray, x)


def assert_same(a, b):
    """Equal outputs of two walks; the ``tests`` counters to within 2 in total (module doc)."""
    def counters_and_rest(r):  # a closest-k walk's ``Closest``, or a shadow walk's dict
        if isinstance(r, dict):
            return r["tests"], {k: v for k, v in r.items() if k != "tests"}
        return r.tests, r._replace(tests=None)

    (ca, ra), (cb, rb) = counters_and_rest(a), counters_and_rest(b)
    assert np.abs(ca.sum(0) - cb.sum(0)).max() <= 2
    la, ta = jax.tree_util.tree_flatten(ra)
    lb, tb = jax.tree_util.tree_flatten(rb)
    assert ta == tb
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(x, y)


def test_scene_has_both_leaf_kinds():
    trees, _, _ = scene()
    d, m = trees["derived"], trees["matrix"]
    assert (d.storage, m.storage) == ("derived", "matrix")
    flags = np.asarray(d.is_obb)
    assert 0.2 * E < flags.sum() < E  # OBB and AABB leaves both present
    np.testing.assert_array_equal(flags, np.asarray(m.obb_slot) >= 0)
    assert not flags[np.asarray(d.prim) < 0].any()  # internal nodes stay AABBs


def test_derived_frames_are_the_stored_frames_bit_for_bit():
    """``leaf_obb`` on every node: rotation rows, origin, r, L and the flag agree exactly."""
    trees, _, _ = scene()
    nodes = jnp.arange(trees["derived"].num_nodes, dtype=jnp.int32)
    (rows_d, org_d), r_d, l_d, f_d = np_tree(leaf_frames(trees["derived"], nodes))
    (rows_m, org_m), r_m, l_m, f_m = np_tree(leaf_frames(trees["matrix"], nodes))
    np.testing.assert_array_equal(f_d, f_m)
    for a, b in [(r_d, r_m), (l_d, l_m), *zip(org_d, org_m),
                 *((x, y) for ea, eb in zip(rows_d, rows_m) for x, y in zip(ea, eb))]:
        np.testing.assert_array_equal(a[f_d], b[f_d])
    # and the frame is the segment's: origin p0, third row along p1 - p0
    _, prims, _ = scene()
    prim = np.asarray(trees["derived"].prim)[f_d]
    p0, p1 = np.asarray(prims.p0)[prim], np.asarray(prims.p1)[prim]
    np.testing.assert_array_equal(np.stack(org_d, 1)[f_d], p0)
    w = (p1 - p0) / np.linalg.norm(p1 - p0, axis=1, keepdims=True)
    np.testing.assert_allclose(np.stack(rows_d[2], 1)[f_d], w, atol=2e-6)


@pytest.mark.parametrize("offset,scale", [(1e5, 1.0), (0.0, 1e-4), (-3e4, 50.0)])
def test_derived_frames_match_far_from_the_origin(offset, scale):
    """Far-offset, tiny and huge segments (the extremes suite's kinds of scene, which test the
    matrix storage): the derived frames still equal the stored ones bit for bit."""
    rng = np.random.default_rng(5)
    n = E  # the scene's size: its build's programs (rounds=0 skips the restructuring)
    p0 = (offset + scale * rng.random((n, 3))).astype(np.float32)
    p1 = (p0 + scale * 0.1 * rng.normal(size=(n, 3))).astype(np.float32)
    r = np.full(n, scale * 1e-3, np.float32)
    p1[:3] = p0[:3]  # zero-length segments keep AABBs
    bvh = build.build(np.minimum(p0, p1) - r[:, None], np.maximum(p0, p1) + r[:, None],
                      0.5 * (p0 + p1), rounds=0)
    got = {}
    for s in hybrid.STORAGES:
        tree = layout.thread(bvh, hybrid.hybrid_leaves(bvh.perm, p0, p1, r, storage=s))
        got[s] = np_tree(leaf_frames(tree, jnp.arange(tree.num_nodes, dtype=jnp.int32)))
    flags = got["derived"][3]
    np.testing.assert_array_equal(flags, got["matrix"][3])
    assert 0 < flags.sum() < n
    for a, b in zip(*(jax.tree_util.tree_leaves(got[s][:3]) for s in hybrid.STORAGES)):
        np.testing.assert_array_equal(a[flags], b[flags])


# exact is slow: the OBB leaf test is the same under either cut-off rule
@pytest.mark.parametrize("cutoff", ["paper", pytest.param("exact", marks=pytest.mark.slow)])
def test_closest_and_shadow_walks_are_identical(cutoff):
    trees, prims, (o, d, _) = scene()
    out = {s: run(closest_kernel, t, prims, o, d, capacity=R, k=K, cutoff=cutoff)
           for s, t in trees.items()}
    assert_same(out["derived"], out["matrix"])
    assert (out["derived"].frag_prim[:, 0] >= 0).sum() > R // 3  # most rays hit something
    if cutoff == "exact":
        tmax = jnp.full((R,), FAR, jnp.float32)
        skip = jnp.full((R,), -1, jnp.int32)
        sh = {s: run(shadow_kernel, t, prims, o, d, tmax, skip, capacity=R)
              for s, t in trees.items()}
        assert_same(sh["derived"], sh["matrix"])


def test_cone_fragments_are_identical():
    trees, prims, (o, d, tan) = scene()
    # (no hit buffer, half the compile: the leaf boxes are what differ, the buffer changes no
    # bit, test_hit_buffer)
    out = {s: run(cone_kernel, t, prims, o, d, tan, capacity=R, k=K, cutoff="paper",
                  coverage="rays5", hit_buffer=0) for s, t in trees.items()}
    assert_same(out["derived"], out["matrix"])
    assert (out["derived"].frag_prim[:, 0] >= 0).sum() > R // 6  # (the 0.3 rule drops many)


@pytest.mark.slow  # the closest-k, cone and shadow walks are compared bit for bit above
def test_render_images_are_identical():
    base = {"scene": {"procedural": "straight", "scale": 0.02},
            "image": {"width": 16, "height": 16},
            "render": {"method": "cone", "rate": 2, "lanes": 128, "bvh": "hybrid"}}
    outs = {}
    for s in hybrid.STORAGES:
        cfg = config_from_dict({**base, "render": {**base["render"], "obb_storage": s}})
        sc = driver.prepare(cfg)
        assert sc.tree.storage == s and sc.bvh["obb_storage"] == s
        outs[s] = driver.render(cfg, sc)
    d, m = outs["derived"], outs["matrix"]
    assert d.bvh["obb_leaves"] == m.bvh["obb_leaves"] > 0
    np.testing.assert_array_equal(d.image, m.image)
    np.testing.assert_array_equal(d.alpha, m.alpha)
    for key, value in d.counters.items():
        assert value == pytest.approx(m.counters[key], rel=1e-4), key
    assert d.bvh["bytes"] < m.bvh["bytes"]


def test_derived_tree_shares_the_render_prims():
    """The renderer's derived tree references its Prims' buffers: no second copy."""
    # (test_opaque_cut's rendered groom: one BVH build compiled for both)
    cfg = config_from_dict({"scene": {"procedural": "straight", "scale": 0.02},
                            "render": {"bvh": "hybrid"}})
    sc = driver.prepare(cfg)
    assert sc.tree.storage == "derived"
    assert sc.tree.seg_p0 is sc.prims.p0 and sc.tree.seg_p1 is sc.prims.p1
    assert sc.tree.seg_radius is sc.prims.radius
    own = sc.tree.owned()  # what a BVH transfer moves (Table 5): no segment arrays
    assert own.seg_p0 is None and own.seg_p1 is None and own.seg_radius is None
    assert own.nbytes() == sc.tree.nbytes() and own.is_obb is sc.tree.is_obb
    from hairjax.experiments.tables import transfer_seconds
    # on the CPU backend a device_put is no transfer, and Table 5 leaves the column out
    assert transfer_seconds(sc.tree, 1) is None


def test_hybrid_memory_overhead_within_target():
    """The issue's target, hybrid layout <= +15% over AABB, as a property of the layout: the
    derived storage adds one byte per node (+1/32); the stored matrices of a curly groom
    (~64% OBB leaves) add ~+69%, which this bound would reject."""
    segs = segments_of(make_scene("curly", scale=0.0005))
    over = {}
    for s in hybrid.STORAGES:
        built = stats.build_scene_bvhs(segs, ("aabb", "hybrid"), rounds=0, obb_storage=s)
        (_, a), (th, h) = built["aabb"], built["hybrid"]
        assert th.storage == h["obb_storage"] == s and h["obb_leaf_fraction"] > 0.5
        assert a["bytes"] == 32 * a["nodes"] and set(a["array_bytes"]) == {"lo", "hi", "skip",
                                                                           "prim"}
        over[s] = stats.memory_overhead(a["bytes"], h["bytes"])
    assert over["derived"] <= 15.0
    assert over["derived"] == pytest.approx(100 / 32)
    assert over["matrix"] > 15.0
