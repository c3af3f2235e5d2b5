"""The BVH build split into separately jitted, separately timed passes (``hairjax bvh``,
the BVH benchmark, the renderer's build statistics).

The passes compute what ``hairjax.bvh.build.build`` computes; each ends with
``jax.block_until_ready`` before its clock stops. This module sits above ``layout`` and
``hybrid``, which it times too; the core builder imports neither.
"""

from __future__ import annotations

import dataclasses
import functools
import statistics
import time

import jax
import jax.numpy as jnp

from hairjax.bvh import bounds, hybrid, layout, morton, radix_tree, treelets
from hairjax.bvh.build import Bvh, check_inputs, trbvh
from hairjax.errors import StatusError

__all__ = ["PASSES", "TimedBuild", "build_timed"]

PASSES = ("morton", "sort", "radix_tree", "bounds", "treelets", "obb", "layout")
"""Pass names of ``build_timed``, in order; ``obb`` only for a hybrid build, ``layout`` once per
layout variant (``TimedBuild.variant_seconds`` folds them into one dict per variant)."""


@functools.partial(jax.jit, static_argnames=("bits",))
def _morton_pass(centroids, *, bits=63):
    return (morton.morton30(centroids),) if bits == 30 else morton.morton63(centroids)


@jax.jit
def _sort_pass(keys):
    return morton.sort_codes(keys)


@functools.partial(jax.jit, compiler_options=treelets.SERIAL_CPU)  # 16 vs 24 ms, 150K
def _radix_pass(keys):
    return radix_tree.radix_tree(keys)


@jax.jit
def _bounds_pass(children, parent, ranges, perm, lo, hi):
    node_lo, node_hi = bounds.range_bounds(lo[perm], hi[perm], ranges)
    size = (ranges[:, 1] - ranges[:, 0] + 1).astype(jnp.int32)
    return Bvh(children=children, parent=parent, lo=node_lo, hi=node_hi, size=size, perm=perm)


@dataclasses.dataclass(frozen=True)
class TimedBuild:
    """What ``build_timed`` returns (the arrays of its last run; every run computes the same).

    ``seconds`` is ``{"first": {pass: s}, "steady": {pass: s}}`` ("steady" only when
    ``repeat >= 2``): "first" is the first run in this process, so it includes jit compilation
    of every pass whose shapes were not compiled before; "steady" is the per-pass median over
    runs 2..repeat. Pass keys are ``PASSES`` with the layout pass as ``layout:<variant>``; each
    dict also has ``total``, the sum of its passes (for "steady", of the per-pass medians).
    """

    bvh: Bvh
    obb: object | None  # hairjax.bvh.hybrid.ObbLeaves (hybrid) or None
    threaded: dict  # variant ("aabb" / "hybrid") -> hairjax.bvh.layout.Threaded
    seconds: dict
    sah_lbvh: float
    sah_trbvh: float
    runs: int

    def variant_seconds(self, variant: str) -> dict:
        """Per-pass seconds of one variant's whole build: the shared tree passes, ``obb`` for
        the hybrid, and its own ``layout``; ``total`` is their sum."""
        out = {}
        for phase, times in self.seconds.items():
            d = {}
            for name, s in times.items():
                if name == "total" or (name == "obb" and variant != "hybrid"):
                    continue
                if name.startswith("layout:"):
                    if name != f"layout:{variant}":
                        continue
                    name = "layout"
                d[name] = s
            d["total"] = sum(d.values())
            out[phase] = d
        return out


def build_timed(lo, hi, centroids, *, bits=63, rounds=3, gamma=treelets.TREELET_LEAVES,
                prims=None, obb_factor=15.0, variants=("aabb",), repeat=2, progress=None,
                obb_storage="derived"):
    """``build`` split into separately jitted, separately timed passes.

    Passes: Morton codes, sort, radix tree, bounds, treelets (TRBVH ``rounds``), then per
    variant in ``variants`` (``"aabb"``, ``"hybrid"``): the OBB leaves (hybrid only, stored as
    ``obb_storage``; needs ``prims = (p0, p1, radius)`` in primitive order) and the threaded
    layout. The tree passes run once per repeat and are shared by the variants.
    ``progress(run, repeat)``, if given, is called before each run. The tree equals
    ``build(lo, hi, centroids, bits=..., rounds=...)``.
    """
    variants = tuple(dict.fromkeys(variants))
    bad = [v for v in variants if v not in ("aabb", "hybrid")]
    if bad or not variants:
        raise StatusError(f"bvh: variants must be 'aabb' and/or 'hybrid', got {variants!r}")
    if "hybrid" in variants and prims is None:
        raise StatusError("bvh: a hybrid build needs the segments (prims = (p0, p1, radius))")
    if repeat < 1:
        raise StatusError(f"bvh: repeat = {repeat}: must be at least 1")
    lo, hi, centroids = (jnp.asarray(a, jnp.float32) for a in (lo, hi, centroids))
    check_inputs(lo, hi, centroids)
    if prims is not None:
        prims = tuple(jax.block_until_ready(jnp.asarray(a, jnp.float32)) for a in prims)
    jax.block_until_ready((lo, hi, centroids))

    times = {}

    def timed(name, fn, *args, **kw):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args, **kw))
        times[name] = time.perf_counter() - t0
        return out

    runs = []
    sah_lbvh = sah_trbvh = None
    for run in range(repeat):
        if progress is not None:
            progress(run, repeat)
        times.clear()
        keys = timed("morton", _morton_pass, centroids, bits=bits)
        keys, perm = timed("sort", _sort_pass, keys)
        children, parent, ranges = timed("radix_tree", _radix_pass, keys)
        lbvh = timed("bounds", _bounds_pass, children, parent, ranges, perm, lo, hi)
        if sah_lbvh is None:
            sah_lbvh = float(treelets.sah_cost(lbvh.children, lbvh.lo, lbvh.hi))
        bvh = timed("treelets", trbvh, lbvh, rounds=rounds, gamma=gamma)
        if sah_trbvh is None:
            sah_trbvh = float(treelets.sah_cost(bvh.children, bvh.lo, bvh.hi))
        obb = None
        threaded = {}
        for v in variants:
            if v == "hybrid":
                obb = timed("obb", hybrid.hybrid_leaves, bvh.perm, *prims, factor=obb_factor,
                            storage=obb_storage)
            threaded[v] = timed(f"layout:{v}", layout.thread, bvh, obb if v == "hybrid" else None)
        runs.append({**times, "total": sum(times.values())})

    seconds = {"first": runs[0]}
    if repeat >= 2:
        steady = runs[1:]
        med = {k: statistics.median(r[k] for r in steady) for k in runs[0] if k != "total"}
        seconds["steady"] = {**med, "total": sum(med.values())}
    return TimedBuild(bvh=bvh, obb=obb, threaded=threaded, seconds=seconds, sah_lbvh=sah_lbvh,
                      sah_trbvh=sah_trbvh, runs=repeat)
