"""Light transmittance: how much of each light reaches a shading point, from one of four
sources behind one protocol (``hairjax.shadows.source``).

=========  ==========================================================  ===================
kind       what answers a shading point                                lights
=========  ==========================================================  ===================
``bvh``    a shadow ray walking the scene's BVH (the paper's)          any
``grid``   a shadow ray testing the segments its light-grid texel      directional
           lists (the same hits as ``bvh``)
``volume`` a volumetric shadow map: optical depth splatted to a grid   directional
``avsm``   an adaptive volumetric shadow map: a compressed             directional
           transmittance curve per light texel
=========  ==========================================================  ===================

A config names its source through ``render.shadows`` and ``render.shadow_rays``;
``hairjax.config.Config.shadow_source`` is the one rule that turns the two into a kind (and
the config check rejects a point light with a directional-only kind). ``prepare(kind, ...)``
builds the source once per render; the renderer's transmittance stage calls its
``transmit``. The three light-space sources lay their grids on one frame type
(``frame.LightFrame``).
"""

from __future__ import annotations

from hairjax.shadows.avsm import ShadowMaps
from hairjax.shadows.avsm_build import prepare_maps
from hairjax.shadows.frame import LightFrame, light_frames
from hairjax.shadows.grid import LightGrid, prepare_grid
from hairjax.shadows.rays import BvhRays
from hairjax.shadows.source import COUNTS, Source, SourceInfo, TransmitOptions
from hairjax.shadows.volume import ShadowVolumes, prepare_volumes

__all__ = [
    "COUNTS",
    "KINDS",
    "BvhRays",
    "LightFrame",
    "LightGrid",
    "ShadowMaps",
    "ShadowVolumes",
    "Source",
    "SourceInfo",
    "TransmitOptions",
    "light_frames",
    "options",
    "prepare",
    "prepare_grid",
    "prepare_maps",
    "prepare_volumes",
]

KINDS = ("bvh", "grid", "volume", "avsm")


def prepare(kind: str, tree, prims, lights, render) -> tuple[Source, SourceInfo]:
    """(source, SourceInfo) of ``kind`` for one render: ``tree`` the scene's BVH (the ``bvh``
    source walks it; the others build their own), ``render`` its ``RenderConfig``, whose keys
    set each source's resolution and memory budget (this is the one place that reads them)."""
    if kind == "bvh":
        return BvhRays(tree), SourceInfo("bvh")
    if kind == "grid":
        return prepare_grid(prims, lights, render.light_grid, render.memory_budget_mb)
    if kind == "volume":
        return prepare_volumes(prims, lights, render.shadow_grid)
    if kind == "avsm":
        return prepare_maps(prims, lights, render.avsm_resolution, render.avsm_nodes)
    raise ValueError(f"shadows.prepare: unknown kind {kind!r} (one of {', '.join(KINDS)})")


def options(kind: str, render) -> TransmitOptions:
    """The transmittance pass's options for a ``kind`` source: what it reads of ``render``.
    A shadow map casts no rays, so the rays' threshold and lane pool stay at their defaults
    there: a setting a pass never reads must not key its compiled code (``renderer.compiled``)."""
    opts = TransmitOptions.of(render)
    if kind in ("bvh", "grid"):
        return opts
    return TransmitOptions(min_weight=opts.min_weight, per_fragment=opts.per_fragment)
