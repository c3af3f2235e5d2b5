"""Scene preparation: a config's hair, camera, lights and BVH, on the device, built once.

A :class:`Scene` is what :func:`hairjax.renderer.driver.render` traces; the experiment runner
builds one per scene and BVH variant and renders every rate and method of it.
"""

from __future__ import annotations

import dataclasses

from hairjax.bvh import layout, treelets
from hairjax.bvh.pipeline import PassClock, build_variants
from hairjax.camera import camera_from_config
from hairjax.config import Config
from hairjax.geometry.lights import Lights
from hairjax.hair import segments_of
from hairjax.scene import load_hair
from hairjax.traverse.prims import Prims

__all__ = ["Scene", "build_tree", "prepare"]


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything a render needs, on the device; built once per config by ``prepare``."""

    prims: Prims
    tree: layout.Threaded
    camera: object
    lights: Lights
    num_strands: int
    bvh: dict  # stats and build seconds


def build_tree(segments, variant: str, rounds: int, obb_factor: float, eye=None,
               obb_storage: str = "derived", prims: Prims | None = None):
    """(Threaded tree, stats dict) for ``variant`` "aabb" or "hybrid"; ``eye`` orders each
    node's children near-first for a camera at that point (``layout.near_first``).

    ``obb_storage`` ("derived" or "matrix", ``hybrid.STORAGES``): a "derived" tree references
    the segment arrays; pass the render's ``prims`` so that it shares their buffers. The
    stats' ``build_seconds`` are the pipeline's per-pass seconds (``bvh.pipeline``)."""
    lo, hi = segments.bounds()
    src = segments if prims is None else prims
    clock = PassClock()
    built = build_variants(lo, hi, segments.centroids(), variants=(variant,),
                           segments=(src.p0, src.p1, src.radius), rounds=rounds,
                           obb_factor=obb_factor, obb_storage=obb_storage, eye=eye, run=clock)
    tree, bvh, obb = built.threaded[variant], built.bvh, built.obb
    nbytes = tree.nbytes()
    stats = {
        "variant": variant,
        "obb_storage": tree.storage,
        "nodes": tree.num_nodes,
        "leaves": bvh.num_prims,
        "obb_leaves": 0 if obb is None else obb.count,
        "bytes": int(sum(nbytes.values())),
        "array_bytes": nbytes,
        "sah": float(treelets.sah_cost(bvh.children, bvh.lo, bvh.hi)),
        "build_seconds": clock.seconds,
    }
    return tree, stats


def prepare(cfg: Config) -> Scene:
    """The device-side scene of ``cfg``: its hair's segments, the camera framed on them, the
    lights, and the BVH variant ``render.bvh`` ordered near-first for that camera."""
    hair = load_hair(cfg.scene)
    segments = segments_of(hair, cfg.scene.radius_factor)
    lo, hi = segments.bounds()
    cam = camera_from_config(cfg.camera, cfg.image.width, cfg.image.height, lo.min(0), hi.max(0))
    prims = Prims.from_segments(segments)
    tree, stats = build_tree(segments, cfg.render.bvh, cfg.render.trbvh_rounds,
                             cfg.render.obb_factor, eye=cam.position,
                             obb_storage=cfg.render.obb_storage, prims=prims)
    return Scene(
        prims=prims,
        tree=tree,
        camera=cam,
        lights=Lights.from_config(cfg.lights),
        num_strands=hair.num_strands,
        bvh=stats,
    )
