"""How far a window sample's error estimate is from the whole frame's: RMS, FLIP, SSIM.

    python -m hairjax.bench.windows [--size 256] [--rates 2,4] [--ref-rate 16] [--seeds 20]
                                    [--ref-cache DIR] [--md out.md] [--json out.json]
    python -m hairjax.bench.windows --quick     # procedural straight, 64x64, reference 4x4

The paper's tables at the ``cpu`` preset measure each scene on a seeded, stratified sample of
small windows (``hairjax/experiments/windows.py``). This benchmark checks that estimate once
against the truth: it renders ``straight.hair`` (``configs/scenes/straight_real.toml``, the file's
transparency) as whole frames -- the stochastic reference (method "ray", --ref-rate) with seeds
0 and 1, and the cone tracer (rays5) at --rates -- and measures each image against reference
seed 0 twice:

* whole frame: RMS, FLIP and SSIM over every pixel (``metrics.error_metrics(wins=None)``);
* window estimate: the same metrics over a window sample, for --seeds sample seeds and each
  window layout (count x size, margin), the windows cut out of the whole-frame images. A
  window render is bit-identical to those pixels of a whole frame (``tests/test_windows.py``),
  so cutting them out is the same as rendering them.

Per layout and metric it reports the mean of the estimates over the seeds, its bias against the
whole-frame value and the spread (standard deviation) of one estimate, both relative to the
whole-frame value. FLIP's estimate differs in kind, not only by sampling: each window is
evaluated alone, its margin edge-padded (``metrics.flip_map``), where the whole frame's filters
see real neighbours.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from hairjax.bench import host_devices
from hairjax.bench.cone import base_config, reference_cache, run_one
from hairjax.errors import ConfigError
from hairjax.experiments.metrics import error_metrics
from hairjax.experiments.windows import sample_windows
from hairjax.provenance import git_commit
from hairjax.renderer.driver import prepare

METRICS = ("rms", "flip", "ssim")


def parse_layouts(text):
    """'24x4m2,256x4m2' -> [(24, 4, 2), (256, 4, 2)]: window count x interior size, margin."""
    out = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        try:
            count, rest = part.split("x")
            size, margin = rest.split("m")
            out.append((int(count), int(size), int(margin)))
        except ValueError:
            raise ConfigError(f"--layouts: {part!r} is not COUNTxSIZEmMARGIN (e.g. 24x4m2)")
    return out


def window_estimates(ref, test, layouts, seeds):
    """{layout: {metric: [seeds] estimates}} of ``test`` against ``ref`` (whole frames [H, W, 3])."""
    h, w = ref.shape[:2]
    flat_ref, flat_test = ref.reshape(-1, 3), test.reshape(-1, 3)
    out = {}
    for count, size, margin in layouts:
        est = {m: [] for m in METRICS}
        for seed in range(seeds):
            wins = sample_windows(w, h, count, size, margin, seed)
            ids = wins.pixel_ids()
            e = error_metrics(wins.mosaic(flat_ref[ids]), wins.mosaic(flat_test[ids]), wins)
            for m in METRICS:
                est[m].append(e[m])
        out[f"{count}x{size}m{margin}"] = est
    return out


def summarise(full, est):
    """Per metric: the whole-frame value, the estimates' mean, bias and spread (relative)."""
    rows = {}
    for m in METRICS:
        v = np.asarray(est[m], np.float64)
        f = full[m]
        rows[m] = {"full": f, "mean": float(v.mean()), "bias": float(v.mean() / f - 1.0),
                   "spread": float(v.std(ddof=1) / f), "min": float(v.min()),
                   "max": float(v.max())}
    return rows


def markdown(result) -> str:
    r = result
    lines = [
        "# Window estimates against the whole frame",
        "",
        (f"`{r['command']}` at {r['commit']}, {r['date']}: {r['scene']}, {r['size']}x{r['size']}; "
        f"each image against reference seed 0 (stochastic {r['ref_rate']}x{r['ref_rate']}). "
        f"Estimates over {r['seeds']} window-sample seeds; bias and spread (one estimate's "
        "standard deviation) relative to the whole-frame value. Layout: windows x interior "
        "size, margin (the `cpu` preset uses 24x4m2 in its 1024x1024 frame). Written by "
        "`python -m hairjax.bench.windows` (its docstring says how)."),
        "",
        ("| image | layout | frame counted | metric | whole frame | estimate (mean) | bias | "
        "spread | range |"),
        "|---|---|---:|---|---:|---:|---:|---:|---|",
    ]
    fmt = {"rms": lambda x: f"{x:.3f}%", "flip": lambda x: f"{x:.4f}",
           "ssim": lambda x: f"{x:.4f}"}
    for img in r["images"]:
        for layout, per in img["layouts"].items():
            for m in METRICS:
                s = per[m]
                lines.append(
                    f"| {img['label']} | {layout} | {per['fraction']:.1%} | {m.upper()} | "
                    f"{fmt[m](s['full'])} | {fmt[m](s['mean'])} | {s['bias']:+.1%} | "
                    f"{s['spread']:.1%} | {fmt[m](s['min'])} .. {fmt[m](s['max'])} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="procedural scene, 64x64, reference "
                    "4x4, rates 1,2, 4 seeds, layouts 16x4m2")
    ap.add_argument("--size", type=int, default=None, help="image width = height (256)")
    ap.add_argument("--rates", default=None, help="cone rates (rays5), e.g. 2,4 (default)")
    ap.add_argument("--ref-rate", type=int, default=None, help="reference rate (16)")
    ap.add_argument("--seeds", type=int, default=None, help="window-sample seeds (20)")
    ap.add_argument("--layouts", default=None, help="COUNTxSIZEmMARGIN,... (default "
                    "24x4m2,64x4m2,256x4m2,64x8m2)")
    ap.add_argument("--bvh", default="aabb", choices=("aabb", "hybrid"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every render")
    ap.add_argument("--ref-cache", default=None, metavar="DIR",
                    help="keep the reference renders here (shared with bench.cone)")
    ap.add_argument("--md", default=None, help="write the markdown table here")
    ap.add_argument("--json", default=None, help="write every estimate here")
    args = ap.parse_args(argv)
    q = args.quick
    args.size = args.size or (64 if q else 256)
    ref_rate = args.ref_rate or (4 if q else 16)
    seeds = args.seeds or (4 if q else 20)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        rates = [int(x) for x in (args.rates or ("1,2" if q else "2,4")).split(",")]
        layouts = parse_layouts(args.layouts or ("16x4m2" if q else
                                                 "24x4m2,64x4m2,256x4m2,64x8m2"))
        cfg = base_config(args)
        for count, size, margin in layouts:  # a layout the frame cannot hold fails now
            sample_windows(args.size, args.size, count, size, margin, 0)
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    host_devices()
    scene = prepare(cfg)
    t0 = time.perf_counter()
    images = []
    for seed in (0, 1):
        ref_cfg = cfg.with_render(method="ray", rate=ref_rate, seed=seed)
        cached = reference_cache(args.ref_cache, ref_cfg)
        if cached is not None and cached[0].exists():
            img = np.load(cached[0])
            log(f"# reference seed {seed}: read from {cached[0]}")
        else:
            row, img = run_one(ref_cfg, scene, f"ray {ref_rate}x{ref_rate} seed {seed}", log)
            if cached is not None:
                cached[0].parent.mkdir(parents=True, exist_ok=True)
                np.save(cached[0], img)
                cached[1].write_text(json.dumps(row))
        images.append((f"reference {ref_rate}x{ref_rate} seed {seed}", img))
    for rate in rates:
        _, img = run_one(cfg.with_render(method="cone", rate=rate, coverage="rays5"), scene,
                         f"cone rays5 {rate}x{rate}", log)
        images.append((f"cone {rate}x{rate}", img))
    ref = np.asarray(images[0][1], np.float64)
    result_images = []
    for label, img in images[1:]:
        img = np.asarray(img, np.float64)
        full = error_metrics(ref, img)
        est = window_estimates(ref, img, layouts, seeds)
        per = {}
        for (count, size, margin), (name, e) in zip(layouts, est.items()):
            per[name] = summarise(full, e)
            per[name]["fraction"] = count * size * size / (args.size * args.size)
            per[name]["estimates"] = e
        result_images.append({"label": label, "full": full, "layouts": per})
        log(f"# {label}: whole-frame RMS {full['rms']:.3f}%, FLIP {full['flip']:.4f}")
    commit = git_commit()
    result = {"command": "python -m hairjax.bench.windows " + " ".join(argv or sys.argv[1:]),
              "commit": commit, "date": time.strftime("%Y-%m-%d %H:%M"),
              "scene": cfg.scene.file or f"procedural {cfg.scene.procedural}",
              "size": args.size, "ref_rate": ref_rate, "seeds": seeds,
              "render_seconds": time.perf_counter() - t0, "images": result_images}
    md = markdown(result)
    print(md)
    if args.md:
        Path(args.md).write_text(md)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
