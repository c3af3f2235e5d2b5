"""Kajiya-Kay shading of one point on the gradient path: ``renderer.shade.shade_point``'s model
(its docstring derives it), dtype-generic and with finite gradients everywhere.

The forward's copy casts to float32 (its images' bits), and its gradient is NaN where the
tangent is parallel to a light or to the view: sin = sqrt(1 - cos^2) at 0, whose derivative
is inf, times the clip's 0. Here each sqrt takes a safe argument in the branch a ``where`` does
not take. (jnp.power needs no such care: its derivatives at a zero base are 0.)
tests/test_grad.py checks the images agree with the render.
"""

from __future__ import annotations

import jax.numpy as jnp

from hairjax.diff.coverage import safe_normalize3, safe_sqrt
from hairjax.geometry.cylinder import dot3

# as renderer.shade.MIN_LIGHT_DIST: a point light on a hair stays finite
MIN_LIGHT_DIST = 1e-6


def towards_lights(is_point, vec, radiance, p):
    """Unit directions towards each light ``[NL, 3]`` and the light arriving at ``p`` (a
    3-tuple) ``[NL, 3]``, over pi (``renderer.passes``'s scale, shared with the peer renderer).

    ``is_point`` [NL] bool, ``vec`` [NL, 3] (position, or the direction a directional light
    travels), ``radiance`` [NL, 3] colour x intensity.
    """
    rel = tuple(vec[:, i] - p[i] for i in range(3))
    src = tuple(jnp.where(is_point, rel[i], -vec[:, i]) for i in range(3))
    towards, _, _ = safe_normalize3(src)
    _, dist, _ = safe_normalize3(rel)
    dist = jnp.maximum(dist, MIN_LIGHT_DIST)
    scale = jnp.where(is_point, 1.0 / (dist * dist), 1.0) / jnp.pi
    return jnp.stack(towards, axis=-1), radiance * scale[:, None]


def kajiya_kay(tangent, view_dir, base, light_dirs, light_in, shadow, ambient, diffuse,
               specular, shininess):
    """Colour ``[3]`` of one point: ``tangent`` and ``view_dir`` (towards the viewer) 3-tuples
    of any length, ``base`` [3], ``light_dirs`` [NL, 3] unit, ``light_in`` [NL, 3] arriving
    light, ``shadow`` [NL] transmittance, the four weights scalars."""
    t, _, _ = safe_normalize3(tangent, fallback=(0.0, 0.0, 0.0))
    v, _, _ = safe_normalize3(view_dir, fallback=(0.0, 0.0, 0.0))
    tl = jnp.clip(t[0] * light_dirs[:, 0] + t[1] * light_dirs[:, 1] + t[2] * light_dirs[:, 2],
                  -1.0, 1.0)  # [NL]
    te = jnp.clip(dot3(t, v), -1.0, 1.0)
    sin_tl = safe_sqrt(1.0 - tl * tl)
    sin_te = safe_sqrt(1.0 - te * te)
    cos_cone = jnp.clip(sin_tl * sin_te - tl * te, 0.0, 1.0)
    spec = jnp.power(cos_cone, shininess)
    per_light = base[None, :] * (diffuse * sin_tl)[:, None] + (specular * spec)[:, None]
    lit = jnp.sum((shadow[:, None] * light_in) * per_light, axis=0)
    return base * ambient + lit
