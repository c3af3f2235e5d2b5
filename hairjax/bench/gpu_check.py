"""The prepared GPU check: the paper's renders on one accelerator, against its GTX 780 Ti.

    python -m hairjax.bench.gpu_check --out DIR                # on a machine with a GPU
    python -m hairjax.bench.gpu_check --quick --out OUT        # tiny procedural jobs, on a CPU

One process, one run under a wall-time budget for all jobs together (``--budget-s``, default
480 s), so that the check fits the time a shared or rented GPU is held for. Each job prepares
its scene (BVH build timed), renders once (compile included: the "first" time) and again (the
"steady" time), and records node tests per pixel. The jobs, in order, each skipped with a line
saying so when the budget left cannot hold its estimate:

1. straight.hair at 1024x1024, cone 2x2, at each ``--lanes`` value (the lane pool's size is a
   CPU-tuned 2048 by default; a GPU wants many more). The fastest lane count serves the rest.
2. The same with the shadow rays through the light grid (``render.shadow_rays = "grid"``).
3. straight.hair at 1024x1024, the stochastic reference: at 4x4 first, then 16x16 if the 4x4
   time x 16 fits the budget left (else the 16x16 time is reported as that estimate).
4. The full-size procedural curly scene (3.39M segments) at 1024x1024, cone 2x2.

It writes ``DIR/gpu.md`` (the table beside the paper's Table 2-3 seconds) and ``DIR/gpu.json``,
rewritten after every job, so a run cut short still leaves what it measured. straight.hair comes
from the data folder ($HAIRJAX_DATA, see the README's Data section).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

from hairjax.bench import ROOT
from hairjax.config import load_config
from hairjax.experiments import paper_numbers
from hairjax.renderer import driver


def jobs(quick: bool):
    """(name, config path, --set overrides, the paper's seconds or None), in run order."""
    size = 32 if quick else 1024
    real = "configs/scenes/straight.toml" if quick else "configs/scenes/straight_real.toml"
    extra = ["scene.scale=0.02"] if quick else []
    image = [f"image.width={size}", f"image.height={size}"] + extra
    cone = paper_numbers.CONE["Straight"][2][0]
    ref = paper_numbers.REFERENCE["Straight"][0]
    curly = paper_numbers.CONE["Curly"][2][0]
    return [
        ("straight cone 2x2", real,
         image + ["render.method=cone", "render.rate=2", "render.shadow_rays=bvh"], cone),
        ("straight cone 2x2, light grid", real,
         image + ["render.method=cone", "render.rate=2", "render.shadow_rays=grid"], cone),
        ("straight ray 4x4", real, image + ["render.method=ray", "render.rate=4"], None),
        ("straight ray 16x16", real, image + ["render.method=ray", "render.rate=16"], ref),
        ("curly cone 2x2", "configs/scenes/curly.toml",
         [f"image.width={size}", f"image.height={size}", "render.method=cone", "render.rate=2"]
         + (["scene.scale=0.002"] if quick else []), curly),
    ]


def run_job(name, path, sets, lanes):
    cfg = load_config(ROOT / path, sets + [f"render.lanes={lanes}"])
    t0 = time.perf_counter()
    scene = driver.prepare(cfg)
    prep = time.perf_counter() - t0
    t0 = time.perf_counter()
    driver.render(cfg, scene)
    first = time.perf_counter() - t0
    out = driver.render(cfg, scene)
    return {"job": name, "lanes": lanes, "segments": int(scene.prims.radius.shape[0]),
            "prepare_s": prep, "first_s": first, "steady_s": out.timings["total"],
            "phases_s": {k: out.timings[k] for k in ("trace", "transmittance", "shading")},
            "node_tests_per_pixel": out.counters["node_tests_per_pixel"]}


def write(out_dir: Path, rows, notes, device):
    (out_dir / "gpu.json").write_text(json.dumps({"device": device, "rows": rows,
                                                   "notes": notes}, indent=1))
    intro = ("`python -m hairjax.bench.gpu_check` (one run; seconds; the paper's are its GTX 780 Ti "
             "Table 2-3 times at 1024x1024).")
    head = ("| job | lanes | segments | prepare s | first render s (compile incl.) | steady s "
            "| trace / transmittance / shading s | node tests/px | paper s |")
    lines = [f"# GPU check: {device}", "", intro, "", head,
             "|---|---:|---:|---:|---:|---:|---|---:|---:|"]
    for r in rows:
        ph = r["phases_s"]
        paper = "" if r.get("paper_s") is None else f"{r['paper_s']}"
        lines.append(f"| {r['job']} | {r['lanes']} | {r['segments']} | {r['prepare_s']:.2f} | "
                     f"{r['first_s']:.2f} | {r['steady_s']:.2f} | {ph['trace']:.2f} / "
                     f"{ph['transmittance']:.2f} / {ph['shading']:.2f} | "
                     f"{r['node_tests_per_pixel']:.0f} | {paper} |")
    lines += [""] + [f"- {n}" for n in notes]
    (out_dir / "gpu.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="folder for gpu.md and gpu.json")
    ap.add_argument("--budget-s", type=float, default=480.0, help="wall seconds for all jobs")
    ap.add_argument("--lanes", type=int, nargs="+", default=[2048, 32768],
                    help="lane-pool sizes tried on the first job")
    ap.add_argument("--quick", action="store_true", help="tiny procedural jobs (a CPU check)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    left = lambda: args.budget_s - (time.perf_counter() - start)
    dev = jax.devices()[0]
    device = f"{dev.platform}: {getattr(dev, 'device_kind', dev)} x{len(jax.devices())}"
    print(f"# gpu_check on {device}, budget {args.budget_s:.0f} s", flush=True)
    rows, notes = [], []
    (cone, grid, ray4, ray16, curly) = jobs(args.quick)
    for lanes in args.lanes:
        r = run_job(*cone[:3], lanes) | {"paper_s": cone[3]}
        rows.append(r)
        print(json.dumps(r), flush=True)
        write(args.out, rows, notes, device)
    best = min(rows, key=lambda r: r["steady_s"])["lanes"]
    notes.append(f"lanes {best} was the fastest on the first job and serves the others")
    if rows[0]["first_s"] + rows[0]["steady_s"] < left():
        r = run_job(*grid[:3], best) | {"paper_s": grid[3]}
        rows.append(r)
        print(json.dumps(r), flush=True)
        write(args.out, rows, notes, device)
    else:
        notes.append("the light-grid job skipped: the budget left cannot hold the first job again")
    r4 = run_job(*ray4[:3], best)
    rows.append(r4)
    print(json.dumps(r4), flush=True)
    estimate = 16 * (r4["steady_s"] + r4["first_s"])  # a 16x16 first render and a steady one
    if estimate < left():
        r = run_job(*ray16[:3], best) | {"paper_s": ray16[3]}
        rows.append(r)
        print(json.dumps(r), flush=True)
    else:
        notes.append(f"ray 16x16 skipped: estimated {estimate:.0f} s > {left():.0f} s left; "
                     f"its steady time is about 16 x the 4x4's = {16 * r4['steady_s']:.1f} s "
                     f"(paper {ray16[3]} s)")
    write(args.out, rows, notes, device)
    first = rows[0]
    estimate = 3 * (first["prepare_s"] + first["first_s"]) * 20  # ~20x the segments
    if estimate < left() or args.quick:
        r = run_job(*curly[:3], best) | {"paper_s": curly[3]}
        rows.append(r)
        print(json.dumps(r), flush=True)
    else:
        notes.append(f"curly skipped: estimated {estimate:.0f} s > {left():.0f} s left")
    notes.append(f"total wall {time.perf_counter() - start:.0f} s")
    write(args.out, rows, notes, device)
    print((args.out / "gpu.md").read_text(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
