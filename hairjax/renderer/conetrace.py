"""The cone tracer (paper section 2, Algorithm 1): one cone per pixel or sub-pixel.

Each of the rate x rate sub-pixel cones (``camera.sample_cones``, not jittered: the cone covers the
whole sub-pixel) walks the BVH with ``traverse.cone.cone_kernel``; the k nearest fragments carry
their coverage f and up to Q stored shading points, and every fragment enters the AT structure
with tau = (1 - f) + f * transparency. The pass returns ``Fragments`` as
``raytrace.ray_trace_pass`` does, so the shared transmittance and shading passes consume them
unchanged: ``frag_weight`` = f * (1 - transparency), Q = ``render.shading_points`` points per
fragment.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from hairjax.camera import sample_cones
from hairjax.renderer.fragments import Capacities, Fragments
from hairjax.renderer.mask import mask_visibility
from hairjax.traverse.closest import HIT_BUFFER
from hairjax.traverse.cone import NODES_PER_STEP, cone_kernel, fragment_points
from hairjax.traverse.pool import run_leading


@functools.partial(
    jax.jit,
    static_argnames=("k", "at_nodes", "cutoff", "factor", "coverage", "coverage_rule", "q",
                     "lanes", "refill_every", "plain", "nodes_per_step", "hit_buffer", "points",
                     "composite"),
)
def cone_trace_pass(tree, prims, cam, px, py, sub, rate, seed, *, k, at_nodes, cutoff, factor,
                    coverage, coverage_rule, q, lanes, refill_every, plain=False,
                    nodes_per_step=NODES_PER_STEP, hit_buffer=HIT_BUFFER, points="spiral",
                    composite="at"):
    """Fragments of the sub-pixel cone samples ``px, py, sub`` [S] of a rate x rate grid
    (``camera.sample_cones``; ``rate`` an input, padding ``px < 0`` as in
    ``raytrace.ray_trace_pass``).

    ``seed`` is unused (cones are not jittered) and kept for the ray pass's call signature;
    ``nodes_per_step``, ``hit_buffer``: see ``cone_kernel`` (speed knobs only). ``points``:
    ``cone_points``; ``composite`` "mask" fills ``frag_vis`` [S, K] (``mask_visibility``), which
    the shading pass then uses in place of AT's visibility.
    Returns the samples' ``Fragments`` (``dirs`` the cone axes), with ``frag_coverage`` [S, K]
    (f, 0 empty).
    """
    del seed
    origin, axes, tan_half = sample_cones(cam, jnp.maximum(px, 0), py, sub, rate)
    num = axes.shape[0]
    origins = jnp.broadcast_to(origin[None, :], (num, 3))
    kernel = cone_kernel(tree, prims, origins, axes, tan_half, k=k, at_nodes=at_nodes,
                         cutoff=cutoff, factor=factor, coverage=coverage,
                         coverage_rule=coverage_rule, q=q, nodes_per_step=nodes_per_step,
                         hit_buffer=hit_buffer, points=points)
    res = run_leading(kernel, px >= 0, plain=plain, lanes=lanes, refill_every=refill_every)
    ok = res.frag_prim >= 0
    prim = jnp.maximum(res.frag_prim, 0)
    points, point_ok = fragment_points(prims, origins, axes, tan_half, res.frag_t,
                                       res.frag_prim, coverage=coverage,
                                       coverage_rule=coverage_rule, q=q, points=points)
    tau = jax.vmap(jax.vmap(prims.tau))(prim)
    f = jnp.where(ok, res.frag_f, 0.0)
    if composite not in ("at", "mask"):
        raise ValueError(f"composite must be 'at' or 'mask', not {composite!r}")
    vis = None
    if composite == "mask":
        vis = mask_visibility(prims, origins, axes, tan_half, res.frag_prim, f)
    return Fragments(
        dirs=axes,
        frag_t=res.frag_t,
        frag_prim=res.frag_prim,
        frag_weight=f * (1.0 - tau),
        at=res.at,
        points=points,
        point_ok=point_ok,
        tests=res.tests,
        overflow=res.overflow,
        culled_full=res.culled_full,
        frag_coverage=f,
        frag_vis=vis,
    )


def cone_trace_fn(cfg, plain: bool = False):
    """``cone_trace_pass`` with the config's constants bound:
    fn(tree, prims, cam, px, py, sub, rate, seed)."""
    r, cap = cfg.render, Capacities.of(cfg)
    return functools.partial(
        cone_trace_pass, k=cap.fragments, at_nodes=cap.at_nodes, cutoff=r.cutoff,
        factor=r.cutoff_factor, coverage=r.coverage, coverage_rule=r.coverage_rule,
        q=r.shading_points, lanes=cap.lanes, refill_every=cap.refill_every, plain=plain,
        points=r.cone_points, composite=r.composite,
    )
