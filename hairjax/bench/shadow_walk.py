"""The shadow-ray walk with and without the leaf AABB gate: visits, tests, pass seconds.

    python -m hairjax.bench.shadow_walk [--jobs default,straight_file,...] [--repeat 3]
                                        [--md out.md] [--json out.json]

The any-hit walk of the transmittance pass (``traverse.anyhit``) tests a leaf's cylinder only
when the shadow ray enters the leaf's AABB (``shadow_query(leaf_box=True)``, the renderer's);
without the gate (``leaf_box=False``, the walk before it) every leaf the walk reaches is
cylinder-tested and ends its walk step. Both walks give the same transmittance (the gate skips
only cylinders the ray cannot hit inside their box; ``tests/test_shadow_visits.py``).

For each job the benchmark traces the render's fragments once (the config's trace pass, tile by
tile, as the driver does), then runs the transmittance pass on them with either walk, spread
over the host devices as the driver spreads it (one per core), alternating the two walks
--repeat times. It reports per shadow ray the node box tests (visits), cylinder tests and the
lane pool's steps, the pass seconds (median, min-max; compilation excluded) and the largest
transmittance difference between the walks. The jobs:

    default          configs/default.toml (procedural straight, scale 0.1, 256x256, cone 2x2)
    straight_file    straight.hair (configs/scenes/straight_real.toml), the file's transparency
    straight_opaque  the same, scene.transparency = 0
    curly, wavy      the default job with scene.procedural = "curly" / "wavy"

straight.hair jobs render at --size (default 256) with the default job's cone 2x2.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.bench import ROOT, host_devices
from hairjax.config import load_config
from hairjax.errors import ConfigError, HairjaxError
from hairjax.experiments.experiment import git_commit
from hairjax.render import stages
from hairjax.render.driver import prepare
from hairjax.render.fragments import Capacities
from hairjax.render.passes import shadow_queue
from hairjax.render.tiles import sample_ids, tile_order, tile_pixels, tile_samples
from hairjax.traverse.anyhit import shadow_kernel_of
from hairjax.traverse.pool import run_pool

JOBS = {
    "default": ("configs/default.toml", []),
    "straight_file": ("configs/scenes/straight_real.toml", ["render.rate=2"]),
    "straight_opaque": ("configs/scenes/straight_real.toml",
                        ["render.rate=2", "scene.transparency=0"]),
    "curly": ("configs/default.toml", ['scene.procedural="curly"']),
    "wavy": ("configs/default.toml", ['scene.procedural="wavy"']),
}


def walk_pass(tree, prims, lights, frags, *, leaf_box, threshold, lanes, refill_every,
              min_weight):
    """The driver's transmittance stage (``stages.transmit``) with the walk's gate chosen:
    (transmittance [cap], counts [4]: node box tests, cylinder tests, rays, pool steps)."""
    ok = stages.shadow_points(frags, min_weight)
    ray_of, _, num, cap = shadow_queue(lights, frags.points, jnp.maximum(frags.frag_prim, 0), ok)
    kern = shadow_kernel_of(tree, prims, ray_of, threshold=threshold, leaf_box=leaf_box)
    res, steps = run_pool(kern, num, cap, lanes=lanes, refill_every=refill_every)
    live = jnp.arange(cap) < num
    tests = jnp.sum(jnp.where(live[:, None], res["tests"], 0), axis=0)
    trans = jnp.where(live, res["trans"], 0.0)
    return trans, jnp.concatenate([tests, num[None], jnp.asarray(steps, jnp.int32)[None]])


def spread_pass(fn, devices):
    """``fn`` split over ``devices`` by sample, the scene replicated (the driver's ``_spread``)."""
    if len(devices) == 1:
        return jax.jit(fn)
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(devices), ("d",))
    rep, split = P(), P("d")
    return jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=(rep, rep, rep, split),
                                 out_specs=(split, split), check_vma=False))


def trace_tiles(cfg, scene, devices):
    """The fragments of every tile of ``cfg``'s render (the driver's tiling and trace pass)."""
    r = cfg.render
    spp = r.rate * r.rate
    trace, ppf = stages.trace_fn(cfg, False)
    trace = jax.jit(trace)
    nd = len(devices)
    total = cfg.image.width * cfg.image.height
    per_tile = tile_pixels(cfg, spp, ppf, nd, total=total)
    capacity = tile_samples(cfg, per_tile, spp, ppf, nd)
    tiles = []
    for start in range(0, total, per_tile):
        ids, _ = tile_order(start, per_tile, total, nd)
        pix, sub = sample_ids(ids, spp, capacity, nd)
        px = jnp.asarray(np.where(pix >= 0, pix % cfg.image.width, -1), jnp.int32)
        py = jnp.asarray(np.maximum(pix, 0) // cfg.image.width, jnp.int32)
        tiles.append(jax.block_until_ready(trace(scene.tree, scene.prims, scene.camera, px, py,
                                                 jnp.asarray(sub), jnp.int32(r.rate),
                                                 jnp.int32(r.seed))))
    return tiles


def run_job(name, cfg, repeat, log):
    devices = jax.devices()
    scene = prepare(cfg)
    r, cap = cfg.render, Capacities.of(cfg)
    tiles = trace_tiles(cfg, scene, devices)
    passes = {gate: spread_pass(functools.partial(
        walk_pass, leaf_box=gate, threshold=r.shadow_threshold, lanes=cap.lanes,
        refill_every=cap.refill_every, min_weight=r.shadow_min_weight), devices)
        for gate in (False, True)}
    args = (scene.tree, scene.prims, scene.lights)
    out = {}
    for gate, fn in passes.items():  # compile (and check) once, outside the timings
        res = [jax.block_until_ready(fn(*args, t)) for t in tiles]
        out[gate] = {"trans": [np.asarray(a) for a, _ in res],
                     # [4] per device, concatenated by shard_map: summed over tiles and devices
                     "counts": np.sum([np.asarray(c, np.int64).reshape(-1, 4) for _, c in res],
                                      axis=(0, 1)), "seconds": []}
    for _ in range(repeat):
        for gate, fn in passes.items():  # alternating, so that the machine's drift hits both
            t0 = time.perf_counter()
            for t in tiles:
                jax.block_until_ready(fn(*args, t))
            out[gate]["seconds"].append(time.perf_counter() - t0)
    diff = max(float(np.max(np.abs(a - b), initial=0.0))
               for a, b in zip(out[False]["trans"], out[True]["trans"]))
    row = {"job": name, "segments": scene.bvh["leaves"], "size": cfg.image.width,
           "method": r.method, "rate": r.rate, "max_trans_diff": diff}
    for gate, key in ((False, "ungated"), (True, "gated")):
        c = out[gate]["counts"]
        rays = max(int(c[2]), 1)
        s = out[gate]["seconds"]
        row[key] = {"rays": int(c[2]), "visits_per_ray": c[0] / rays,
                    "cylinder_tests_per_ray": c[1] / rays, "pool_steps": int(c[3]),
                    "seconds": statistics.median(s), "min": min(s), "max": max(s), "all": s}
    row["speedup"] = row["ungated"]["seconds"] / max(row["gated"]["seconds"], 1e-9)
    log(f"# {name}: {row['ungated']['seconds']:.2f} s -> {row['gated']['seconds']:.2f} s "
        f"({row['speedup']:.2f}x), max |dT| {diff:g}")
    return row


def markdown(result) -> str:
    lines = [
        "# The shadow-ray walk with and without the leaf AABB gate",
        "",
        (f"`{result['command']}` at {result['commit']}, {result['date']}, "
        f"{result['devices']} host device(s). Per job: the transmittance pass on the render's "
        "own fragments with each walk, medians (min-max) of "
        f"{result['repeat']} alternating runs, compilation excluded. Visits: node box tests "
        "per shadow ray; steps: the lane pool's (each advances every lane by up to 4 node "
        "visits, a leaf's cylinder test ending one). Written by "
        "`python -m hairjax.bench.shadow_walk` (its docstring says how)."),
        "",
        ("| job | segments | shadow rays | visits / ray | cylinder tests / ray (before -> "
        "after) | pool steps (before -> after) | pass seconds before | pass seconds after | "
        "speedup | max transmittance difference |"),
        "|---|---:|---:|---:|---|---|---:|---:|---:|---:|",
    ]
    for row in result["rows"]:
        u, g = row["ungated"], row["gated"]
        lines.append(
            f"| {row['job']} ({row['size']}x{row['size']} {row['method']} "
            f"{row['rate']}x{row['rate']}) | {row['segments']:,} | {g['rays']:,} | "
            f"{g['visits_per_ray']:.1f} | {u['cylinder_tests_per_ray']:.1f} -> "
            f"{g['cylinder_tests_per_ray']:.1f} | {u['pool_steps']:,} -> {g['pool_steps']:,} | "
            f"{u['seconds']:.2f} ({u['min']:.2f}-{u['max']:.2f}) | "
            f"{g['seconds']:.2f} ({g['min']:.2f}-{g['max']:.2f}) | {row['speedup']:.2f}x | "
            f"{row['max_trans_diff']:g} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", default=",".join(JOBS), help=f"comma-separated, of {', '.join(JOBS)}")
    ap.add_argument("--size", type=int, default=256, help="straight.hair jobs: width = height")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of each walk, alternating")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every job, e.g. image.width=128")
    ap.add_argument("--md", default=None, help="write the markdown table here")
    ap.add_argument("--json", default=None, help="write every row here")
    args = ap.parse_args(argv)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        names = [j.strip() for j in args.jobs.split(",") if j.strip()]
        bad = [j for j in names if j not in JOBS]
        if bad or not names:
            raise ConfigError(f"--jobs: unknown job {bad[0] if bad else args.jobs!r} "
                              f"(known: {', '.join(JOBS)})")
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
            rows.append(run_job(name, cfg, args.repeat, log))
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
