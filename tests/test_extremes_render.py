"""Extreme cases end to end (``hairjax.bench.extremes``): renders stay finite, transparency
extremes, bit-identical cone renders across runs and tile sizes, and shadows through the
renderer's passes (no self-shadowing acne, a light exactly at a shading point)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from extremes_util import case_param, fail_problems

from hairjax.bench.extremes.cases import CASE, CASES
from hairjax.bench.extremes.geo import BACKGROUND, LANES, RATE, THRESHOLD, K, R, first_hits
from hairjax.bench.extremes.kernels import geo_of, prims_of, tree_of
from hairjax.bench.extremes.renders import measure_render, render_case, render_config
from hairjax.bench.extremes.scenes import FOV_FAR
from hairjax.config import LightConfig
from hairjax.fragments import at as atmod
from hairjax.geometry.lights import Lights


@pytest.mark.parametrize("name", [
    case_param(c, check="render", slow=c.render_slow) for c in CASES if c.render])
def test_render_is_finite(name):
    m = measure_render(name)
    fail_problems(m["problems"])
    if CASE[name].visible:
        assert m["hair_pixels"] > 0, "the render shows no hair: the case tests nothing"


@pytest.mark.slow
def test_render_is_finite_camera_far_framed():
    """The far camera with a field of view that frames the groom (its own compilation)."""
    m = measure_render("camera_far_1e4", fov=FOV_FAR)
    fail_problems(m["problems"])
    assert m["hair_pixels"] > 0


def test_transparency_extremes_render():
    """tau = 1: every hair is invisible, the image is exactly the background and alpha 0;
    tau = 0: a sample is fully covered or not, alpha is a multiple of 1 / RATE^2."""
    clear = render_case("transparency_1")
    np.testing.assert_array_equal(clear.alpha, 0.0)
    np.testing.assert_array_equal(clear.image, np.broadcast_to(
        np.float32(BACKGROUND), clear.image.shape))
    opaque = render_case("transparency_0")
    steps = opaque.alpha * RATE * RATE
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-5)
    assert opaque.alpha.max() > 0


def test_cone_render_deterministic_across_runs_and_tile_sizes():
    a = render_case("cone_spread_pixel", "cone")
    b = render_case("cone_spread_pixel", "cone")
    c = render_case("cone_spread_pixel", "cone", tile_pixels=64)
    assert a.tiles == 1 and c.tiles == 4
    assert (a.alpha > 0).any()
    for key in ("image", "alpha", "tests"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        np.testing.assert_array_equal(getattr(a, key), getattr(c, key))


# --- shadows through the renderer's passes -------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("shading",))
def _passes(tree, prims, lights, points, prim, t, view, shading):
    """BVH shadow rays + shading_pass on one fragment per sample [S] at ``points``."""
    from hairjax.renderer.passes import shading_pass
    from hairjax.shadows import BvhRays, TransmitOptions

    s = points.shape[0]
    pts = points[:, None, None, :]
    ok = jnp.ones((s, 1, 1), bool)
    trans, _ = BvhRays(tree).transmit(prims, lights, points, prim, ok.reshape(-1),
                                      TransmitOptions(THRESHOLD, LANES, 4))
    trans = trans[:, None, None, :]
    tau = jax.vmap(prims.tau)(prim)
    at = jax.vmap(lambda z, tt: atmod.at_insert(atmod.at_init(K), z, tt))(t, tau)
    rgb, alpha = shading_pass(prims, lights, shading, view, prim[:, None], (1.0 - tau)[:, None],
                              t[:, None], at, pts, ok, trans, jnp.asarray(BACKGROUND))
    return trans[:, 0, 0, :], rgb, alpha


def _run_passes(name, lights):
    g = geo_of(name)
    t, prim = first_hits(g)
    hit = prim >= 0
    pts = (g.o.astype(np.float64) + np.where(hit, t, 0)[:, None] * g.d).astype(np.float32)
    cfg = render_config(name)
    lt = Lights.from_config([LightConfig(**x) for x in lights])
    trans, rgb, alpha = _passes(tree_of(name, "aabb"), prims_of(name), lt, jnp.asarray(pts),
                                jnp.asarray(np.maximum(prim, 0), jnp.int32),
                                jnp.asarray(np.where(hit, t, 0), jnp.float32), jnp.asarray(g.d),
                                cfg.shading)
    return hit, np.asarray(trans), np.asarray(rgb), np.asarray(alpha), pts


def _light_tables(lights):
    return [{k: (tuple(v) if isinstance(v, list) else v) for k, v in x.items()} for x in lights]


def test_no_self_shadowing_acne_through_the_transmittance_pass():
    """The renderer's transmittance pass on points exactly on the lit side of a convex strand
    (the camera rays' first hits), lights on the camera's side: every point is fully lit."""
    g = geo_of("shadow_acne")
    hit, trans, rgb, _, _ = _run_passes("shadow_acne", _light_tables(g.lights))
    assert hit.sum() > R // 2
    np.testing.assert_array_equal(trans[hit], 1.0)
    assert np.isfinite(rgb).all()


def test_light_exactly_at_a_shading_point():
    """A point light placed exactly at a shading point: zero-length shadow ray (lit), the
    inverse-square irradiance clamped (MIN_LIGHT_DIST): finite colour, no NaN."""
    hit, _, _, _, pts = _run_passes("light_on_hair", _light_tables(geo_of("light_on_hair").lights))
    i = int(np.flatnonzero(hit)[0])
    at_point = [{"kind": "point", "position": tuple(float(c) for c in pts[i]),
                 "intensity": 1e-6}, {"kind": "directional", "direction": (0.0, 0.0, -1.0)}]
    hit, trans, rgb, alpha, _ = _run_passes("light_on_hair", at_point)
    assert trans[i, 0] == 1.0
    assert np.isfinite(rgb).all() and np.isfinite(alpha).all() and (rgb >= 0).all()
