"""The light-transmittance and shading passes, shared by the ray tracer and the cone tracer.

Both renderers hand over, per sample (a ray or a cone), a list of up to K fragments: the segment
hit, a weight (coverage x (1 - transparency)), the adaptive-transparency state, and Q shading
points per fragment (Q = 1 for a ray, 3-4 stored points for a cone). The passes:

* transmittance: one shadow ray per valid shading point and light, compacted into one queue and
  run through the lane pool (``shadow_rays_kernel``: the BVH walk or the light grid);
* shading: Phong with the hair tangent at each point, averaged over the fragment's points, then
  composited with the visibility the AT structure gives at the fragment's depth (or, for the
  cone's composite "mask", the coverage mask's, ``render.mask``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.fragments import at as atmod
from hairjax.fragments import sparse
from hairjax.renderer import shade as shademod
from hairjax.traverse.anyhit import shadow_kernel_of
from hairjax.traverse.closest import FAR
from hairjax.traverse.light_grid import LightGrid
from hairjax.traverse.light_grid import shadow_kernel_of as grid_kernel_of
from hairjax.traverse.pool import run_pool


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


def _light(lights, j):
    return shademod.Light(lights.is_point[j], tuple(lights.vec[j]), tuple(lights.radiance[j]))


def _towards(lights, p):
    """Unit directions towards each light [NL, 3], the shadow rays' extents [NL] (a directional
    light's inf becomes the finite FAR) and the light arriving at p [NL, 3]."""
    p = (p[0], p[1], p[2])

    def one(j):
        light = _light(lights, j)
        towards, tmax = shademod.light_direction(light, p)
        # Irradiance / pi: a white Lambertian surface under irradiance E has radiance E / pi,
        # which keeps our light intensities on the same scale as the peer renderer's (PEER.md).
        arriving = jnp.stack(shademod.light_irradiance(light, p)) / jnp.pi
        return jnp.stack(towards), jnp.minimum(tmax, FAR), arriving

    return jax.vmap(one)(jnp.arange(lights.count))


def shadow_queue(lights, points, point_prim, point_ok):
    """The shadow rays of shading points [S, K, Q, 3] as a queue: (ray_of(i) -> (origin [3],
    unit dir [3], tmax, skip prim) of entry i, idx [C] the (point, light) slot of each entry,
    num the real entries, C the capacity). Only ``point_ok`` points are queued."""
    s, k, q, _ = points.shape
    nl = lights.count
    flat_p = points.reshape(-1, 3)
    flat_prim = point_prim.reshape(-1)
    mask = jnp.broadcast_to(point_ok[..., None], (s, k, q, nl)).reshape(-1)
    cap = mask.shape[0]
    (idx,) = jnp.nonzero(mask, size=cap, fill_value=0)
    num = jnp.sum(mask.astype(jnp.int32))

    def ray_of(i):  # queue entry i: slot idx[i] = (point, light), made when a lane takes it
        slot = idx[i]
        point, j = slot // nl, slot % nl
        p = flat_p[point]
        towards, tmax = shademod.light_direction(_light(lights, j), (p[0], p[1], p[2]))
        return p, jnp.stack(towards), jnp.minimum(tmax, FAR), flat_prim[point // q]

    return ray_of, idx, num, cap


def shadow_rays_kernel(src, prims, lights, ray_of, idx, *, threshold, leaf_box=True):
    """The lane-pool kernel of the queue ``shadow_queue`` made (``ray_of``, ``idx``): the BVH's
    any-hit walk (``leaf_box``: its leaf gate, ``anyhit.shadow_query``), or the walk of a
    ``LightGrid``'s texel lists, whose queue entry i goes to light idx[i] % NL."""
    if isinstance(src, LightGrid):
        return grid_kernel_of(src, prims, ray_of, lambda i: idx[i] % lights.count,
                              threshold=threshold)
    return shadow_kernel_of(src, prims, ray_of, threshold=threshold, leaf_box=leaf_box)


def transmittance_pass(tree, prims, lights, points, point_prim, point_ok, *, threshold, lanes,
                       refill_every):
    """Shadow transmittance [S, K, Q, NL] for shading points [S, K, Q, 3], and the counts
    [3] (node box tests, primitive tests, shadow rays cast). ``tree``: the BVH the shadow rays
    walk, or a ``LightGrid`` (``hairjax.traverse.light_grid``, directional lights only) whose
    texels list their cylinders.

    ``point_prim`` [S, K] is the segment each fragment lies on (excluded from its own shadow
    rays), ``point_ok`` [S, K, Q] marks real points. Invalid points get transmittance 0 and
    cost nothing: the queue holds only the valid ones.
    """
    s, k, q, _ = points.shape
    nl = lights.count
    ray_of, idx, num, cap = shadow_queue(lights, points, point_prim, point_ok)
    kernel = shadow_rays_kernel(tree, prims, lights, ray_of, idx, threshold=threshold)
    res, _ = run_pool(kernel, num, cap, lanes=lanes, refill_every=refill_every)
    live = jnp.arange(cap) < num
    trans = jnp.zeros((cap,), jnp.float32).at[jnp.where(live, idx, cap)].set(
        res["trans"], mode="drop"
    )
    tests = jnp.sum(jnp.where(live[:, None], res["tests"], 0), axis=0)
    return trans.reshape(s, k, q, nl), jnp.concatenate([tests, num[None]])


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
