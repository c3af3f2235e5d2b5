"""The scene's lights as arrays, and what a point needs of one: the direction towards it, the
shadow ray's extent and the light arriving.

Conventions as ``hairjax.geometry.aabb``: a 3-vector is a 3-tuple of float32 scalars, so the
per-point arithmetic fuses under vmap. Shading (``hairjax.renderer.shade``) and every light
transmittance source (``hairjax.shadows``) share these, so a shadow ray and the shading agree
on where a light is.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# A point light closer than this (scene units) is treated as this far away: the inverse-square
# irradiance stays finite (<= 1e12 x intensity) for a light placed exactly on a hair.
MIN_LIGHT_DIST = 1e-6


def dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def safe_normalize3(v, fallback=(0.0, 0.0, 0.0)):
    """``(unit vector, length)``; ``fallback`` (and length 0) for a zero or non-finite vector.

    Divides by the largest component first, so neither the squares of tiny components
    (underflow to 0) nor of huge ones (overflow to inf) can turn the result into 0/0.
    """
    v = tuple(jnp.asarray(c, jnp.float32) for c in v)
    m = jnp.maximum(jnp.maximum(jnp.abs(v[0]), jnp.abs(v[1])), jnp.abs(v[2]))
    good = (m > 0) & jnp.isfinite(m)
    ms = jnp.where(good, m, 1.0)
    s = tuple(c / ms for c in v)
    n = jnp.sqrt(dot3(s, s))  # in [1, sqrt 3] when good
    n = jnp.where(good, n, 1.0)
    unit = tuple(jnp.where(good, c / n, jnp.float32(f)) for c, f in zip(s, fallback, strict=True))
    return unit, jnp.where(good, ms * n, 0.0)


class Light(NamedTuple):
    """One light as arrays (build with :func:`light_from_config`; vmap or stack over lights)."""

    is_point: jnp.ndarray  # bool scalar
    vec: tuple  # point: position; directional: the direction the light travels (any length)
    radiance: tuple  # (r, g, b): colour x intensity


def light_from_config(cfg) -> Light:
    """A ``hairjax.config.LightConfig`` as a :class:`Light`."""
    point = cfg.kind == "point"
    vec = cfg.position if point else cfg.direction
    return Light(jnp.asarray(point), tuple(jnp.float32(c) for c in vec),
                 tuple(jnp.float32(c * cfg.intensity) for c in cfg.color))


def light_direction(light: Light, p):
    """``(towards, tmax)``: the unit direction from ``p`` towards the light and the shadow ray's
    extent (``inf`` for a directional light, the distance for a point light).

    A point light exactly at ``p`` gives towards = (0, 0, 1) and tmax = 0: a zero-length shadow
    ray, so the point counts as lit.
    """
    rel = tuple(c - q for c, q in zip(light.vec, p, strict=True))
    back = tuple(-c for c in light.vec)
    src = tuple(jnp.where(light.is_point, a, b) for a, b in zip(rel, back, strict=True))
    towards, dist = safe_normalize3(src, fallback=(0.0, 0.0, 1.0))
    return towards, jnp.where(light.is_point, dist, jnp.float32(jnp.inf))


def light_irradiance(light: Light, p):
    """``(r, g, b)`` arriving at ``p``: the radiance of a directional light, intensity / d^2
    (d clamped at ``MIN_LIGHT_DIST``) of a point light."""
    rel = tuple(c - q for c, q in zip(light.vec, p, strict=True))
    _, d = safe_normalize3(rel)
    d = jnp.maximum(d, MIN_LIGHT_DIST)
    scale = jnp.where(light.is_point, 1.0 / (d * d), 1.0)
    return tuple(c * scale for c in light.radiance)


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["is_point", "vec", "radiance"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class Lights:
    is_point: jax.Array  # [NL] bool: point light (vec = position) or directional (vec = travel)
    vec: jax.Array  # [NL, 3] float32
    radiance: jax.Array  # [NL, 3] float32 colour x intensity

    @classmethod
    def from_config(cls, lights) -> Lights:
        is_point = np.array([lc.kind == "point" for lc in lights], bool)
        vec = np.array(
            [lc.position if lc.kind == "point" else lc.direction for lc in lights], np.float32
        )
        rad = np.array([np.asarray(lc.color) * lc.intensity for lc in lights], np.float32)
        return cls(jnp.asarray(is_point), jnp.asarray(vec), jnp.asarray(rad))

    @property
    def count(self) -> int:
        return int(self.vec.shape[0])


def light_of(lights: Lights, j) -> Light:
    """Light ``j`` of ``lights`` (an index, traced or not) as a :class:`Light`."""
    return Light(lights.is_point[j], tuple(lights.vec[j]), tuple(lights.radiance[j]))
