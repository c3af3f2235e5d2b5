"""The shadow-ray walks side by side: visits, cylinder tests, pass and build seconds.

    python -m hairjax.bench.shadow_walk [--walks bvh,grid] [--jobs default,...]
                                        [--repeat 3] [--md out.md] [--json out.json]

The walks (``--walks``, comma-separated; every one gives the same hits):

    bvh      the renderer's any-hit walk of the BVH (``traverse.anyhit``): a leaf's cylinder is
             tested only when the ray enters the leaf's AABB
    ungated  the same walk testing the cylinder of every leaf it reaches (``leaf_box=False``,
             the walk before the gate; ``tests/test_shadow_visits.py``)
    grid     the light grid (``shadows.grid``, ``render.shadow_rays = "grid"``) at its
             automatic resolution; ``gridN``: at N texels per axis. Its build (once per render,
             transmittance time in a render) is timed apart and added in the speedup.

For each job the benchmark traces the render's fragments once (the config's trace pass, tile by
tile, as the driver does), then runs the transmittance pass on them with each walk, spread over
the host devices as the driver spreads it (one per core), alternating the walks --repeat times.
It reports per shadow ray the node box tests (visits) and cylinder tests, the lane pool's steps,
the pass seconds (median, min-max; compilation excluded), a grid's build, the speedup against
the first walk listed, and the largest transmittance difference from it. The jobs:

    default          configs/default.toml (procedural straight, scale 0.1, 256x256, cone 2x2)
    straight_file    straight.hair (configs/scenes/straight_real.toml), the file's transparency
    straight_opaque  the same, scene.transparency = 0
    curly, wavy      the default job with scene.procedural = "curly" / "wavy"

straight.hair jobs render at --size (default 256) with the default job's cone 2x2.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

from hairjax import shadows
from hairjax.bench import ROOT, host_devices, parse_jobs
from hairjax.config import load_config
from hairjax.errors import ConfigError, HairjaxError
from hairjax.provenance import git_commit
from hairjax.renderer import stages
from hairjax.renderer.driver import prepare, spread_pass, trace_args
from hairjax.renderer.tiles import plan_tiles, tiles
from hairjax.shadows import BvhRays, SourceInfo, TransmitOptions

JOBS = {
    "default": ("configs/default.toml", []),
    "straight_file": ("configs/scenes/straight_real.toml", ["render.rate=2"]),
    "straight_opaque": ("configs/scenes/straight_real.toml",
                        ["render.rate=2", "scene.transparency=0"]),
    "curly": ("configs/default.toml", ['scene.procedural="curly"']),
    "wavy": ("configs/default.toml", ['scene.procedural="wavy"']),
}


def parse_walks(text):
    """``--walks`` -> [(name, grid resolution: None for a BVH walk, 0 for automatic)]."""
    out = []
    for name in (w.strip() for w in text.split(",")):
        if name in ("bvh", "ungated"):
            out.append((name, None))
        elif name == "grid" or (name.startswith("grid") and name[4:].isdigit()
                                and 1 <= int(name[4:]) <= 2048):
            out.append((name, int(name[4:] or 0)))
        else:
            raise ConfigError(f"--walks: unknown walk {name!r} (bvh, ungated, grid or gridN "
                              "with N in 1..2048)")
    if not out or len({n for n, _ in out}) < len(out):
        raise ConfigError(f"--walks {text!r}: give each walk once")
    return out


def trace_tiles(cfg, scene, devices):
    """The fragments of every tile of ``cfg``'s render (the driver's tiles and trace pass)."""
    trace, ppf = stages.trace_fn(cfg, False)
    trace = jax.jit(spread_pass("trace", trace, devices))
    return [jax.block_until_ready(trace(*trace_args(scene, tile, cfg)))
            for tile in tiles(plan_tiles(cfg, ppf, len(devices)))]


def walk_source(walk, resolution, scene, cfg):
    """(source, SourceInfo) of one ``--walks`` entry: the BVH, gated or not, or a light grid."""
    if resolution is None:
        return BvhRays(scene.tree, leaf_box=walk != "ungated"), SourceInfo("bvh")
    render = dataclasses.replace(cfg.render, light_grid=resolution)
    return shadows.prepare("grid", scene.tree, scene.prims, scene.lights, render)


def run_job(name, cfg, repeat, log, walks=(("bvh", None), ("grid", 0))):
    devices = jax.devices()
    scene = prepare(cfg)
    r = cfg.render
    frags = trace_tiles(cfg, scene, devices)
    args = (scene.prims, scene.lights)
    # the driver's transmittance stage, spread as the driver spreads it
    fn = jax.jit(spread_pass("transmittance", functools.partial(
        stages.transmit, opts=TransmitOptions.of(r)), devices))
    out = {}
    for walk, res_ in walks:  # build, compile (and check) once, outside the timings
        src, built = walk_source(walk, res_, scene, cfg)
        res = [jax.block_until_ready(fn(src, *args, t)) for t in frags]
        out[walk] = {"src": src, "built": built,
                     "trans": [np.asarray(a) for a, _ in res],
                     # [4] per device, concatenated by shard_map: summed over tiles and devices
                     "counts": np.sum([np.asarray(c, np.int64).reshape(-1, 4) for _, c in res],
                                      axis=(0, 1)), "seconds": []}
    for _ in range(repeat):
        for w in out.values():  # alternating, so that the machine's drift hits every walk
            t0 = time.perf_counter()
            for t in frags:
                jax.block_until_ready(fn(w["src"], *args, t))
            w["seconds"].append(time.perf_counter() - t0)
    row = {"job": name, "segments": scene.bvh["leaves"], "size": cfg.image.width,
           "method": r.method, "rate": r.rate, "walks": {}}
    base = out[walks[0][0]]
    for walk, w in out.items():
        c, s = w["counts"], w["seconds"]
        rays = max(int(c[2]), 1)
        build = w["built"].build
        row["walks"][walk] = {
            "rays": int(c[2]), "visits_per_ray": c[0] / rays, "cylinder_tests_per_ray": c[1] / rays,
            "pool_steps": int(c[3]), "seconds": statistics.median(s), "min": min(s),
            "max": max(s), "all": s, "build": build,
            "resolution": w["built"].resolution or None,
            "mib": w["src"].nbytes() / 2**20,
            "speedup": statistics.median(base["seconds"]) / max(statistics.median(s) + build,
                                                                1e-9),
            "max_trans_diff": max(float(np.max(np.abs(a - b), initial=0.0))
                                  for a, b in zip(base["trans"], w["trans"]))}
        log(f"# {name} {walk}: {row['walks'][walk]['seconds']:.2f} s + build {build:.2f} s, "
            f"{row['walks'][walk]['speedup']:.2f}x, max |dT| "
            f"{row['walks'][walk]['max_trans_diff']:g}")
    return row


def markdown(result) -> str:
    lines = [
        "# The shadow-ray walks side by side",
        "",
        (f"`{result['command']}` at {result['commit']}, {result['date']}, "
         f"{result['devices']} host device(s). Per job: the transmittance pass on the render's "
         f"own fragments with each walk, medians (min-max) of {result['repeat']} alternating "
         "runs, compilation excluded. Visits: node box tests per shadow ray; steps: the lane "
         "pool's. A grid's build (once per render) is timed apart and included in its speedup "
         "over the first walk of its job. Written by `python -m hairjax.bench.shadow_walk` (its "
         "docstring says how)."),
        "",
        ("| job | segments | walk | shadow rays | visits / ray | cylinder tests / ray | "
         "pool steps | pass seconds | build seconds | speedup | max transmittance difference |"),
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in result["rows"]:
        for walk, w in row["walks"].items():
            label = walk if w["resolution"] is None else \
                f"{walk} ({w['resolution']}x{w['resolution']}, {w['mib']:.0f} MiB)"
            build = f"{w['build']:.2f}" if w["resolution"] is not None else "-"
            lines.append(
                f"| {row['job']} ({row['size']}x{row['size']} {row['method']} "
                f"{row['rate']}x{row['rate']}) | {row['segments']:,} | {label} | {w['rays']:,} | "
                f"{w['visits_per_ray']:.1f} | {w['cylinder_tests_per_ray']:.1f} | "
                f"{w['pool_steps']:,} | {w['seconds']:.2f} ({w['min']:.2f}-{w['max']:.2f}) | "
                f"{build} | {w['speedup']:.2f}x | {w['max_trans_diff']:g} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", default=",".join(JOBS), help=f"comma-separated, of {', '.join(JOBS)}")
    ap.add_argument("--size", type=int, default=256, help="straight.hair jobs: width = height")
    ap.add_argument("--walks", default="bvh,grid",
                    help="comma-separated, of bvh, ungated, grid, gridN (the first is the base)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of each walk, alternating")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every job, e.g. image.width=128")
    ap.add_argument("--md", default=None, help="write the markdown table here")
    ap.add_argument("--json", default=None, help="write every row here")
    args = ap.parse_args(argv)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        walks = parse_walks(args.walks)
        names = parse_jobs(args.jobs, JOBS)
        cfgs = []
        for name in names:
            path, sets = JOBS[name]
            size = [f"image.width={args.size}", f"image.height={args.size}"] \
                if name.startswith("straight") else []
            cfgs.append((name, load_config(ROOT / path, [*size, *sets, *args.set])))
    except HairjaxError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    host_devices()
    rows = []
    for name, cfg in cfgs:
        try:
            rows.append(run_job(name, cfg, args.repeat, log, walks))
        except HairjaxError as e:  # e.g. straight.hair not found: the other jobs still run
            log(f"# {name}: skipped: {e}")
    commit = git_commit()
    result = {"command": "python -m hairjax.bench.shadow_walk " + " ".join(
        argv if argv is not None else sys.argv[1:]), "commit": commit,
        "date": time.strftime("%Y-%m-%d %H:%M"), "devices": len(jax.devices()),
        "repeat": args.repeat, "rows": rows}
    md = markdown(result)
    print(md)
    if args.md:
        Path(args.md).write_text(md)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0 if rows else 1


if __name__ == "__main__":
    sys.exit(main())
