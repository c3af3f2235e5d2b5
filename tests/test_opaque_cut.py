"""The closest-k walk's opaque cut (``closest_kernel(opaque_cut=True)``) against the walk without it.

Behind an opaque hit (transparency 0) AT's visibility is exactly 0, so the cut may drop every hit
behind the nearest one and the image must not change: where all hair is opaque, the visible
fragment (the nearest, which must also be the float64 oracle's nearest hit), every fragment's
weight x visibility, and alpha are bit-identical; where only some segments are opaque, every
fragment in front of the first opaque one is kept, and the total transmittance is the same 0.
The scene is a stack of hair curtains, so a ray crosses ~20 hairs and the cut has work to do
(counted: the cut walk makes far fewer node tests).
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from curtains import curtain_rays, curtain_segments
from walks import counted, run

from hairjax.bvh import build, hybrid, layout
from hairjax.config import config_from_dict
from hairjax.hair import Segments
from hairjax.oracle import all_hits_np
from hairjax.renderer import driver, raytrace, stages
from hairjax.renderer.stages import fragment_visibility
from hairjax.traverse.closest import closest_kernel
from hairjax.traverse.prims import Prims

LAYERS, STRANDS, SEGS, R, K = 24, 12, 4, 96, 4


@functools.cache
def scene():
    """Curtains of hair (tests/curtains.py) and rays through them, float32 numpy."""
    rng = np.random.default_rng(5)
    p0, p1, r = curtain_segments(rng, LAYERS, STRANDS, SEGS)
    o, d = curtain_rays(rng, R)
    return tuple(a.astype(np.float32) for a in (p0, p1, r, o, d))


@functools.cache
def tree(variant):
    p0, p1, r, _, _ = scene()
    bvh = build.build(np.minimum(p0, p1) - r[:, None], np.maximum(p0, p1) + r[:, None],
                      0.5 * (p0 + p1))
    obb = hybrid.hybrid_leaves(bvh.perm, p0, p1, r) if variant == "hybrid" else None
    return layout.thread(bvh, obb)


def prims_of(opacity):
    """``Prims`` for the curtains: every segment opaque, a third of them, or none."""
    p0, p1, r, _, _ = scene()
    base = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), None, None)
    if opacity == "always":
        return base  # transparency None, default 0
    tau = np.random.default_rng(6).uniform(0.2, 0.9, p0.shape[0]).astype(np.float32)
    if opacity == "per-segment":
        tau[::3] = 0.0
    # "looked-up": an array with no zero, which the kernel must still look up (built by hand).
    return dataclasses.replace(base, transparency=jnp.asarray(tau),
                               may_be_opaque=opacity != "never")


@functools.cache
def walk(opacity, cutoff, cut, variant="hybrid", buf=None):
    """The walk with the cut has a small hit buffer (``buf`` 3: flushed many times, so the cut
    meets buffered hits), the reference without it none (0; the buffer changes no bit,
    test_hit_buffer); test_hit_buffer's ray walks of the same scene size are these walks of
    per-segment opacity (one compiled program each)."""
    _, _, _, o, d = scene()
    buf = (3 if cut else 0) if buf is None else buf
    return run(counted(closest_kernel), tree(variant), prims_of(opacity), o, d, capacity=R, k=K,
               at_nodes=K, cutoff=cutoff, opaque_cut=cut, hit_buffer=buf)


def weights(res, prims):
    """[R, K] weight x AT visibility of each kept fragment, and [R] alpha (as the shading reads)."""
    vis = fragment_visibility(jax.tree_util.tree_map(jnp.asarray, res.at),
                              jnp.asarray(res.frag_t))
    prim = np.maximum(res.frag_prim, 0)
    tau = np.asarray(jax.vmap(jax.vmap(prims.tau))(jnp.asarray(prim)))
    w = np.where(res.frag_prim >= 0, (1.0 - tau) * np.asarray(vis), 0.0)
    return w, 1.0 - np.asarray(res.at.trans[:, -1])


# exact-aabb is slow: the cut is the sink's, whatever the tree's leaf boxes; [paper-hybrid]
# covers all-opaque hair, test_mixed_opacity...[exact] the cut under the exact rule.
@pytest.mark.parametrize(("cutoff", "variant"), [
    ("paper", "hybrid"), pytest.param("exact", "aabb", marks=pytest.mark.slow)])
def test_all_opaque_image_is_unchanged_and_the_nearest_hit_is_the_oracles(cutoff, variant):
    want, got = walk("always", cutoff, False, variant), walk("always", cutoff, True, variant)
    prims = prims_of("always")
    (w0, a0), (w1, a1) = weights(want, prims), weights(got, prims)
    np.testing.assert_array_equal(a1, a0)
    # The visible fragment is the nearest; every other weight is exactly 0 in both walks.
    np.testing.assert_array_equal(got.frag_prim[:, 0], want.frag_prim[:, 0])
    np.testing.assert_array_equal(got.frag_t[:, 0], want.frag_t[:, 0])
    np.testing.assert_array_equal(w1[:, 0], w0[:, 0])
    assert not w1[:, 1:].any() and not w0[:, 1:].any()
    # The nearest hit against the float64 brute force over every segment.
    p0, p1, r, o, d = scene()
    for i in range(R):
        t, idx = all_hits_np(o[i], d[i], p0, p1, r)
        if t.size == 0:
            assert got.frag_prim[i, 0] == -1
            continue
        assert got.frag_prim[i, 0] == idx[np.argmin(t)]
        np.testing.assert_allclose(got.frag_t[i, 0], t.min(), rtol=1e-5)
    # The cut does its job: far fewer boxes tested, and with the exact rule nothing behind the
    # opaque hit is reported as lost to the k-th distance.
    hits = want.frag_prim[:, 0] >= 0
    assert hits.mean() > 0.8
    assert got.tests[:, 0].sum() < 0.75 * want.tests[:, 0].sum()
    assert (got.culled_full <= want.culled_full).all()


@pytest.mark.parametrize("cutoff", ["paper", "exact"])
def test_mixed_opacity_keeps_every_fragment_in_front_of_the_first_opaque_one(cutoff):
    want, got = walk("per-segment", cutoff, False), walk("per-segment", cutoff, True)
    tau = np.asarray(prims_of("per-segment").transparency)
    checked = 0
    for i in range(R):
        opaque = (want.frag_prim[i] >= 0) & (tau[np.maximum(want.frag_prim[i], 0)] == 0)
        if not opaque.any():
            continue
        j = int(np.argmax(opaque))  # the first opaque fragment: it and all in front are kept
        np.testing.assert_array_equal(got.frag_prim[i, :j + 1], want.frag_prim[i, :j + 1])
        np.testing.assert_array_equal(got.frag_t[i, :j + 1], want.frag_t[i, :j + 1])
        checked += 1
    assert checked > R // 2
    blocked = want.at.trans[:, -1] == 0
    assert blocked.mean() > 0.5
    np.testing.assert_array_equal(got.at.trans[:, -1][blocked], 0.0)
    assert got.tests[:, 0].sum() < want.tests[:, 0].sum()


def test_hair_with_no_opaque_segment_walks_as_without_the_cut():
    assert prims_of("looked-up").opacity == "per-segment"  # looked up, never found
    a, b = walk("looked-up", "exact", True, buf=0), walk("looked-up", "exact", False, buf=0)
    jax.tree_util.tree_map(np.testing.assert_array_equal, a, b)


def test_opacity_kinds_come_from_the_data():
    p0, p1, r, _, _ = scene()
    e = p0.shape[0]

    def from_segments(transparency, default):
        return Prims.from_segments(Segments(p0, p1, r, transparency, None, default, (1, 1, 1),
                                            np.zeros(e, np.int32)))

    assert from_segments(None, 0.0).opacity == "always"
    assert from_segments(None, 0.3).opacity == "never"
    half = np.full(e, 0.5, np.float32)
    assert from_segments(half, 0.0).opacity == "never"  # the default is unused: an array exists
    some = half.copy()
    some[7] = 0.0
    prims = from_segments(some, 0.5)
    assert prims.opacity == "per-segment"
    assert bool(prims.is_opaque(7)) and not bool(prims.is_opaque(6))
    assert bool(from_segments(None, 0.0).is_opaque(3))
    # Built by hand, an array may hold zeros: the safe answer is to look.
    by_hand = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), jnp.asarray(half), None)
    assert by_hand.opacity == "per-segment"


def test_rendered_opaque_image_is_bit_identical_with_and_without_the_cut(monkeypatch):
    """End to end (trace, shadow rays, shading) on a procedural groom made opaque."""
    cfg = config_from_dict({
        "name": "tiny", "scene": {"procedural": "straight", "scale": 0.02},
        "image": {"width": 20, "height": 20},
        "render": {"method": "ray", "rate": 2, "lanes": 128, "bvh": "hybrid"}})
    scene = driver.prepare(cfg)
    scene = dataclasses.replace(scene, prims=dataclasses.replace(
        scene.prims, transparency=None, default_transparency=0.0))
    cut = driver.render(cfg, scene)
    monkeypatch.setattr(stages, "ray_trace_pass",
                        functools.partial(raytrace.ray_trace_pass, opaque_cut=False))
    ref = driver.render(cfg, scene)
    np.testing.assert_array_equal(cut.image, ref.image)
    np.testing.assert_array_equal(cut.alpha, ref.alpha)
    assert 0.05 < ref.alpha.mean() < 0.95
    # A sparse groom (few hairs behind one another): a small saving, but a saving.
    assert cut.counters["node_tests_per_pixel"] < ref.counters["node_tests_per_pixel"]
