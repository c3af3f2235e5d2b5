"""The whole-frame time estimate against renders of every pixel.

    python -m hairjax.bench.frame_time [--md out.md] [--json out.json] [--block N]
    python -m hairjax.bench.frame_time --quick     # procedural straight, 128x128, seconds

The tables' times are estimates of a whole frame's render (``experiments/frame_time.py``): a
render of a strided pixel sample, scaled, with the per-frame work (the transmittance source's
build) counted once. This benchmark checks that estimate on straight.hair
(``configs/scenes/straight_real.toml``) against renders of every pixel: per job it prepares the
scene, renders the sample, then the whole frame, and reports both pass times and their ratio
(the acceptance band is +-15%). Jobs (``--jobs``, comma-separated names):

    size 1024: cone rays5 and analytic at 1x1 and 2x2, rays at 1x1 and 4x4
    size 512:  cone rays5 and analytic at 4x4, rays at 16x16

Each render's compile is outside its pass times; a discarded render of the sample comes first
(``--no-warm-up``: none), as in the tables, where the timed render follows the window render of
the same passes. The sample and the whole frame run back to back, so the machine's drift falls
on both alike.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hairjax.bench import ROOT, host_devices, parse_jobs
from hairjax.config import load_config
from hairjax.errors import ConfigError, HairjaxError
from hairjax.experiments import frame_time
from hairjax.provenance import git_commit
from hairjax.renderer import driver

BAND = 0.15  # the estimate must land within +-15% of the whole frame's pass seconds

# name -> (frame size, method, rate, coverage)
JOBS = {
    "cone-rays5-1x1": (1024, "cone", 1, "rays5"),
    "cone-rays5-2x2": (1024, "cone", 2, "rays5"),
    "cone-analytic-1x1": (1024, "cone", 1, "analytic"),
    "cone-analytic-2x2": (1024, "cone", 2, "analytic"),
    "ray-1x1": (1024, "ray", 1, None),
    "ray-4x4": (1024, "ray", 4, None),
    "cone-rays5-4x4": (512, "cone", 4, "rays5"),
    "cone-analytic-4x4": (512, "cone", 4, "analytic"),
    "ray-16x16": (512, "ray", 16, None),
}


def job_config(path, size, method, rate, coverage, extra=()):
    sets = [f"image.width={size}", f"image.height={size}", f'render.method="{method}"',
            f"render.rate={rate}", *extra]
    if coverage:
        sets.append(f'render.coverage="{coverage}"')
    return load_config(path, sets)


def run_job(name, cfg, scene, *, min_samples, block, log, warm_up=True):
    """One row: the sample's render and estimate, then the whole frame's render. ``warm_up``:
    a discarded render of the sample first, as the tables' timed render follows the window
    render of the same passes (a pass's first run after compiling is slower)."""
    w, h = cfg.image.width, cfg.image.height
    ids = frame_time.sample_pixels(w, h, cfg.render.rate, min_samples=min_samples, block=block)
    if warm_up:
        driver.render(cfg, scene, pixels=ids)
    sample = driver.render(cfg, scene, pixels=ids)
    est = frame_time.estimate(sample.timings, sample.shadows, len(ids), w * h)
    whole = driver.render(cfg, scene)
    got = float(whole.timings["total"])
    row = {"job": name, "size": w, "method": cfg.render.method, "rate": cfg.render.rate,
           "coverage": cfg.render.coverage if cfg.render.method == "cone" else None,
           "shadows": whole.shadows["kind"], "estimate": est.to_dict(),
           "whole_seconds": got, "whole_timings": whole.timings,
           "ratio": est.seconds / max(got, 1e-12),
           # the passes' process CPU seconds (the build is outside them), scaled the same way:
           # on a shared machine they move much less with the other load than wall time
           "cpu_ratio": float(sample.timings["cpu"]) * w * h / len(ids)
           / max(float(whole.timings["cpu"]), 1e-12)}
    row["within"] = abs(row["ratio"] - 1.0) <= BAND
    log(f"# {name}: sample {len(ids):,} px {est.sample_seconds:.2f} s -> estimate "
        f"{est.seconds:.2f} s, whole frame {got:.2f} s, ratio {row['ratio']:.3f} (CPU seconds "
        f"{row['cpu_ratio']:.3f})")
    return row


def markdown(result) -> str:
    lines = [
        "# Whole-frame time: the strided-sample estimate against every pixel rendered",
        "",
        (f"`{result['command']}` at {result['commit']}, {result['date']}, {result['devices']} "
         f"host device(s), {result['scene']}. Each job renders a strided sample of the frame "
         + (f"({result['block']}x{result['block']}-pixel blocks, at least " if result["block"]
            else f"({frame_time.METHOD}; at least ")
         + f"{result['min_samples']:,} samples), scales its pass seconds to the frame's pixels "
         "with the light grid's build counted once (`experiments/frame_time.py`), then renders "
         "every pixel. Pass seconds exclude compilation"
         + ("; the sample's timed render follows a discarded one" if result.get("warm_up")
            else "; the sample's timed render is its first") + ". Written by `python -m "
         "hairjax.bench.frame_time`."),
        "",
        ("| job | frame | shadows | sample pixels | sample s | per-frame s | estimate s | "
         "whole frame s | estimate / whole | within +-15% | CPU seconds: estimate / whole |"),
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for r in result["rows"]:
        e = r["estimate"]
        lines.append(f"| {r['job']} | {r['size']}x{r['size']} | {r['shadows']} | "
                     f"{e['sample_pixels']:,} | {e['sample_seconds']:.2f} | "
                     f"{e['per_frame']:.2f} | {e['seconds']:.1f} | {r['whole_seconds']:.1f} | "
                     f"{r['ratio']:.3f} | {'yes' if r['within'] else '**no**'} | "
                     f"{r['cpu_ratio']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/scenes/straight_real.toml")
    ap.add_argument("--jobs", default=",".join(JOBS), help=f"of {', '.join(JOBS)}")
    ap.add_argument("--block", type=int, default=None,
                    help="pixels per side of a sampled block (default: the tables' choice)")
    ap.add_argument("--min-samples", type=int, default=frame_time.MIN_SAMPLES)
    ap.add_argument("--quick", action="store_true",
                    help="procedural straight at 128x128 (64 for the 512 jobs), 2^12 samples")
    ap.add_argument("--no-warm-up", action="store_true",
                    help="time the sample's first render after compiling")
    ap.add_argument("--md", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        names = parse_jobs(args.jobs, JOBS)
        if (args.block is not None and args.block < 1) or args.min_samples < 1:
            raise ConfigError("--block and --min-samples must be >= 1")
        path = ROOT / ("configs/scenes/straight.toml" if args.quick else args.config)
        extra = ["scene.scale=0.05"] if args.quick else []
        min_samples = 1 << 12 if args.quick else args.min_samples
        cfgs = []
        for name in names:
            size, method, rate, coverage = JOBS[name]
            size = size // 8 if args.quick else size
            cfgs.append((name, job_config(path, size, method, rate, coverage, extra)))
    except HairjaxError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    host_devices()
    rows, scenes = [], {}
    for name, cfg in cfgs:
        key = (cfg.image.width, cfg.image.height)
        if key not in scenes:  # one BVH per frame size (the camera frames the hair)
            scenes[key] = driver.prepare(cfg)
        rows.append(run_job(name, cfg, scenes[key], min_samples=min_samples, block=args.block,
                            log=log, warm_up=not args.no_warm_up))
    import jax

    result = {"command": "python -m hairjax.bench.frame_time " + " ".join(
        argv if argv is not None else sys.argv[1:]), "commit": git_commit(),
        "date": time.strftime("%Y-%m-%d %H:%M"), "devices": len(jax.devices()),
        "scene": path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else str(path),
        "block": args.block, "warm_up": not args.no_warm_up,
        "min_samples": min_samples, "rows": rows}
    md = markdown(result)
    print(md)
    if args.md:
        Path(args.md).write_text(md)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0 if all(r["within"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
