"""The stochastic ray-traced reference: NxN jittered rays per pixel, closest-k fragments."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from hairjax.camera import sample_rays
from hairjax.renderer.fragments import Fragments
from hairjax.traverse.closest import HIT_BUFFER, VISITS_PER_STEP, closest_kernel
from hairjax.traverse.pool import run_leading


@functools.partial(
    jax.jit,
    static_argnames=("k", "at_nodes", "cutoff", "factor", "lanes", "refill_every", "plain",
                     "hit_buffer", "opaque_cut", "visits_per_step"),
)
def ray_trace_pass(tree, prims, cam, px, py, sub, rate, seed, *, k, at_nodes, cutoff, factor,
                   lanes, refill_every, plain=False, hit_buffer=HIT_BUFFER, opaque_cut=True,
                   visits_per_step=VISITS_PER_STEP):
    """Fragments of the jittered ray samples ``px, py, sub`` [S] (``camera.sample_rays``).

    ``rate`` is an input, not code: one compiled pass serves every rate at the same S. Samples
    with ``px < 0`` are padding, after the real ones (``tiles.tile_samples``): never traced,
    their rows are those of a ray that hit nothing. ``hit_buffer``, ``opaque_cut``,
    ``visits_per_step``: see ``closest_kernel`` (speed knobs that leave the image as it is; 0,
    False and 1 are the references the tests compare them with).

    Returns the samples' ``Fragments`` (Q = 1: each fragment's point is its hit).
    """
    origin, dirs = sample_rays(cam, jnp.maximum(px, 0), py, sub, rate, seed=seed)
    num = dirs.shape[0]
    origins = jnp.broadcast_to(origin[None, :], (num, 3))
    kernel = closest_kernel(tree, prims, origins, dirs, k=k, at_nodes=at_nodes, cutoff=cutoff,
                            factor=factor, hit_buffer=hit_buffer, opaque_cut=opaque_cut,
                            visits_per_step=visits_per_step)
    res = run_leading(kernel, px >= 0, plain=plain, lanes=lanes, refill_every=refill_every)
    ok = res.frag_prim >= 0
    prim = jnp.maximum(res.frag_prim, 0)
    t = jnp.where(ok, res.frag_t, 0.0)
    # Empty slots get the camera position, not FAR * d: no huge numbers reach the shading maths.
    points = origins[:, None, :] + t[:, :, None] * dirs[:, None, :]
    tau = jax.vmap(jax.vmap(prims.tau))(prim)
    weight = jnp.where(ok, 1.0 - tau, 0.0)
    return Fragments(
        dirs=dirs,
        frag_t=res.frag_t,
        frag_prim=res.frag_prim,
        frag_weight=weight,
        at=res.at,
        points=points[:, :, None, :],
        point_ok=ok[:, :, None],
        tests=res.tests,
        overflow=res.overflow,
        culled_full=res.culled_full,
    )
