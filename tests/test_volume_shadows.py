"""shadows = "volume": the volumetric shadow map against shadow rays (the float64 oracle and the
renderer's own ray pass), its edge cases, the config and an end-to-end render."""

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny import BASE, cfg

from hairjax import oracle
from hairjax.config import LightConfig, config_from_dict
from hairjax.errors import ConfigError
from hairjax.geometry.lights import Lights
from hairjax.hair import Segments
from hairjax.renderer import driver
from hairjax.shadows import TransmitOptions, builds
from hairjax.shadows import volume as vs
from hairjax.traverse.prims import Prims


def strands(y, z, r, tau, segs=4, x=(-1.5, 1.5)):
    """Straight hairs along x at (y[i], z[i]), ``segs`` segments each, as Segments."""
    y, z = np.asarray(y, np.float64), np.asarray(z, np.float64)
    xs = np.linspace(*x, segs + 1)
    p0 = np.stack([np.broadcast_to(xs[:-1], (y.size, segs)),
                   np.repeat(y[:, None], segs, 1), np.repeat(z[:, None], segs, 1)], -1)
    p1 = p0.copy()
    p1[..., 0] = xs[1:]
    e = y.size * segs
    return Segments(p0=p0.reshape(-1, 3).astype(np.float32),
                    p1=p1.reshape(-1, 3).astype(np.float32), radius=np.full(e, r, np.float32),
                    transparency=None, colors=None, default_transparency=float(tau),
                    default_color=(1.0, 1.0, 1.0),
                    strand=np.repeat(np.arange(y.size), segs).astype(np.int32))


# Lookups run on LOOKUP_ROWS points (the rest copies of the first, invalid): every lookup of
# one scene and grid shares one compiled pass. Each point's lookup is independent of the others.
LOOKUP_ROWS = 4096


def pad_rows(pts, prim, ok, rows):
    """Points [P, 3], segments [P] and validity [P] padded to ``rows`` (pads invalid)."""
    pts, prim, ok = (np.asarray(a) for a in (pts, prim, ok))
    p = len(pts)
    assert p <= rows
    take = np.r_[np.arange(p), np.zeros(rows - p, int)]
    return pts[take], prim[take], np.r_[ok, np.zeros(rows - p, bool)]


def volume_trans(seg, travel, pts, prim, n, ok=None):
    """[P, NL] volume transmittance at points [P, 3] lying on segments ``prim`` [P]."""
    prims = Prims.from_segments(seg)
    lights = Lights.from_config([LightConfig(direction=t) for t in travel])
    vol, _ = vs.prepare_volumes(prims, lights, n)
    p = len(pts)
    ok = np.ones(p, bool) if ok is None else ok
    pts, prim, ok = pad_rows(pts, prim, ok, LOOKUP_ROWS)
    tr, counts = jax.jit(vol.transmit, static_argnames=("opts",))(
        prims, None, jnp.asarray(pts, jnp.float32), jnp.asarray(prim, jnp.int32),
        jnp.asarray(ok), opts=TransmitOptions())
    assert tr.shape == (LOOKUP_ROWS, len(travel)) and tr.dtype == jnp.float32
    assert not np.asarray(counts).any()  # no shadow rays
    assert (np.asarray(tr)[p:] == 0).all()  # invalid points: 0
    return np.asarray(tr)[:p]


def oracle_trans(seg, travel, pts):
    """[P] float64 shadow-ray transmittance: the product of tau over every hair crossed."""
    d = -np.asarray(travel, np.float64) / np.linalg.norm(travel)
    hit, _, _, _ = oracle.ray_cylinder_np(np.asarray(pts, np.float64)[:, None, :], d, seg.p0,
                                          seg.p1, seg.radius, 0.0, np.inf)  # [P, E]
    return seg.default_transparency ** hit.sum(axis=1)


@functools.cache
def random_slab():
    """400 hairs at random (y, z) in a slab 0.1 <= z <= 0.4, r = 0.004, tau = 0.3: per column a
    Poisson number of hairs, mean 400 x 2r / 2 = 1.6 (independent positions)."""
    rng = np.random.default_rng(0)
    return strands(rng.uniform(-1, 1, 400), rng.uniform(0.1, 0.4, 400), 0.004, 0.3)


TILTED = (0.3, 0.2, -1.0)


@pytest.mark.parametrize("travel", [(0.0, 0.0, -1.0), TILTED])
def test_random_slab_mean_matches_the_shadow_ray_oracle(travel):
    """Below the slab, the mean over 2000 points of the volume transmittance agrees with the
    float64 shadow rays' within 0.02 (measured: <= 0.01 for N = 16..64; the mean is ~0.35).
    Closed form for independent hairs: (1 - 2r/2 x (1 - tau))^400 = exp(-1.12) ~ 0.33; the
    estimator with -log(tau) in place of 1 - tau would give ~0.15 and fail."""
    seg = random_slab()
    rng = np.random.default_rng(1)
    pts = np.stack([rng.uniform(-0.5, 0.5, 2000), rng.uniform(-0.6, 0.6, 2000),
                    np.full(2000, -0.2)], -1)
    ray = oracle_trans(seg, travel, pts)
    assert 0.25 < ray.mean() < 0.45
    for n in (16, 48):
        vol = volume_trans(seg, [travel], pts, np.zeros(2000), n)[:, 0]
        assert np.isfinite(vol).all() and (vol > 0).all() and (vol <= 1).all()
        assert abs(vol.mean() - ray.mean()) < 0.02, (n, vol.mean(), ray.mean())
        # pointwise it is a smoothed map: nothing finer than a cell, so only a loose bound
        assert np.sqrt(np.mean((vol - ray) ** 2)) < 0.45


def test_nothing_toward_the_light_gives_one():
    """Above the slab (toward the light) and beside it (outside the grid across the light)
    there is no hair in front: transmittance 1 within 1e-6."""
    seg = random_slab()
    above = np.stack([np.linspace(-1, 1, 50), np.linspace(-1, 1, 50), np.full(50, 0.6)], -1)
    beside = np.stack([np.zeros(50), np.linspace(1.2, 3.0, 50), np.full(50, 0.0)], -1)
    for travel in ((0.0, 0.0, -1.0), (0.0, 0.0, -1.0 - 1e-3)):
        vol = volume_trans(seg, [travel], np.concatenate([above, beside]), np.zeros(100), 16)
        np.testing.assert_allclose(vol, 1.0, atol=1e-6)


def test_single_hair_own_segment_and_shadow_integral():
    """One hair (two segments, tau = 0.3, r = 0.02) at the origin along x, light from +z, two
    far-away hairs at y = +-1 framing the grid.

    * points on the hair's own surface, lit side and dark side: 1 within 1e-5 (the shadow
      rays skip their own segment; the lookup subtracts its own splat points exactly);
    * the shadow's integral across y below the hair, int (1 - T) dy, equals the closed form
      2 r (1 - tau) within 10% (the map blurs the shadow over a few cells, the area holds).
    """
    seg = strands([0.0, -1.0, 1.0], [0.0, 0.0, 0.0], 0.02, 0.3, segs=2, x=(-1.0, 1.0))
    down = (0.0, 0.0, -1.0)
    own = np.array([[0.5, 0.0, 0.02], [0.5, 0.0, -0.02], [-0.5, 0.0, 0.02],
                    [-0.5, 0.01, -0.017]])
    vol = volume_trans(seg, [down], own, [1, 1, 0, 0], 32)
    np.testing.assert_allclose(vol, 1.0, atol=1e-5)
    # the same points counted with another segment as "own" are shadowed by their own hair
    assert (volume_trans(seg, [down], own, [4, 4, 5, 5], 32)[1::2] < 0.9).all()

    ys = np.linspace(-0.4, 0.4, 4001)
    below = np.stack([np.full(ys.size, 0.5), ys, np.full(ys.size, -0.3)], -1)
    exact = 2 * 0.02 * (1 - 0.3)
    ray = oracle_trans(seg, down, below)
    dy = ys[1] - ys[0]
    assert abs(np.sum(1 - ray) * dy - exact) < 0.01 * exact
    for n in (16, 32):
        vol = volume_trans(seg, [down], below, np.zeros(ys.size), n)[:, 0]
        assert abs(np.sum(1 - vol) * dy - exact) < 0.1 * exact, (n, np.sum(1 - vol) * dy)


def test_edge_cases_are_finite():
    """Opaque hair (tau = 0), a zero-length segment, a flat scene across the light, a light along
    an axis, points far outside the grid, invalid points: finite, in [0, 1], invalid ones 0."""
    seg = strands([0.0, 0.1, 0.2], [0.0, 0.0, 0.0], 0.01, 0.0)
    seg = dataclasses.replace(seg, p1=np.concatenate([seg.p1[:-1], seg.p0[-1:]]))
    pts = np.array([[0, 0, -0.1], [0, 0.1, 0.01], [1e6, -1e6, 1e6], [0, 0, 0], [0.2, 0.2, -5]])
    ok = np.array([True, True, True, True, False])
    for travel in ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (0.2, -0.3, 0.9)):
        vol = volume_trans(seg, [travel, (0.0, -1.0, 0.0)], pts, [0, 1, 2, 3, 0], 8, ok)
        assert np.isfinite(vol).all() and (vol >= 0).all() and (vol <= 1).all()
        assert (vol[4] == 0).all()
    # a light along the hairs: their caps still cast a shadow (a ray along a strand hits it);
    # the loop's second pair of lights, so its compiled maps
    along = volume_trans(seg, [(1.0, 0.0, 0.0), (0.0, -1.0, 0.0)], [[2.0, 0.0, 0.0]], [11],
                         8)[0, 0]
    assert along < 0.99


# --- the renderer ---------------------------------------------------------------------------



@functools.cache
def scene():
    return driver.prepare(cfg())


def test_volume_render_runs_and_stays_close_to_ray_shadows():
    """End to end on a tiny procedural scene: finite, no shadow rays, the same alpha (shadows
    do not change coverage), and an RMS to the ray-shadow image below 3% of [0, 1] (measured
    ~1.8%) while not identical (the estimate does differ)."""
    rays = driver.render(cfg(), scene())
    cached = len(builds._BUILDS)
    vol = driver.render(cfg(shadows="volume", shadow_grid=32), scene())
    again = driver.render(cfg(shadows="volume", shadow_grid=32), scene())
    assert len(builds._BUILDS) <= cached + 1 and again.shadows["compile"] < 1.0
    np.testing.assert_array_equal(vol.image, again.image)
    img = vol.image
    assert np.isfinite(img).all() and (img >= 0).all()
    assert vol.counters["shadow_rays"] == 0 < rays.counters["shadow_rays"]
    assert vol.shadows["bytes"] > 32 * 32 * 33 * 4
    np.testing.assert_array_equal(vol.alpha, rays.alpha)
    a, b = (np.clip(x.image, 0, 1) for x in (rays, vol))
    rms = np.sqrt(np.mean((a - b) ** 2))
    assert 1e-4 < rms < 0.03, rms


def test_config_fields_and_errors():
    c = cfg(shadows="volume")
    assert c.render.shadows == "volume" and c.render.shadow_grid == 128
    with pytest.raises(ConfigError, match=r'render\.shadows = "bogus": must be one of "rays", '
                                          r'"volume", "avsm"$'):
        cfg(shadows="bogus")
    with pytest.raises(ConfigError, match=r"render\.shadow_grid = 2: must be an integer"):
        cfg(shadow_grid=2)


@pytest.mark.parametrize("shadows", ["volume", "avsm"])
def test_light_space_shadow_maps_need_directional_lights(shadows):
    # both maps are orthographic light-space grids: a point light is one config error line
    raw = json.loads(json.dumps(BASE))
    raw["render"]["shadows"] = shadows
    raw["lights"] = [{"direction": [0, 0, -1]}, {"kind": "point", "position": [0, 0, 9]}]
    with pytest.raises(ConfigError, match=r'lights\.1\.kind = "point": render\.shadows = '
                                          rf'"{shadows}" needs directional lights') as e:
        config_from_dict(raw)
    assert "\n" not in str(e.value)
