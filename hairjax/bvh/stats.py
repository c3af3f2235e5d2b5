"""BVH statistics (``hairjax bvh``): sizes, depths, SAH costs, memory and build times.

``bvh_stats`` describes a built tree and its traversal layout; ``build_scene_bvh`` builds the
BVH of a ``hairjax.hair.Segments`` list (AABB or hybrid AABB/OBB leaves) and returns the layout
with its stats; ``build_scene_bvhs`` builds several variants over one shared tree (the tree
passes are the same for both; only the OBB pass and the layout differ).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hairjax.bvh import build, hybrid, layout, treelets
from hairjax.bvh.timed import build_timed
from hairjax.errors import ConfigError

__all__ = ["VARIANTS", "build_scene_bvh", "build_scene_bvhs", "bvh_stats", "memory_overhead"]

VARIANTS = ("aabb", "hybrid")


@jax.jit
def _depth_sah(children, parent, lo, hi):
    """(max leaf depth, mean leaf depth, SAH cost) in one jitted pass."""
    depth = treelets.node_depths(parent)
    leaf = children[:, 0] < 0
    count = jnp.maximum(jnp.sum(leaf.astype(jnp.int32)), 1)
    d_max = jnp.max(jnp.where(leaf, depth, 0))
    d_mean = jnp.sum(jnp.where(leaf, depth, 0).astype(jnp.float32)) / count
    return d_max, d_mean, treelets.sah_cost(children, lo, hi)


def bvh_stats(bvh: build.Bvh, threaded: layout.Threaded, obb: hybrid.ObbLeaves | None = None
              ) -> dict:
    """Counts, leaf depths, SAH cost and layout memory of one built BVH.

    Keys: ``nodes``, ``leaves``, ``obb_leaves`` (0 without ``obb``), ``obb_leaf_fraction``,
    ``depth_max`` and ``depth_mean`` (over leaves; the root has depth 0), ``sah`` (SAH cost of
    ``bvh``, normalised by the root's area), ``array_bytes`` ({array ``threaded`` owns: bytes};
    no OBB entry for an AABB layout; the "derived" hybrid's segment references are the
    primitives' memory, not the BVH's, and are left out), ``bytes`` (their total) and
    ``bytes_per_node``.
    """
    d_max, d_mean, sah = _depth_sah(bvh.children, bvh.parent, bvh.lo, bvh.hi)
    array_bytes = threaded.nbytes()
    leaves = bvh.num_prims
    obb_leaves = 0 if obb is None else obb.count
    return {
        "nodes": bvh.num_nodes,
        "leaves": leaves,
        "obb_leaves": obb_leaves,
        "obb_leaf_fraction": obb_leaves / leaves,
        "depth_max": int(d_max),
        "depth_mean": float(d_mean),
        "sah": float(sah),
        "array_bytes": array_bytes,
        "bytes": int(sum(array_bytes.values())),
        "bytes_per_node": sum(array_bytes.values()) / bvh.num_nodes,
    }


def memory_overhead(aabb_bytes: int, hybrid_bytes: int) -> float:
    """Hybrid layout memory over AABB layout memory, in percent (+83 means 1.83x)."""
    return 100.0 * (hybrid_bytes - aabb_bytes) / aabb_bytes


def _check_variants(variants) -> tuple[str, ...]:
    variants = tuple(dict.fromkeys(variants))
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants:
        raise ConfigError(f"bvh variant {bad[0] if bad else ''!r}: must be one of "
                          f"{', '.join(VARIANTS)}")  # fmt: skip
    return variants


def build_scene_bvhs(segments, variants=VARIANTS, rounds: int = 3, obb_factor: float = 15.0, *,
                     timed: bool = False, repeat: int = 2, bits: int = 63, progress=None,
                     obb_storage: str = "derived") -> dict[str, tuple[layout.Threaded, dict]]:
    """{variant: (threaded layout, stats)} for ``segments`` (``hairjax.hair.Segments``).

    One tree (LBVH + ``rounds`` of TRBVH) serves every variant; ``"hybrid"`` adds OBB leaves
    by the paper's rule with ``obb_factor``, stored as ``obb_storage`` ("derived" or "matrix",
    ``hybrid.STORAGES``); ``"aabb"`` computes and stores no OBB data. Each stats dict is
    ``bvh_stats`` plus ``variant``, ``segments``, ``rounds``, ``obb_factor`` and
    ``obb_storage`` (hybrid), ``sah_lbvh``, ``sah_trbvh``, ``sah_ratio`` (TRBVH / LBVH) and,
    when ``timed``, ``build_seconds`` = ``{"first": {pass: s, "total": s}, "steady": {...}}``
    for that variant's whole build (see ``hairjax.bvh.timed.build_timed``; ``repeat`` runs,
    "steady" when >= 2).
    """
    variants = _check_variants(variants)
    lo, hi = segments.bounds()
    centroids = segments.centroids()
    prims = (segments.p0, segments.p1, segments.radius)
    if timed:
        res = build_timed(lo, hi, centroids, bits=bits, rounds=rounds, prims=prims,
                                obb_factor=obb_factor, variants=variants, repeat=repeat,
                                progress=progress, obb_storage=obb_storage)
        bvh, obb, threaded = res.bvh, res.obb, res.threaded
        sah_lbvh, sah_trbvh = res.sah_lbvh, res.sah_trbvh
    else:
        lbvh = build.build(lo, hi, centroids, bits=bits, rounds=0)
        sah_lbvh = float(treelets.sah_cost(lbvh.children, lbvh.lo, lbvh.hi))
        bvh = build.trbvh(lbvh, rounds=rounds)
        sah_trbvh = float(treelets.sah_cost(bvh.children, bvh.lo, bvh.hi))
        obb = (hybrid.hybrid_leaves(bvh.perm, *prims, factor=obb_factor, storage=obb_storage)
               if "hybrid" in variants else None)
        threaded = {v: layout.thread(bvh, obb if v == "hybrid" else None) for v in variants}
    out = {}
    for v in variants:
        st = bvh_stats(bvh, threaded[v], obb if v == "hybrid" else None)
        rec = {"variant": v, "segments": segments.count, "rounds": rounds, **st,
               "sah_lbvh": sah_lbvh, "sah_trbvh": sah_trbvh,
               "sah_ratio": sah_trbvh / sah_lbvh if sah_lbvh > 0 else float("nan")}
        if v == "hybrid":
            rec["obb_factor"] = float(obb_factor)
            rec["obb_storage"] = threaded[v].storage
        if timed:
            rec["build_seconds"] = res.variant_seconds(v)
        out[v] = (threaded[v], rec)
    return out


def build_scene_bvh(segments, variant: str = "hybrid", rounds: int = 3, obb_factor: float = 15.0,
                    timed: bool = False, **kw) -> tuple[layout.Threaded, dict]:
    """(threaded layout, stats) of one variant (``"aabb"`` or ``"hybrid"``); see
    ``build_scene_bvhs`` for the stats keys and the keyword arguments (``obb_storage``...)."""
    if not isinstance(variant, str):
        raise ConfigError(f"bvh variant {variant!r}: must be one of {', '.join(VARIANTS)}")
    return build_scene_bvhs(segments, (variant,), rounds, obb_factor, timed=timed, **kw)[variant]


def summary_rows(rec: dict) -> list[tuple[str, str]]:
    """(label, value) rows of one variant's stats for a human-readable table."""
    rows = [
        ("segments", f"{rec['segments']:,}"),
        ("nodes", f"{rec['nodes']:,}"),
        ("leaves", f"{rec['leaves']:,}"),
        ("obb leaves", f"{rec['obb_leaves']:,} ({100 * rec['obb_leaf_fraction']:.1f}%)"
         + (f", {rec['obb_storage']} storage" if rec.get("obb_storage") else "")),
        ("depth", f"max {rec['depth_max']}, mean leaf {rec['depth_mean']:.2f}"),
        ("SAH", (f"LBVH {rec['sah_lbvh']:.4g} -> TRBVH {rec['sah_trbvh']:.4g} "
                 f"(ratio {rec['sah_ratio']:.4f}, {rec['rounds']} rounds)")),
    ]
    for name, b in rec["array_bytes"].items():
        rows.append((f"  {name}", _size(b)))
    rows.append(("memory", f"{_size(rec['bytes'])} ({rec['bytes_per_node']:.1f} B/node)"))
    secs = rec.get("build_seconds")
    if secs:
        names = [k for k in secs["first"] if k != "total"] + ["total"]
        for phase in secs:
            rows.append((f"seconds {phase}", "  ".join(f"{k} {secs[phase][k]:.3f}"
                                                       for k in names)))
    return rows


def _size(n: int) -> str:
    return f"{n / 2**20:.2f} MiB" if n >= 2**20 else f"{n / 2**10:.1f} KiB"

