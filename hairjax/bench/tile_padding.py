"""What padding costs: a render in the shared tile of its method's top rate against its own tiles.

    python -m hairjax.bench.tile_padding [--md out.md] [--json out.json] [--repeats 3]
    python -m hairjax.bench.tile_padding --quick     # procedural straight, 128x128, seconds

An experiment's renders of one method share the tile of its highest rate (``share_tiles``), so
that one compile serves every rate. A low-rate render then fills a small part of that tile. The
lane pool stops at the real item count (``traverse.pool.run_pool``'s traced ``num_items``), so a
padding sample is never traced; what it still costs is the passes' fixed-shape work over the
whole tile (primary rays, fragment buffers, shading arrays). This benchmark measures that on
table2's ``cpu`` preset for straight.hair (``configs/scenes/straight_real.toml``): ray and cone
(rays5) renders at 1x1, on the window sample the errors come from and on the strided frame
sample the whole-frame times come from (``experiments/frame_time.py``), each in the preset's
shared tile and in its own tiles. Renders alternate between the two, after one discarded render
of each (compiling); the medians of ``--repeats`` pass times are compared.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from hairjax.bench import ROOT, host_devices, publish, repo_path, result_header
from hairjax.errors import ConfigError, HairjaxError
from hairjax.experiments import frame_time
from hairjax.experiments.cache import RenderCache
from hairjax.experiments.runner import Runner
from hairjax.experiments.spec import load_spec
from hairjax.renderer import driver

SPEC = ROOT / "configs" / "experiments" / "table2.toml"
JOBS = (("ray", None), ("cone", "rays5"))


def _seconds(cfg, scene, pixels) -> float:
    return float(driver.render(cfg, scene, pixels=pixels).timings["total"])


def measure(runner: Runner, scene_name: str, *, rate: int, repeats: int, min_samples: int,
            log) -> list[dict]:
    """One row per method and pixel set: pass seconds in the shared tile and in its own."""
    scene = runner.prepared(scene_name, runner.spec.bvh[0])
    s = runner.spec
    rows = []
    for method, coverage in JOBS:
        shared_tile = runner.tile_samples(scene_name, method, rate)
        shared = runner.config(scene_name, s.bvh[0], method, rate, coverage,
                               tile_samples=shared_tile)
        own = runner.config(scene_name, s.bvh[0], method, rate, coverage, tile_samples=0)
        sets = {"window sample": runner.windows.pixel_ids(),
                "frame sample": frame_time.sample_pixels(s.width, s.height, rate,
                                                         min_samples=min_samples)}
        for what, ids in sets.items():
            for cfg in (shared, own):  # compile both before anything is timed
                _seconds(cfg, scene, ids)
            times = {"shared": [], "own": []}
            for _ in range(repeats):
                times["shared"].append(_seconds(shared, scene, ids))
                times["own"].append(_seconds(own, scene, ids))
            med = {k: statistics.median(v) for k, v in times.items()}
            row = {"method": method, "coverage": coverage, "rate": rate, "pixels": what,
                   "samples": len(ids) * rate * rate, "shared_tile": shared_tile,
                   "times": times, "median": med,
                   "ratio": med["shared"] / max(med["own"], 1e-12)}
            rows.append(row)
            log(f"# {method} {what}: {row['samples']:,} samples, shared tile {shared_tile:,}: "
                f"{med['shared']:.3f} s, own tiles {med['own']:.3f} s, ratio {row['ratio']:.3f}")
    return rows


def markdown(result) -> str:
    lines = [
        "# Padding: a 1x1 render in the shared tile against its own tiles",
        "",
        (f"`{result['command']}` at {result['commit']}, {result['date']}, {result['devices']} "
         f"host device(s), scene {result['scene']} of {result['spec']} (preset "
         f"{result['preset']}). Pass seconds, compile excluded, medians of {result['repeats']} "
         "renders alternating between the two tilings. Written by `python -m "
         "hairjax.bench.tile_padding`."),
        "",
        "| render | pixels | samples | shared tile | shared s | own tiles s | shared / own |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        name = r["method"] + (f" {r['coverage']}" if r["coverage"] else "") + f" {r['rate']}x"
        lines.append(f"| {name}{r['rate']} | {r['pixels']} | {r['samples']:,} | "
                     f"{r['shared_tile']:,} | {r['median']['shared']:.3f} | "
                     f"{r['median']['own']:.3f} | {r['ratio']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(SPEC))
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--scene", default="straight_real")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true",
                    help="the ci preset (procedural straight, thinned), 2^12 frame samples")
    ap.add_argument("--md", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        if args.repeats < 1:
            raise ConfigError(f"--repeats {args.repeats}: must be >= 1")
        preset = "ci" if args.quick else args.preset
        spec = load_spec(args.spec, preset)
        scene = "straight" if args.quick else args.scene
        if scene not in spec.scenes and not args.quick:
            raise ConfigError(f"--scene {scene}: not a scene of {args.spec} (of "
                              f"{', '.join(spec.scenes)})")
        if not spec.windows:
            raise ConfigError(f"{args.spec} preset {preset}: no window sample (windows = 0)")
        min_samples = spec.frame_samples or frame_time.MIN_SAMPLES
    except HairjaxError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    host_devices()
    import tempfile


    with tempfile.TemporaryDirectory() as tmp:
        runner = Runner(spec, RenderCache(Path(tmp)), log=log)
        rows = measure(runner, scene, rate=1, repeats=args.repeats, min_samples=min_samples,
                       log=log)
    result = result_header("tile_padding", argv, spec=repo_path(args.spec), preset=preset,
                           scene=scene, repeats=args.repeats, rows=rows)
    publish(result, markdown(result), args.md, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
