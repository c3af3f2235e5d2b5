"""Hair shading of one point (Kajiya-Kay's Phong for fibres), lights, and the pixel composite.

Conventions: see ``hairjax.geometry.aabb``: 3-vectors are 3-tuples of jnp float32 scalars; a
per-light quantity is a tuple of ``[L]`` arrays (one per component), so the light loop is plain
elementwise arithmetic; colours come back as an ``(r, g, b)`` tuple (``jnp.stack(rgb, -1)``
makes the ``[3]`` array ``composite`` takes). Nothing returns NaN for finite inputs.

A fibre has no normal, only a tangent T, so Phong's cosines are replaced by Kajiya and Kay's
(1989): with L towards the light and E towards the viewer (Phong's V; minus the viewing ray),

* diffuse  = sin(T, L) = sqrt(1 - (T.L)^2) (the cosine to the normal in the plane of T and L);
* specular = max(0, sin(T, L) sin(T, E) - (T.L)(T.E))^shininess: the cosine of the angle
  between E and the nearest direction of the mirror cone around T (mirror directions R keep the
  incoming ray's tangent component, R.T = -L.T). It peaks at T.E = -T.L, as Scheuermann's
  half-vector form sin(T, H)^p does. It is the often-quoted (T.L)(T.V) + sin sin with V the
  viewing ray's direction (V = -E); written with E in place of V it would peak at the
  retro-reflection cone T.E = T.L instead.

colour = base * ambient + sum over lights of shadow * radiance * (base * kd * diffuse +
ks * specular): the highlight is white, as in Phong. A zero tangent (a degenerate segment)
gives T.L = T.E = 0: full diffuse and a full highlight, finite, never NaN.
"""

from __future__ import annotations

import jax.numpy as jnp

from hairjax.geometry.lights import (  # noqa: F401 (re-exported: shading's light inputs)
    MIN_LIGHT_DIST,
    Light,
    dot3,
    light_direction,
    light_from_config,
    light_irradiance,
    safe_normalize3,
)


def ordered_sum(x, axis=-1, xp=jnp):
    """Sum along ``axis`` in a fixed pairwise order (halving, zero-padded to a power of two).

    ``jnp.sum`` leaves the order to XLA, which picks it from the whole array's shape, so the same
    pixel summed inside tiles of different sizes could differ in the last bit; with this order
    every image is bit-identical whatever the tile size. ``xp=numpy`` sums on the host, in the
    same order and precision.
    """
    x = xp.moveaxis(xp.asarray(x), axis, 0)
    n = x.shape[0]
    size = 1 << max(0, (n - 1).bit_length())
    if size != n:
        x = xp.concatenate([x, xp.zeros((size - n,) + x.shape[1:], x.dtype)])
    while x.shape[0] > 1:
        half = x.shape[0] // 2
        x = x[:half] + x[half:]
    return x[0]


def shade_point(p, tangent, view_dir, base_color, light_dirs, light_radiance, shadow_trans,
                ambient, diffuse, specular, shininess):
    """Kajiya-Kay colour ``(r, g, b)`` of one shading point (module docstring).

    ``p`` is not used (the lights arrive as directions already) and is kept so that every
    per-point routine takes the point first. ``view_dir`` points from ``p`` towards the viewer
    (minus the sample's ray direction); it and ``tangent`` need not be unit;
    ``light_dirs`` are unit ``(lx, ly, lz)`` of ``[L]`` arrays (from :func:`light_direction`),
    ``light_radiance`` ``(r, g, b)`` of ``[L]`` (radiance or :func:`light_irradiance`),
    ``shadow_trans [L]`` the light transmittance from the shadow rays.
    """
    del p
    t, _ = safe_normalize3(tangent)
    v, _ = safe_normalize3(view_dir)
    ld = tuple(jnp.asarray(c, jnp.float32) for c in light_dirs)
    tl = jnp.clip(dot3(t, ld), -1.0, 1.0)  # [L]
    te = jnp.clip(dot3(t, v), -1.0, 1.0)  # scalar
    sin_tl = jnp.sqrt(jnp.maximum(1.0 - tl * tl, 0.0))
    sin_te = jnp.sqrt(jnp.maximum(1.0 - te * te, 0.0))
    cos_cone = jnp.clip(sin_tl * sin_te - tl * te, 0.0, 1.0)
    spec = jnp.power(cos_cone, jnp.asarray(shininess, jnp.float32))
    w = jnp.asarray(shadow_trans, jnp.float32)
    out = []
    for base, rad in zip(base_color, light_radiance, strict=True):
        rad = jnp.asarray(rad, jnp.float32)
        lit = ordered_sum(w * rad * (base * diffuse * sin_tl + specular * spec), axis=-1)
        out.append(jnp.asarray(base, jnp.float32) * ambient + lit)
    return tuple(out)


def composite(colors, alphas, vis, background, total_trans, normalize=False):
    """Pixel colour ``[3]``: sum_f colour_f alpha_f vis_f + background * total_trans.

    ``colors [F, 3]``; ``alphas [F]`` = coverage x (1 - transparency); ``vis [F]`` the
    visibility in front of each fragment; ``total_trans`` the AT's final transmittance.
    ``normalize`` (static): scale the weights alpha_f vis_f to sum to 1 - total_trans. Why, for
    the coverage mask's visibilities: they say who hides whom among the kept fragments, while
    the total is the exact product over all fragments (those beyond the list too); scaling hands
    the weight of the unlisted ones to the listed in proportion, so colour and alpha agree.
    """
    colors = jnp.asarray(colors, jnp.float32)
    weight = jnp.asarray(alphas, jnp.float32) * jnp.asarray(vis, jnp.float32)
    if normalize:
        total = ordered_sum(weight)
        want = 1.0 - jnp.asarray(total_trans, jnp.float32)
        weight = jnp.where(total > 0, weight * (want / jnp.where(total > 0, total, 1.0)), weight)
    weight = weight[:, None]
    return (ordered_sum(colors * weight, axis=0)
            + jnp.asarray(background, jnp.float32) * jnp.asarray(total_trans, jnp.float32))
