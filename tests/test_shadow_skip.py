"""Shadow rays only where they can change the image (``render.shadow_min_weight``).

A fragment enters its pixel with weight x AT visibility; behind opaque hair that product is
exactly 0, so its shadow rays cannot matter. At the default (0) the image must be bit-identical
to tracing every point's shadow rays, with fewer rays; above 0 the change per pixel is bounded
by K x min_weight x the brightest a shading point can be.
"""

import dataclasses
import functools
import json

import jax.numpy as jnp
import numpy as np
import pytest

from hairjax.camera import pixel_samples
from hairjax.config import config_from_dict
from hairjax.renderer import driver, stages, tiles
from hairjax.shadows import BvhRays, TransmitOptions

BASE = {
    "name": "skip",
    "scene": {"procedural": "straight", "scale": 0.3},  # fragments behind fragments
    "image": {"width": 24, "height": 24},
    "render": {"lanes": 128},
}


def cfg(**render):
    raw = json.loads(json.dumps(BASE))
    raw["render"].update(render)
    return config_from_dict(raw)


@functools.cache
def scene(opaque):
    """BASE's groom, its hair as is or all opaque: one scene size, so one BVH build compiled."""
    s = driver.prepare(config_from_dict(json.loads(json.dumps(BASE))))
    if opaque:  # every hair opaque: all fragments behind the first one of a ray are hidden
        s = dataclasses.replace(s, prims=dataclasses.replace(
            s.prims, transparency=None, default_transparency=0.0))
    return s


def passes(c, s, min_weight):
    """(rgb [P, 3], alpha [P], shadow rays cast, samples with a fragment) of the whole image
    in one tile."""
    r = c.render
    trace, _ = stages.trace_fn(c, plain=False)
    total = c.image.width * c.image.height
    ids = np.arange(total)
    frags = trace(s.tree, s.prims, s.camera, *pixel_samples(ids % c.image.width,
                                                            ids // c.image.width, r.rate),
                  jnp.int32(r.rate), jnp.int32(r.seed))
    opts = dataclasses.replace(TransmitOptions.of(r), min_weight=min_weight)
    trans, counts = stages.transmit(BvhRays(s.tree), s.prims, s.lights, frags, opts=opts)
    rgb, alpha = stages.shade(s.prims, s.lights, frags, trans,
                               jnp.asarray(c.image.background, jnp.float32),
                               shading=c.shading)
    spp = r.rate * r.rate
    rgb, alpha = (tiles.pixel_mean(np.asarray(x).reshape((total, spp) + x.shape[1:]))
                  for x in (rgb, alpha))
    hit = int((np.asarray(frags.frag_prim)[:, 0] >= 0).sum())
    return rgb, alpha, int(counts[2]), hit


# ray is slow: both methods choose their shadow points in the same stage (stages.shadow_points)
@pytest.mark.parametrize("method", [pytest.param("ray", marks=pytest.mark.slow), "cone"])
def test_skipping_hidden_fragments_changes_nothing_but_the_ray_count(method):
    c = cfg(method=method, rate=2)
    s = scene(opaque=True)
    rgb_all, a_all, n_all, _ = passes(c, s, None)
    rgb, a, n, hit = passes(c, s, 0.0)
    np.testing.assert_array_equal(rgb, rgb_all)
    np.testing.assert_array_equal(a, a_all)
    assert a_all.max() > 0.2  # the hair is in view
    assert n <= n_all
    if method == "ray":  # opaque hair: only a ray's first fragment is seen, lit by each light
        assert n == hit * len(c.lights) < n_all
    # (a cone's fragments are partial: coverage < 1 leaves the ones behind visible)


def test_a_positive_min_weight_changes_pixels_by_at_most_its_bound():
    """Through the driver, so that ``render.shadow_min_weight`` is the value used."""
    mw = 0.05
    c = cfg(method="cone", rate=2)
    s = scene(opaque=False)
    # the default, 0, skips only points that add nothing: the first test's bits
    exact = driver.render(c, s)
    skipping = driver.render(dataclasses.replace(
        c, render=dataclasses.replace(c.render, shadow_min_weight=mw)), s)
    np.testing.assert_array_equal(skipping.alpha, exact.alpha)  # alpha comes from AT
    assert 0 < skipping.counters["shadow_rays"] < exact.counters["shadow_rays"]
    sh = c.shading
    # brightest a point can be: ambient + every light fully lit with the highest highlight
    radiance = np.array([lc.intensity for lc in c.lights]) / np.pi
    brightest = sh.ambient + radiance.sum() * (sh.diffuse + sh.specular)
    diff = np.abs(skipping.image - exact.image)
    assert diff.max() <= c.render.fragments * mw * brightest
    assert diff.max() > 0  # something was skipped that mattered a little


def test_one_shadow_ray_per_fragment_is_its_central_points_and_stands_for_all():
    """``render.shadow_per = "fragment"``: each fragment's light transmittance is the per-point
    walk's at its most central selected point (the same kernel on the same point: the same bits),
    every point of the fragment gets it, and one ray per fragment and light is cast."""
    c = cfg(method="cone", rate=2)
    s = scene(opaque=False)
    r = c.render
    trace, _ = stages.trace_fn(c, plain=False)
    ids = np.arange(c.image.width * c.image.height)
    frags = trace(s.tree, s.prims, s.camera, *pixel_samples(ids % c.image.width,
                                                            ids // c.image.width, r.rate),
                  jnp.int32(r.rate), jnp.int32(r.seed))
    each = TransmitOptions.of(r)
    one = TransmitOptions.of(dataclasses.replace(r, shadow_per="fragment"))
    assert one == dataclasses.replace(each, per_fragment=True)
    t_each, n_each = (np.asarray(x) for x in stages.transmit(BvhRays(s.tree), s.prims,
                                                             s.lights, frags, opts=each))
    t_one, n_one = (np.asarray(x) for x in stages.transmit(BvhRays(s.tree), s.prims, s.lights,
                                                           frags, opts=one))
    sel = np.asarray(stages.shadow_points(frags, each.min_weight))  # [S, K, Q]
    q = sel.shape[-1]
    lit = sel.any(axis=-1)
    assert q == 4 and (sel.sum(axis=-1) > 1).any() and lit.sum() > 100
    # the oracle's choice: the selected point nearest the middle, the lower of a tie
    order = np.argsort(np.abs(2 * np.arange(q) - (q - 1)), kind="stable")
    first = np.argmax(sel[..., order], axis=-1)
    pick = np.where(lit, order[first], 0)
    np.testing.assert_array_equal(np.asarray(stages.central_point(jnp.asarray(sel))), pick)
    s_i, k_i = np.nonzero(lit)
    want = t_each[s_i, k_i, pick[s_i, k_i]]  # [F, NL]
    np.testing.assert_array_equal(t_one[s_i, k_i], np.broadcast_to(want[:, None], (
        len(s_i), q, want.shape[-1])))
    nl = len(c.lights)
    assert int(n_each[2]) == int(sel.sum()) * nl and int(n_one[2]) == int(lit.sum()) * nl
    # through the driver: the same coverage and AT (alpha), fewer rays, nearly the same image
    point = driver.render(c, s)
    shared = driver.render(dataclasses.replace(c, render=dataclasses.replace(
        r, shadow_per="fragment")), s)
    np.testing.assert_array_equal(shared.alpha, point.alpha)
    assert shared.counters["shadow_rays"] < 0.6 * point.counters["shadow_rays"]
    # a 24x24 pixel spans a tenth of the groom, so its points see different shadows (12% of the
    # image's mean measured here); at the tables' resolution the cost is docs/notes'
    diff = np.abs(shared.image - point.image)
    assert 0 < diff.mean() < 0.25 * point.image.mean()
