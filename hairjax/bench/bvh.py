"""Benchmark the BVH build: seconds per pass, compile time, throughput, SAH, hybrid memory.

    python -m hairjax.bench.bvh [--quick] [--scenes NAME ...] [--scale S] [--repeat N]
                                    [--rounds R] [--obb-storage derived|matrix|both] [--json PATH]

Scenes: ``straight.hair`` (Cem Yuksel's model, found in $HAIRJAX_DATA or ../shared/data/hair;
skipped, and said so, when absent) and the procedural grooms (``hairjax.scenes``). Default: the
file and all six grooms at scale 1; ``--quick``: the file and straight + curly at scale 0.1.
``--scale`` applies to the procedural grooms only.

Each scene is built ``N + 1`` times (``hairjax.bvh.timed.build_timed``, both variants over one
shared tree): the first run includes jit compilation, the other N give the steady-state median
of every pass. Compile time is first minus steady. The issue's targets are printed beside the
numbers, never asserted (this is a benchmark, not a test): straight.hair's whole build
(TRBVH included) under 0.5 s steady, curly (3.39M segments) under 30 s, hybrid memory at most
+15% over AABB (the paper reports +11% on average).

``--obb-storage`` (default "derived", the renderer's default): how the hybrid stores its OBB
leaves (``hairjax.bvh.hybrid``); "both" times the derived one and builds the "matrix" one once
more, untimed, for its bytes (the same tree: the build is deterministic).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import numpy as np

from hairjax.bvh import stats
from hairjax.errors import HairjaxError
from hairjax.hair import segments_of
from hairjax.scene import data_dir
from hairjax.scenes import make_scene, scene_names

FILE = "straight.hair"
TREE = ("morton", "sort", "radix_tree", "bounds", "treelets")
TARGET_SECONDS = {FILE: 0.5, "curly": 30.0}  # whole build, steady (curly only at scale 1)
TARGET_OVERHEAD = 15.0  # percent


def load_segments(name: str, scale: float, seed: int):
    """(Segments, note) or (None, why) when the file is absent."""
    if name == FILE:
        from hairjax.hairfile import read_hair

        try:
            path = data_dir() / FILE
        except HairjaxError as e:
            return None, f"{FILE} absent ({e})"
        if not path.is_file():
            return None, f"{FILE} absent: no {path} (set HAIRJAX_DATA)"
        return segments_of(read_hair(path), 0.4), str(path)
    return segments_of(make_scene(name, scale=scale, seed=seed), 0.4), f"scale {scale:g}"


def bench_scene(name, segs, note, repeat, rounds, obb_storage="derived"):
    def progress(run, total):
        print(f"  {name}: {segs.count:,} segments, build {run + 1}/{total}"
              + (" (includes compilation)" if run == 0 else ""), file=sys.stderr, flush=True)

    storage = "derived" if obb_storage == "both" else obb_storage
    built = stats.build_scene_bvhs(segs, ("aabb", "hybrid"), rounds, 15.0, timed=True,
                                   repeat=repeat + 1, progress=progress, obb_storage=storage)
    a, h = built["aabb"][1], built["hybrid"][1]
    sa, sh = a["build_seconds"], h["build_seconds"]
    tree = sum(sh["steady"][k] for k in TREE)
    compile_s = sh["first"]["total"] - sh["steady"]["total"]
    target = TARGET_SECONDS.get(name) if (name == FILE or note == "scale 1") else None
    matrix = None
    if obb_storage == "both":
        print(f"  {name}: matrix OBB storage (untimed build)", file=sys.stderr, flush=True)
        matrix = stats.build_scene_bvh(segs, "hybrid", rounds, 15.0, obb_storage="matrix")[1]
        assert matrix["obb_leaves"] == h["obb_leaves"]
    return {
        "scene": name,
        "source": note,
        "segments": segs.count,
        "rounds": rounds,
        "steady_runs": repeat,
        "pass_seconds_steady": {**{k: sh["steady"][k] for k in TREE}, "obb": sh["steady"]["obb"],
                                "layout_aabb": sa["steady"]["layout"],
                                "layout_hybrid": sh["steady"]["layout"]},
        "pass_seconds_first": {**{k: sh["first"][k] for k in TREE}, "obb": sh["first"]["obb"],
                               "layout_aabb": sa["first"]["layout"],
                               "layout_hybrid": sh["first"]["layout"]},
        "tree_seconds": tree,
        "aabb_seconds": sa["steady"]["total"],
        "hybrid_seconds": sh["steady"]["total"],
        "first_seconds": sh["first"]["total"],
        "compile_seconds": compile_s,
        "segments_per_second": segs.count / sh["steady"]["total"],
        "sah_lbvh": h["sah_lbvh"],
        "sah_trbvh": h["sah_trbvh"],
        "sah_ratio": h["sah_ratio"],
        "depth_max": h["depth_max"],
        "depth_mean": h["depth_mean"],
        "aabb_bytes": a["bytes"],
        "hybrid_bytes": h["bytes"],
        "hybrid_memory_overhead_percent": stats.memory_overhead(a["bytes"], h["bytes"]),
        "obb_storage": storage,
        "hybrid_array_bytes": h["array_bytes"],
        "matrix_bytes": None if matrix is None else matrix["bytes"],
        "matrix_memory_overhead_percent": None if matrix is None
        else stats.memory_overhead(a["bytes"], matrix["bytes"]),
        "obb_leaf_fraction": h["obb_leaf_fraction"],
        "target_seconds": target,
    }


def _mark(ok: bool) -> str:
    return "met" if ok else "MISSED"


def tables(rows) -> str:
    passes = list(rows[0]["pass_seconds_steady"]) if rows else []
    out = ["Steady-state seconds per pass (median):", "",
           "| scene | segments | " + " | ".join(passes) + " |",
           "|---|---:|" + "---:|" * len(passes)]
    for r in rows:
        out.append(f"| {r['scene']} | {r['segments']:,} | "
                   + " | ".join(f"{r['pass_seconds_steady'][p]:.3f}" for p in passes) + " |")
    out += ["", "Whole builds (steady), compile, SAH, memory:", "",
            ("| scene | segments | tree s | aabb s | hybrid s | target | first s | compile s "
             "| Mseg/s | SAH TR/LB | AABB MiB | hybrid MiB | overhead % (target <= +15) "
             "| OBB storage | matrix overhead % | OBB leaves |"),
            "|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
    for r in rows:
        t = r["target_seconds"]
        tgt = f"< {t:g} s: {_mark(r['hybrid_seconds'] < t)}" if t is not None else "-"
        ov = r["hybrid_memory_overhead_percent"]
        mov = r["matrix_memory_overhead_percent"]
        out.append(
            f"| {r['scene']} | {r['segments']:,} | {r['tree_seconds']:.3f} | "
            f"{r['aabb_seconds']:.3f} | {r['hybrid_seconds']:.3f} | {tgt} | "
            f"{r['first_seconds']:.2f} | {r['compile_seconds']:.2f} | "
            f"{r['segments_per_second'] / 1e6:.3f} | {r['sah_ratio']:.4f} | "
            f"{r['aabb_bytes'] / 2**20:.1f} | {r['hybrid_bytes'] / 2**20:.1f} | "
            f"{ov:+.1f} {_mark(ov <= TARGET_OVERHEAD)} | {r['obb_storage']} | "
            f"{'-' if mov is None else f'{mov:+.1f}'} | {100 * r['obb_leaf_fraction']:.1f}% |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"{FILE} + straight and curly at scale 0.1")
    ap.add_argument("--scenes", nargs="+", metavar="NAME",
                    help=f"scenes to build: {FILE} and/or {', '.join(scene_names())}")
    ap.add_argument("--scale", type=float, help="procedural strand scale (default 1, quick 0.1)")
    ap.add_argument("--repeat", type=int, default=3, help="steady runs per scene (median)")
    ap.add_argument("--rounds", type=int, default=3, help="TRBVH rounds")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--obb-storage", choices=("derived", "matrix", "both"), default="derived",
                    help="hybrid OBB leaf storage; both: also the matrix one's bytes")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")
    scenes = args.scenes or ([FILE, "straight", "curly"] if args.quick
                             else [FILE, *scene_names()])
    unknown = [s for s in scenes if s != FILE and s not in scene_names()]
    if unknown:
        ap.error(f"unknown scene(s) {', '.join(unknown)}; valid: {FILE}, {', '.join(scene_names())}")
    scale = args.scale if args.scale is not None else (0.1 if args.quick else 1.0)

    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"# bench_bvh: jax {jax.__version__} on {jax.devices()[0].platform}, "
          f"{os.cpu_count()} CPUs (load {load}), numpy {np.__version__}, python "
          f"{platform.python_version()}; TRBVH rounds {args.rounds}, {args.repeat} steady runs "
          f"(median) after 1 first run")
    rows = []
    t_start = time.perf_counter()
    for name in scenes:
        segs, note = load_segments(name, scale, args.seed)
        if segs is None:
            print(f"# skipped: {note}")
            continue
        print(f"# {name}: {segs.count:,} segments ({note})", file=sys.stderr, flush=True)
        try:
            rows.append(bench_scene(name, segs, note, args.repeat, args.rounds,
                                    args.obb_storage))
        except HairjaxError as e:
            print(f"# {name}: error: {e}")
        del segs
    print(tables(rows))
    print(f"# targets: {FILE} whole build < 0.5 s steady; curly (3.39M, scale 1) < 30 s; hybrid "
          f"memory <= +15% (paper: +11% average). Memory is the threaded traversal layout "
          f"(hairjax.bvh.layout.Threaded); 'hybrid s' = tree + OBB leaves + layout.")
    print(f"# wall time {time.perf_counter() - t_start:.1f} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"scale": scale, "rounds": args.rounds, "repeat": args.repeat,
                       "obb_storage": args.obb_storage,
                       "jax": jax.__version__, "cpus": os.cpu_count(), "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
