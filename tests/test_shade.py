"""hairjax.renderer.shade: Kajiya-Kay closed forms, lights, degenerate inputs, the composite."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hairjax.config import LightConfig
from hairjax.renderer.shade import (
    Light,
    composite,
    light_direction,
    light_from_config,
    light_irradiance,
    safe_normalize3,
    shade_point,
)

P0 = (jnp.float32(0.0),) * 3
KA, KD, KS, SH = 0.05, 0.8, 0.3, 40.0


def _vec(v):
    return tuple(jnp.float32(c) for c in v)


def _lights(dirs, rad=((1.0, 1.0), (1.0, 1.0), (1.0, 1.0))):
    d = np.asarray(dirs, np.float32)  # [L, 3]
    return (tuple(jnp.asarray(d[:, i]) for i in range(3)),
            tuple(jnp.asarray(np.asarray(r, np.float32)) for r in rad))


@jax.jit
def _shade(tangent, view, base, ldirs, lrad, shadow):
    return jnp.stack(shade_point(P0, tangent, view, base, ldirs, lrad, shadow, KA, KD, KS, SH))


def _one_light(t, v, l, shadow=1.0, base=(1.0, 1.0, 1.0)):
    ldirs, lrad = _lights([l], rad=((1.0,), (1.0,), (1.0,)))
    return np.asarray(_shade(_vec(t), _vec(v), _vec(base), ldirs, lrad,
                             jnp.asarray([shadow], jnp.float32)))


def test_diffuse_closed_form():
    base = (0.5, 0.25, 1.0)
    # tangent perpendicular to the light: full diffuse; view along the tangent: no highlight
    got = _one_light((1, 0, 0), (1, 0, 0), (0, 0, 1), base=base)
    np.testing.assert_allclose(got, np.asarray(base) * (KA + KD), rtol=1e-6)
    # tangent parallel to the light: no diffuse (and sin(T, L) = 0 kills the highlight too)
    got = _one_light((0, 0, 2), (0, 1, 0), (0, 0, 1), base=base)
    np.testing.assert_allclose(got, np.asarray(base) * KA, rtol=1e-6)
    # 30 degrees between tangent and light: diffuse = sin 30 = 0.5
    a = math.radians(30)
    got = _one_light((1, 0, 0), (1, 0, 0), (math.cos(a), math.sin(a), 0), base=base)
    np.testing.assert_allclose(got, np.asarray(base) * (KA + KD * 0.5), rtol=1e-5)


def test_specular_closed_form():
    a = math.radians(50)
    l = (math.cos(a), math.sin(a), 0.0)
    # the mirror cone: T.E = -T.L. Eye at the mirror direction -> specular 1
    e = (-math.cos(a), 0.0, math.sin(a))
    got = _one_light((1, 0, 0), e, l, base=(0, 0, 0))
    np.testing.assert_allclose(got, [KS] * 3, rtol=1e-5)
    # off the cone by 10 degrees: cos(10 deg)^shininess
    b = a + math.radians(10)
    e = (-math.cos(b), math.sin(b), 0.0)
    got = _one_light((1, 0, 0), e, l, base=(0, 0, 0))
    np.testing.assert_allclose(got, [KS * math.cos(math.radians(10)) ** SH] * 3, rtol=1e-4)
    # the retro-reflection direction (eye at the light) is not a highlight
    got = _one_light((1, 0, 0), l, l, base=(0, 0, 0))
    assert np.all(got < 1e-3 * KS)


def test_shadow_and_two_lights():
    t, v = _vec((1, 0, 0)), _vec((0.3, 0.2, 0.9))
    ldirs, lrad = _lights([(0, 0, 1), (0, 1, 0)], rad=((2.0, 1.0), (1.0, 1.0), (0.5, 3.0)))
    base = _vec((0.4, 0.5, 0.6))
    ambient_only = np.asarray(base) * KA
    got = np.asarray(_shade(t, v, base, ldirs, lrad, jnp.zeros(2, jnp.float32)))
    np.testing.assert_allclose(got, ambient_only, rtol=1e-6)
    c0 = np.asarray(_shade(t, v, base, ldirs, lrad, jnp.asarray([1.0, 0.0], jnp.float32)))
    c1 = np.asarray(_shade(t, v, base, ldirs, lrad, jnp.asarray([0.0, 0.5], jnp.float32)))
    both = np.asarray(_shade(t, v, base, ldirs, lrad, jnp.asarray([1.0, 0.5], jnp.float32)))
    np.testing.assert_allclose(both, c0 + c1 - ambient_only, rtol=1e-5)  # linear in each light


@pytest.mark.parametrize("tangent", [(0, 0, 0), (1e-30, 0, 0), (1e30, 1e30, 0), (0, 0, -1e-45)])
@pytest.mark.parametrize("view", [(0, 0, 0), (0, 1, 0), (1e38, 1e38, 1e38)])
def test_degenerate_vectors_finite(tangent, view):
    ldirs, lrad = _lights([(0, 0, 0), (0, 0, 1)])
    got = np.asarray(_shade(_vec(tangent), _vec(view), _vec((0.5, 0.5, 0.5)), ldirs, lrad,
                            jnp.ones(2, jnp.float32)))
    assert np.all(np.isfinite(got)) and np.all(got >= 0)


def test_safe_normalize():
    for v, n in [((3.0, 4.0, 0.0), 5.0), ((1e-30, 0.0, 0.0), 1e-30), ((1e38, 1e38, 0), 1.4142e38)]:
        u, length = safe_normalize3(_vec(v))
        np.testing.assert_allclose(float(length), n, rtol=1e-3)
        np.testing.assert_allclose(float(u[0] ** 2 + u[1] ** 2 + u[2] ** 2), 1.0, rtol=1e-6)
    u, length = safe_normalize3(_vec((0.0, 0.0, 0.0)), fallback=(0.0, 0.0, 1.0))
    assert [float(c) for c in u] == [0.0, 0.0, 1.0] and float(length) == 0.0


def test_lights():
    d = light_from_config(LightConfig(direction=(0.0, 0.0, -2.0), intensity=3.0,
                                      color=(1.0, 0.5, 0.0)))
    towards, tmax = light_direction(d, _vec((5.0, 6.0, 7.0)))
    np.testing.assert_allclose([float(c) for c in towards], [0, 0, 1], atol=1e-7)
    assert float(tmax) == math.inf
    np.testing.assert_allclose([float(c) for c in light_irradiance(d, P0)], [3.0, 1.5, 0.0])
    pt = light_from_config(LightConfig(kind="point", position=(0.0, 3.0, 4.0), intensity=2.0))
    towards, tmax = light_direction(pt, P0)
    np.testing.assert_allclose([float(c) for c in towards], [0, 0.6, 0.8], rtol=1e-6)
    np.testing.assert_allclose(float(tmax), 5.0, rtol=1e-6)
    np.testing.assert_allclose([float(c) for c in light_irradiance(pt, P0)], [2 / 25] * 3,
                               rtol=1e-6)
    # a point light exactly at p: a zero-length shadow ray, finite light
    at = _vec((0.0, 3.0, 4.0))
    towards, tmax = light_direction(pt, at)
    assert [float(c) for c in towards] == [0.0, 0.0, 1.0] and float(tmax) == 0.0
    assert all(math.isfinite(float(c)) for c in light_irradiance(pt, at))
    # vmapped over a stacked pair of lights, under jit
    both = Light(jnp.asarray([False, True]), tuple(jnp.asarray([a, b]) for a, b in
                                                   zip(d.vec, pt.vec, strict=True)),
                 tuple(jnp.asarray([a, b]) for a, b in zip(d.radiance, pt.radiance, strict=True)))
    tw, tm = jax.jit(jax.vmap(light_direction, in_axes=(0, None)))(both, P0)
    np.testing.assert_allclose(np.stack([np.asarray(c) for c in tw], -1),
                               [[0, 0, 1], [0, 0.6, 0.8]], rtol=1e-6, atol=1e-7)
    assert float(tm[0]) == math.inf and float(tm[1]) == pytest.approx(5.0)


def test_composite_by_hand():
    colors = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.2, 0.4, 0.6]], np.float32)
    alphas = np.array([0.5, 0.8, 0.0], np.float32)
    vis = np.array([1.0, 0.5, 0.4], np.float32)
    bg = np.array([0.1, 0.2, 0.3], np.float32)
    got = np.asarray(jax.jit(composite)(colors, alphas, vis, bg, jnp.float32(0.25)))
    want = [1.0 * 0.5 + 0.1 * 0.25, 0.8 * 0.5 + 0.2 * 0.25, 0.3 * 0.25]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    batched = jax.vmap(composite)(np.stack([colors] * 2), np.stack([alphas] * 2),
                                  np.stack([vis] * 2), np.stack([bg] * 2), jnp.ones(2))
    np.testing.assert_allclose(np.asarray(batched[1]), np.sum(colors * (alphas * vis)[:, None], 0)
                               + bg, rtol=1e-6)


def test_point_colors_shades_only_real_points_and_does_not_depend_on_the_tile():
    # ``passes.point_colors`` shades the real points in chunks: zero for empty slots, the same
    # colour as shading the slot directly, and the same colour whatever the batch it is in (here
    # slices of the samples: 2 chunks for all of them, 1 for a slice).
    from hairjax.fragments import sparse
    from hairjax.renderer import passes

    rng = np.random.default_rng(0)
    s, k, q = 448, 8, 4
    pts = rng.normal(size=(s, k, q, 3)).astype(np.float32)
    ok = rng.random((s, k, q)) < 0.3
    tr = rng.random((s, k, q, 2)).astype(np.float32)
    view = rng.normal(size=(s, 3)).astype(np.float32)
    prim = rng.integers(0, 5, (s, k)).astype(np.int32)

    def pcol(p, pr, t, v):
        return jnp.stack([p[0] * t[0] + v[1] * p[2], p[1] * v[0] + t[1] * p[0],
                          jnp.sqrt(jnp.abs(p[2])) * v[2] + pr])

    f = jax.jit(lambda *a: passes.point_colors(pcol, *a))
    got = np.asarray(f(view, prim, pts, ok, tr))
    assert ok.sum() > sparse.CHUNK  # more than one chunk
    assert (got[~ok] == 0).all()
    want = np.stack([pts[..., 0] * tr[..., 0] + view[:, None, None, 1] * pts[..., 2],
                     pts[..., 1] * view[:, None, None, 0] + tr[..., 1] * pts[..., 0],
                     np.sqrt(np.abs(pts[..., 2])) * view[:, None, None, 2] + prim[:, :, None]],
                    axis=-1)
    np.testing.assert_allclose(got[ok], want[ok], rtol=1e-6, atol=1e-6)
    for lo, hi in ((0, 64), (64, 320), (384, 448)):
        part = np.asarray(f(view[lo:hi], prim[lo:hi], pts[lo:hi], ok[lo:hi], tr[lo:hi]))
        np.testing.assert_array_equal(part, got[lo:hi])
