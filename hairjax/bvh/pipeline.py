"""The whole BVH build, in one place: the tree passes (``build.build``), the hybrid's OBB leaves
and the traversal layout of each variant, each pass run through a clock.

The renderer (``hairjax.renderer.prepare``), ``hairjax bvh`` and the BVH benchmark
(``hairjax.bvh.timed``) all build through ``build_variants``; timing is a ``PassClock`` handed
to it, not a second copy of the pipeline. This module sits above ``layout`` and ``hybrid``;
the core builder imports neither.
"""

from __future__ import annotations

import dataclasses
import time

import jax

from hairjax.bvh import hybrid, layout, treelets
from hairjax.bvh.build import Bvh, build, run_pass
from hairjax.errors import StatusError

VARIANTS = ("aabb", "hybrid")


class PassClock:
    """A pass runner (``build.run_pass``'s signature) that times each pass to its end
    (``jax.block_until_ready``) and keeps its output: ``seconds`` and ``outputs`` by name."""

    def __init__(self):
        self.seconds: dict = {}
        self.outputs: dict = {}

    def __call__(self, name, fn, *args, **kw):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args, **kw))
        self.seconds[name] = time.perf_counter() - t0
        self.outputs[name] = out
        return out


@dataclasses.dataclass(frozen=True)
class Built:
    """One build: the tree, the hybrid's OBB leaf data (or None) and one layout per variant."""

    bvh: Bvh
    obb: object | None  # hairjax.bvh.hybrid.ObbLeaves, when "hybrid" is among the variants
    threaded: dict  # variant -> hairjax.bvh.layout.Threaded


def build_variants(lo, hi, centroids, *, variants=("aabb",), segments=None, bits=63, rounds=3,
                   gamma=treelets.TREELET_LEAVES, obb_factor=15.0, obb_storage="derived",
                   eye=None, run=run_pass) -> Built:
    """The tree over boxes ``lo, hi`` and ``centroids`` [n, 3], then per variant of ``variants``
    ("aabb", "hybrid") its threaded layout; the hybrid's OBB leaves (stored as ``obb_storage``)
    need ``segments = (p0, p1, radius)`` in primitive order (a "derived" layout references
    those very arrays: pass the render's). ``eye``: each node's children near-first for a
    camera there (``layout.near_first``). Passes run through ``run`` (``PassClock`` times
    them); the layout pass is named ``layout:<variant>``."""
    variants = tuple(dict.fromkeys(variants))
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants:
        raise StatusError(f"bvh: variants must be 'aabb' and/or 'hybrid', got {variants!r}")
    if "hybrid" in variants and segments is None:
        raise StatusError("bvh: a hybrid build needs the segments (prims = (p0, p1, radius))")
    bvh = build(lo, hi, centroids, bits=bits, rounds=rounds, gamma=gamma, run=run)
    obb = None
    if "hybrid" in variants:
        obb = run("obb", hybrid.hybrid_leaves, bvh.perm, *segments, factor=obb_factor,
                  storage=obb_storage)
    threaded = {v: run(f"layout:{v}", layout.thread, bvh, obb if v == "hybrid" else None, eye)
                for v in variants}
    return Built(bvh, obb, threaded)
