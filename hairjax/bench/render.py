"""Benchmark the stochastic ray tracer: throughput, phases, compile time, tests per pixel.

    python -m hairjax.bench.render                 # straight.hair, 256 and 512, rate 4
    python -m hairjax.bench.render --rate 16       # the reference's own rate (slow on a CPU)
    python -m hairjax.bench.render --quick         # a procedural groom at 64x64, seconds

For every (size, BVH variant, cut-off rule): primary rays/s, total rays/s (primary + shadow
rays over trace + transmittance time), seconds per phase, compile time (first render of that
shape) and node / primitive tests per pixel, each the median of --repeat renders. Ratios
(hybrid/AABB, exact/paper) are printed from the same run, as this machine is noisy.

    python -m hairjax.bench.render --quick --variants hybrid:matrix hybrid:derived

``--variants`` (default aabb hybrid): "hybrid" is the config default OBB storage ("derived"),
"hybrid:matrix" / "hybrid:derived" name it (``render.obb_storage``); ``--cutoffs`` likewise.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from hairjax.bench import host_devices
from hairjax.config import config_from_dict
from hairjax.errors import HairjaxError
from hairjax.renderer.driver import prepare, render
from hairjax.scene import data_dir

PEER_CAMERA = {  # the peer benchmark's view of straight.hair (docs/peer.md)
    "auto": False,
    "position": [-0.7984524, 145.086549, 20.484703],
    "target": [-0.7984524, -4.913451, 20.484703],
    "up": [0.0, 0.0, 1.0],
    "fov": 40.0,
}


def scene_config(args, size, variant, cutoff):
    bvh, _, storage = variant.partition(":")
    if args.quick:
        scene = {"procedural": "straight", "scale": 0.05}
        camera = {}
    else:
        try:
            path = data_dir() / "straight.hair"
        except HairjaxError:
            path = None
        if path is None or not path.exists():
            sys.exit("bench_render: straight.hair not found (set HAIRJAX_DATA or run --quick)")
        scene = {"file": str(path), "radius_factor": 0.5}
        camera = PEER_CAMERA
    return config_from_dict({
        "name": "bench", "scene": scene, "camera": camera,
        "image": {"width": size, "height": size},
        "render": {"method": "ray", "rate": args.rate, "bvh": bvh, "cutoff": cutoff,
                   **({"obb_storage": storage} if storage else {})},
    })


def measure(args, size, variant, cutoff):
    cfg = scene_config(args, size, variant, cutoff)
    scene = prepare(cfg)
    runs = [render(cfg, scene) for _ in range(args.repeat)]
    med = lambda f: statistics.median(f(r) for r in runs)
    return {
        "size": size, "variant": variant, "cutoff": cutoff, "rate": args.rate,
        "devices": runs[0].devices,
        "primary_rays_per_s": med(lambda r: r.rays_per_second),
        "total_rays_per_s": med(lambda r: r.total_rays_per_second),
        "trace_s": med(lambda r: r.timings["trace"]),
        "transmittance_s": med(lambda r: r.timings["transmittance"]),
        "shading_s": med(lambda r: r.timings["shading"]),
        "total_s": med(lambda r: r.timings["total"]),
        "compile_s": runs[0].timings["compile"],
        "node_tests_per_pixel": runs[0].counters["node_tests_per_pixel"],
        "prim_tests_per_pixel": runs[0].counters["prim_tests_per_pixel"],
        "bvh_bytes": runs[0].bvh["bytes"],
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--sizes", type=int, nargs="+")
    p.add_argument("--rate", type=int)
    p.add_argument("--repeat", type=int)
    p.add_argument("--json", type=Path, help="also write the rows here")
    p.add_argument("--variants", nargs="+", default=["aabb", "hybrid"],
                   choices=["aabb", "hybrid", "hybrid:derived", "hybrid:matrix"])
    p.add_argument("--cutoffs", nargs="+", default=["paper", "exact"], choices=["paper", "exact"])
    args = p.parse_args(argv)
    args.sizes = args.sizes or ([64] if args.quick else [256, 512])
    args.rate = args.rate or (2 if args.quick else 4)
    args.repeat = args.repeat or (1 if args.quick else 3)
    host_devices()
    rows = []
    for size in args.sizes:
        for variant in args.variants:
            for cutoff in args.cutoffs:
                rows.append(measure(args, size, variant, cutoff))
                r = rows[-1]
                print(f"{size}px {variant:6} {cutoff:5}: {r['primary_rays_per_s']:10,.0f} "
                      f"primary rays/s, {r['total_rays_per_s']:10,.0f} total rays/s, trace "
                      f"{r['trace_s']:.2f}s transmittance {r['transmittance_s']:.2f}s shading "
                      f"{r['shading_s']:.2f}s, compile {r['compile_s']:.1f}s, tests/pixel "
                      f"{r['node_tests_per_pixel']:.0f} node {r['prim_tests_per_pixel']:.0f} "
                      "prim", flush=True)
    print(f"\n| size | BVH | cut-off | primary rays/s | total rays/s | trace s | transm. s | "
          f"shading s | compile s | node tests/px | prim tests/px |  (rate {args.rate}x"
          f"{args.rate}, median of {args.repeat}, {rows[0]['devices']} device(s))")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['size']} | {r['variant']} | {r['cutoff']} | {r['primary_rays_per_s']:,.0f} | "
              f"{r['total_rays_per_s']:,.0f} | {r['trace_s']:.2f} | {r['transmittance_s']:.2f} | "
              f"{r['shading_s']:.2f} | {r['compile_s']:.1f} | {r['node_tests_per_pixel']:.0f} | "
              f"{r['prim_tests_per_pixel']:.0f} |")
    by = {(r["size"], r["variant"], r["cutoff"]): r for r in rows}
    print()
    base = args.variants[0]
    for size in args.sizes:
        for cutoff in args.cutoffs:
            a = by[size, base, cutoff]
            for v in args.variants[1:]:
                h = by[size, v, cutoff]
                print(f"{size}px {cutoff}: {v}/{base} total time "
                      f"{h['total_s'] / a['total_s']:.2f}x, trace "
                      f"{h['trace_s'] / a['trace_s']:.2f}x, transmittance "
                      f"{h['transmittance_s'] / a['transmittance_s']:.2f}x, node tests "
                      f"{h['node_tests_per_pixel'] / a['node_tests_per_pixel']:.2f}x, prim tests "
                      f"{h['prim_tests_per_pixel'] / a['prim_tests_per_pixel']:.2f}x, memory "
                      f"{h['bvh_bytes'] / a['bvh_bytes']:.2f}x")
        if {"paper", "exact"} <= set(args.cutoffs):
            e, a = by[size, base, "exact"], by[size, base, "paper"]
            print(f"{size}px {base}: exact/paper cut-off trace time "
                  f"{e['trace_s'] / a['trace_s']:.2f}x")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
