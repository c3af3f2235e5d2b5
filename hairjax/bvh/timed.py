"""The BVH build timed pass by pass, first run and steady state (``hairjax bvh``, the BVH
benchmark): ``hairjax.bvh.pipeline.build_variants`` run ``repeat`` times with a ``PassClock``,
each pass ending with ``jax.block_until_ready`` before its clock stops.
"""

from __future__ import annotations

import dataclasses
import statistics

import jax
import jax.numpy as jnp

from hairjax.bvh import build, treelets
from hairjax.bvh.build import Bvh
from hairjax.bvh.pipeline import PassClock, build_variants
from hairjax.errors import StatusError

__all__ = ["PASSES", "TimedBuild", "build_timed"]

PASSES = (*build.PASSES, "obb", "layout")
"""Pass names of ``build_timed``, in order; ``obb`` only for a hybrid build, ``layout`` once per
layout variant (``TimedBuild.variant_seconds`` folds them into one dict per variant)."""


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
    if repeat < 1:
        raise StatusError(f"bvh: repeat = {repeat}: must be at least 1")
    lo, hi, centroids = (jnp.asarray(a, jnp.float32) for a in (lo, hi, centroids))
    if prims is not None:
        prims = tuple(jnp.asarray(a, jnp.float32) for a in prims)
    jax.block_until_ready((lo, hi, centroids, prims))

    runs = []
    for run in range(repeat):
        if progress is not None:
            progress(run, repeat)
        clock = PassClock()
        built = build_variants(lo, hi, centroids, variants=variants, segments=prims, bits=bits,
                               rounds=rounds, gamma=gamma, obb_factor=obb_factor,
                               obb_storage=obb_storage, run=clock)
        if run == 0:
            lbvh, bvh = clock.outputs["bounds"], built.bvh
            sah_lbvh = float(treelets.sah_cost(lbvh.children, lbvh.lo, lbvh.hi))
            sah_trbvh = float(treelets.sah_cost(bvh.children, bvh.lo, bvh.hi))
        runs.append({**clock.seconds, "total": sum(clock.seconds.values())})

    seconds = {"first": runs[0]}
    if repeat >= 2:
        steady = runs[1:]
        med = {k: statistics.median(r[k] for r in steady) for k in runs[0] if k != "total"}
        seconds["steady"] = {**med, "total": sum(med.values())}
    return TimedBuild(bvh=built.bvh, obb=built.obb, threaded=built.threaded, seconds=seconds,
                      sah_lbvh=sah_lbvh, sah_trbvh=sah_trbvh, runs=repeat)
