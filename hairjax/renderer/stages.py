"""The per-tile stages the driver compiles: the trace pass a config selects, with its static
capacities bound, and the transmittance and shading stages that consume its fragments.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from hairjax.config import Config
from hairjax.fragments import at as atmod
from hairjax.fragments.at import ATState
from hairjax.renderer.fragments import Capacities, Fragments
from hairjax.renderer.passes import shading_pass
from hairjax.renderer.raytrace import ray_trace_pass
from hairjax.shadows import TransmitOptions

__all__ = [
    "central_point",
    "fragment_visibility",
    "shade",
    "shadow_points",
    "trace_fn",
    "transmit",
]


def fragment_visibility(at: ATState, frag_t, frag_vis=None):
    """[S, K] visibility in front of each fragment: the coverage mask's (``frag_vis``, composite
    "mask") when given, else the AT curve's at the fragment's depth ``frag_t`` [S, K]."""
    if frag_vis is not None:
        return frag_vis
    return jax.vmap(jax.vmap(atmod.at_visibility, in_axes=(None, 0)))(at, frag_t)


def shadow_points(frags: Fragments, min_weight):
    """Points [S, K, Q] that need shadow rays: real ones whose fragment adds more than
    ``min_weight`` to its pixel (coverage x (1 - transparency) x the visibility in front,
    ``fragment_visibility``).

    Why this is exact at 0: shading multiplies a fragment's colour by exactly that product, so a
    hidden fragment (behind an opaque one, where the visibility is exactly 0) contributes 0
    whatever its transmittance; its shadow rays were pure cost (most of them for opaque hair).
    Above 0 the image changes by at most ``min_weight`` x colour per skipped fragment.
    ``min_weight=None`` keeps every real point (the paper's: the reference in tests).
    """
    if min_weight is None:
        return frags.point_ok
    vis = fragment_visibility(frags.at, frags.frag_t, frags.frag_vis)
    adds = frags.frag_weight * vis  # [S, K]
    return frags.point_ok & (adds > min_weight)[:, :, None]


def central_point(sel):
    """[S, K] index of each fragment's most central selected point of its Q (``sel`` [S, K, Q]),
    the lower of two equally central ones; 0 where none is selected."""
    q = sel.shape[-1]
    off = jnp.abs(2 * jnp.arange(q) - (q - 1))  # twice the distance from the middle
    return jnp.argmax(jnp.where(sel, -off[None, None, :], -2 * q), axis=-1)


@functools.partial(jax.jit, static_argnames=("opts",))
def transmit(source, prims, lights, frags: Fragments, *, opts: TransmitOptions):
    """(transmittance [S, K, Q, NL], counts [4]) of the points ``shadow_points`` selects, from
    ``source`` (any ``hairjax.shadows`` source: its ``transmit``). With ``opts.per_fragment``
    only each fragment's ``central_point`` is looked up, and its value stands for all Q: Q
    times fewer rays, on the assumption that points one footprint apart on one segment see
    the same hair toward the light. At 1x1 on the tables' windows they do not, enough to cost
    more error than the rays save time (docs/notes/cone-error-budget.md): off by default."""
    s, k, q, _ = frags.points.shape
    prim = jnp.broadcast_to(jnp.maximum(frags.frag_prim, 0)[:, :, None], (s, k, q))
    sel = shadow_points(frags, opts.min_weight)
    if opts.per_fragment:
        pick = central_point(sel)
        sel = sel & (jnp.arange(q)[None, None, :] == pick[:, :, None])
    trans, counts = source.transmit(prims, lights, frags.points.reshape(-1, 3),
                                    prim.reshape(-1), sel.reshape(-1), opts)
    trans = trans.reshape(s, k, q, -1)
    if opts.per_fragment:
        trans = jnp.broadcast_to(jnp.take_along_axis(trans, pick[:, :, None, None], axis=2),
                                 trans.shape)
    return trans, counts


@functools.partial(jax.jit, static_argnames=("shading",))
def shade(prims, lights, frags: Fragments, trans, background, *, shading):
    """Per-sample colour [S, 3] and alpha [S]: the pixel means are taken on the host
    (``pixel_mean``), so that the pass does not depend on the rate."""
    return shading_pass(prims, lights, shading, frags.dirs, jnp.maximum(
        frags.frag_prim, 0), frags.frag_weight, frags.frag_t, frags.at,
        frags.points, frags.point_ok, trans, background, frags.frag_vis)


def trace_fn(cfg: Config, plain: bool):
    """(trace pass, Q points per fragment): ``render.method``'s pass with the config's static
    ``Capacities`` and cut-off bound; fn(tree, prims, cam, px, py, sub, rate, seed) ->
    ``Fragments``."""
    r, cap = cfg.render, Capacities.of(cfg)
    if r.method == "ray":
        return functools.partial(
            ray_trace_pass, k=cap.fragments, at_nodes=cap.at_nodes, cutoff=r.cutoff,
            factor=r.cutoff_factor, lanes=cap.lanes, refill_every=cap.refill_every, plain=plain,
        ), 1
    from hairjax.renderer.conetrace import cone_trace_fn

    return cone_trace_fn(cfg, plain), r.shading_points
