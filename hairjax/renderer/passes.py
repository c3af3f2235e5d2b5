"""The shading pass, shared by the ray tracer and the cone tracer.

Both renderers hand over, per sample (a ray or a cone), a list of up to K fragments: the segment
hit, a weight (coverage x (1 - transparency)), the adaptive-transparency state, and Q shading
points per fragment (Q = 1 for a ray, 3-4 stored points for a cone). Their light transmittance
comes from a ``hairjax.shadows`` source (the transmittance stage, ``stages.transmit``); then

* shading: Phong with the hair tangent at each point, averaged over the fragment's points, then
  composited with the visibility the AT structure gives at the fragment's depth (or, for the
  cone's composite "mask", the coverage mask's, ``render.mask``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hairjax.fragments import at as atmod
from hairjax.fragments import sparse
from hairjax.geometry.lights import light_of
from hairjax.renderer import shade as shademod
from hairjax.traverse.closest import FAR


def _towards(lights, p):
    """Unit directions towards each light [NL, 3], the shadow rays' extents [NL] (a directional
    light's inf becomes the finite FAR) and the light arriving at p [NL, 3]."""
    p = (p[0], p[1], p[2])

    def one(j):
        light = light_of(lights, j)
        towards, tmax = shademod.light_direction(light, p)
        # Irradiance / pi: a white Lambertian surface under irradiance E has radiance E / pi,
        # which keeps our light intensities on the same scale as the peer renderer's
        # (docs/peer.md).
        arriving = jnp.stack(shademod.light_irradiance(light, p)) / jnp.pi
        return jnp.stack(towards), jnp.minimum(tmax, FAR), arriving

    return jax.vmap(one)(jnp.arange(lights.count))


def shading_pass(prims, lights, shading, view_dirs, frag_prim, frag_weight, frag_t, at_state,
                 points, point_ok, trans, background, frag_vis=None):
    """Sample colours [S, 3] and alphas [S] from fragments and their points' transmittance.

    ``view_dirs`` [S, 3] unit sample directions (towards the scene), ``frag_weight`` [S, K]
    coverage x (1 - transparency) (0 for empty slots), ``shading`` a ShadingConfig.
    ``frag_vis`` [S, K] (composite "mask"), if given, replaces the AT visibility of each
    fragment, and the weights are scaled to sum to AT's alpha (``shade.composite``).
    """
    hair_color = shading.hair_color

    def point_color(p, prim, tr, view):
        base = prims.color(prim) if hair_color is None else jnp.asarray(hair_color, jnp.float32)
        towards, _, radiance = _towards(lights, p)
        rgb = shademod.shade_point(
            p, prims.tangent(prim), tuple(-view), tuple(base), tuple(towards.T),
            tuple(radiance.T), tr, shading.ambient, shading.diffuse, shading.specular,
            shading.shininess,
        )
        return jnp.stack(rgb)

    cols = point_colors(point_color, view_dirs, frag_prim, points, point_ok, trans)

    def fragment_color(cols, ok):  # cols [Q, 3], 0 where not ok
        w = ok.astype(jnp.float32)
        return shademod.ordered_sum(cols * w[:, None], axis=0) / jnp.maximum(
            shademod.ordered_sum(w), 1.0)

    def sample(weight, t, at, cols, ok, mvis):
        cols = jax.vmap(fragment_color)(cols, ok)
        if mvis is None:
            vis = jax.vmap(lambda z: atmod.at_visibility(at, z))(t)
        else:
            vis = mvis
        rgb = shademod.composite(cols, weight, vis, background, atmod.at_total(at),
                                 normalize=mvis is not None)
        return rgb, 1.0 - atmod.at_total(at)

    return jax.vmap(sample)(frag_weight, frag_t, at_state, cols, point_ok, frag_vis)


def point_colors(point_color, view_dirs, frag_prim, points, point_ok, trans):
    """``point_color(p, prim, tr, view)`` [3] of every real shading point: [S, K, Q, 3], 0 where
    ``point_ok`` [S, K, Q] is False (the shading weighs those by 0).

    Only the real points are shaded (``sparse.map_where``): on the default job's cone 2x2 6% of
    the slots are, and shading every slot in place was ~77% of the shading pass
    (``python -m hairjax.bench.profile_passes``).
    """
    s, k, q = point_ok.shape
    ok = point_ok.reshape(-1)
    flat_p, flat_tr = points.reshape(-1, 3), trans.reshape(ok.shape[0], -1)
    prim = jnp.maximum(frag_prim, 0).reshape(-1)

    def shade(i):
        return jax.vmap(point_color)(flat_p[i], prim[i // q], flat_tr[i], view_dirs[i // (k * q)])

    cols = sparse.map_where(ok, shade, jnp.zeros((ok.shape[0], 3), jnp.float32))
    return cols.reshape(s, k, q, 3)
