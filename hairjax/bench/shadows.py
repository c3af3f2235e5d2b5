"""Shadow rays vs the volumetric shadow map (render.shadows): RMS cost and transmittance speedup.

    python -m hairjax.bench.shadows [--size 128] [--method cone] [--rate 2]
                                        [--grids 64,128,256] [--ref-rate 16] [--repeat 1]
    python -m hairjax.bench.shadows --quick   # procedural straight, scale 0.05, 48x48,
                                                  # grids 32,64, reference 8x8

The full run renders ``straight.hair`` (``configs/scenes/straight_real.toml``: its camera, two
directional lights, AABB BVH) at --size x --size with the given method and rate, once with
shadow rays (the paper's method) and once per grid size with ``shadows = "volume"``, all in one
process on one prepared scene, so the time ratios hold on a shared, noisy machine.

* RMS: over all pixels and channels of clip(image, 0, 1), in percent of the [0, 1] range:
  volume against the ray-shadow render of the same method and rate (the cost of the map
  alone), and, with --ref-rate R > 0, every render against the stochastic R x R ray-traced
  reference with ray shadows (what each costs against ground truth; the reference's own
  seed-to-seed RMS is its noise floor).
* Times: the driver's per-pass seconds (compile excluded; the map's build counts as
  transmittance); speedups = ray-shadow seconds / volume seconds for the transmittance pass
  and for transmittance + shading (the paper's "shading" share, Table 4). With --repeat N the
  fastest of N renders.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax

from hairjax.bench import ROOT
from hairjax.config import config_from_dict, load_config
from hairjax.errors import ConfigError
from hairjax.experiments.runner import rms_percent
from hairjax.renderer.driver import prepare, render


def base_config(args):
    if args.quick:
        return config_from_dict(overrides=args.set, d={
            "name": "bench_shadows_quick",
            "scene": {"procedural": "straight", "scale": 0.05},
            "image": {"width": args.size, "height": args.size},
            "render": {"method": args.method, "rate": args.rate},
        })
    return load_config(ROOT / "configs" / "scenes" / "straight_real.toml",
                       [f"image.width={args.size}", f"image.height={args.size}",
                        f'render.method="{args.method}"', f"render.rate={args.rate}", *args.set])



def run_one(cfg, scene, label, log, repeat):
    out = render(cfg, scene)
    tm = out.timings
    for _ in range(repeat - 1):  # the fastest of `repeat` (compiled once, then cached)
        again = render(cfg, scene)
        if again.timings["total"] < tm["total"]:
            tm = {**again.timings, "compile": tm["compile"]}
    r = cfg.render
    row = {"label": label, "method": r.method, "rate": r.rate, "shadows": r.shadows,
           "grid": r.shadow_grid if r.shadows == "volume" else None,
           "trace": tm["trace"], "transmittance": tm["transmittance"], "shading": tm["shading"],
           "total": tm["total"], "compile": tm["compile"],
           "shadow_rays": out.counters["shadow_rays"],
           "volume_build": out.shadows["build"],
           "volume_mib": out.shadows["bytes"] / 2**20}
    log(f"# {label}: trace {tm['trace']:.2f} s, transmittance {tm['transmittance']:.2f} s, "
        f"shading {tm['shading']:.2f} s (+{tm['compile']:.1f} s compile)")
    return row, out.image


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="procedural scene, 48x48, grids 32,64, "
                    "reference 8x8")
    ap.add_argument("--size", type=int, default=None, help="image width = height (128; quick 48)")
    ap.add_argument("--method", default="cone", choices=("ray", "cone"))
    ap.add_argument("--rate", type=int, default=2)
    ap.add_argument("--grids", default=None, help="shadow_grid sizes (64,128,256; quick 32,64)")
    ap.add_argument("--ref-rate", type=int, default=None, help="ray-traced reference rate with "
                    "ray shadows, 0 = none (16; quick 8)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run")
    ap.add_argument("--json", default=None, help="write all rows here")
    args = ap.parse_args(argv)
    args.size = args.size or (48 if args.quick else 128)
    grids = [int(g) for g in (args.grids or ("32,64" if args.quick else "64,128,256")).split(",")]
    ref_rate = args.ref_rate if args.ref_rate is not None else (8 if args.quick else 16)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        cfg = base_config(args)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    scene = prepare(cfg)
    log(f"# scene: {scene.num_strands} strands, {scene.bvh['leaves']} segments, prepared in "
        f"{time.perf_counter() - t0:.1f} s")
    print(f"# bench_shadows {'quick' if args.quick else 'full'}: "
          f"{cfg.scene.file or 'procedural ' + str(cfg.scene.procedural)} scale "
          f"{cfg.scene.scale:g}, {args.size}x{args.size}, {args.method} {args.rate}x{args.rate}, "
          f"{scene.bvh['leaves']} segments, {len(cfg.lights)} lights; jax {jax.__version__} "
          f"{jax.default_backend()} python {platform.python_version()} {platform.machine()}")

    rows, images = [], {}
    row, images["rays"] = run_one(cfg, scene, f"{args.method} {args.rate}x{args.rate} rays",
                                  log, args.repeat)
    rows.append(row)
    for g in grids:
        row, images[g] = run_one(cfg.with_render(shadows="volume", shadow_grid=g), scene,
                                 f"{args.method} {args.rate}x{args.rate} volume {g}", log,
                                 args.repeat)
        row["rms_vs_rays"] = rms_percent(images[g], images["rays"])
        rows.append(row)
    base = rows[0]
    for row in rows:
        row["speedup_transmittance"] = base["transmittance"] / max(row["transmittance"], 1e-9)
        row["speedup_shading"] = (base["transmittance"] + base["shading"]) / max(
            row["transmittance"] + row["shading"], 1e-9)
        row["speedup_total"] = base["total"] / max(row["total"], 1e-9)

    noise = None
    if ref_rate:
        refs, ref_rows = [], []
        for seed in (0, 1):
            rc = cfg.with_render(method="ray", rate=ref_rate, seed=seed, shadows="rays")
            r, img = run_one(rc, scene, f"ray {ref_rate}x{ref_rate} rays seed {seed}", log, 1)
            refs.append(img)
            ref_rows.append(r)
        noise = rms_percent(refs[0], refs[1])
        for row, key in zip(rows, ["rays", *grids], strict=True):
            row["rms_vs_ref"] = rms_percent(images[key], refs[0])
        # the map under the reference itself: its cost without the cone's
        g = grids[len(grids) // 2]
        rv, img_v = run_one(cfg.with_render(method="ray", rate=ref_rate, shadows="volume",
                                            shadow_grid=g), scene,
                            f"ray {ref_rate}x{ref_rate} volume {g}", log, 1)
        r0 = ref_rows[0]
        r0["rms_vs_ref"] = 0.0
        rv["rms_vs_ref"] = rv["rms_vs_rays"] = rms_percent(img_v, refs[0])
        rv["speedup_transmittance"] = r0["transmittance"] / max(rv["transmittance"], 1e-9)
        rv["speedup_shading"] = (r0["transmittance"] + r0["shading"]) / max(
            rv["transmittance"] + rv["shading"], 1e-9)
        rows += [r0, rv]

    head = (f"{'run':<30}{'RMS vs rays %':>14}{'RMS vs ref %':>13}{'transm s':>10}"
            f"{'shading s':>10}{'trace s':>9}{'x transm':>9}{'x tr+sh':>9}{'map MiB':>8}")
    print(head)
    for row in rows:
        def fmt(k, w, p=3, row=row):
            return f"{row[k]:>{w}.{p}f}" if row.get(k) is not None else " " * (w - 1) + "-"

        print(f"{row['label']:<30}{fmt('rms_vs_rays', 14)}{fmt('rms_vs_ref', 13)}"
              f"{fmt('transmittance', 10, 2)}{fmt('shading', 10, 2)}{fmt('trace', 9, 2)}"
              f"{fmt('speedup_transmittance', 9, 1)}{fmt('speedup_shading', 9, 1)}"
              f"{fmt('volume_mib', 8, 1)}")
    if noise is not None:
        print(f"# reference {ref_rate}x{ref_rate} seed-to-seed RMS {noise:.3f}% (its noise floor)")
    print("# RMS vs rays: volume against the ray-shadow render of the same method and rate; "
          "x transm / x tr+sh: ray-shadow seconds / these seconds (build included)")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "ref_noise": noise,
                                               "argv": sys.argv[1:]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
