"""Cone tracer vs the stochastic ray-traced reference: render time, RMS error, equivalent rate.

    python -m hairjax.bench.cone [--size 256] [--rates 1-6] [--ref-rate 16] [--json out.json]
    python -m hairjax.bench.cone --quick      # procedural straight, scale 0.05, 64x64,
                                                  # rates 1..3, reference 8x8

The full run renders ``straight.hair`` (``configs/scenes/straight_real.toml``: its camera, lights;
found through $HAIRJAX_DATA or ../shared/data/hair) at --size x --size with the cone
tracer at rates 1x1..6x6 for both coverage modes, and the reference (method "ray", rate 16, same
camera) twice, with seeds 0 and 1.

* RMS: over all pixels and channels of clip(image, 0, 1), in percent of the [0, 1] range,
  against the seed-0 reference.
* Equivalence, two rules, both reported. strict: the cone's RMS to the seed-0 reference is at
  most the reference's own seed-to-seed RMS (seed 0 vs seed 1). Since the cone's RMS contains
  the seed-0 image's noise s once and the seed-to-seed RMS contains it twice (sqrt(2) s), this
  says: the cone's bias is at most one reference's noise. paper: RMS <= --paper-threshold
  (1.5%), about where the paper's Tables 2-3 draw the line (Straight equivalent at 5x5 with
  1.49%; its equivalent rates range over 0.86-1.53%).
* Times: the driver's trace + transmittance + shading seconds (compile excluded, reported
  apart; with --repeat N the fastest of N renders); speedup = reference seconds / cone seconds
  at the lowest equivalent rate; the same ratio of the passes' CPU seconds is reported beside
  it (it moves less with the machine's other load).
* Where the RMS comes from (``runner.error_parts``): "lowpass", the RMS of both images blurred
  by a 4-pixel Gaussian (a method's bias stays in it, the reference's noise does not), and
  "mean %", the mean brightness difference.
* Also: rays5 with the paper's coverage rule off at 2x2, when 2 is among the rates (the rule's
  effect on RMS); ``--tuned-rates`` adds analytic runs with ``--tuned``'s overrides.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

from hairjax.bench import ROOT, host_devices
from hairjax.config import config_from_dict, load_config
from hairjax.errors import ConfigError
from hairjax.experiments.runner import error_parts, rms_percent
from hairjax.renderer.driver import prepare, render


def parse_rates(text):
    if not text.strip():
        return []
    if "-" in text:
        lo, hi = (int(x) for x in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(x) for x in text.split(",")]


def tuned_overrides(cfg, text):
    """'cutoff=exact,fragments=32' -> {'cutoff': 'exact', 'fragments': 32}, validated as
    ``--set render.cutoff=exact`` would be (a bad key or value: one-line ConfigError)."""
    render = cfg.with_render_sets(text, "--tuned").render
    return {k: getattr(render, k)
            for k in (x.partition("=")[0].strip() for x in text.split(",") if x.strip())}


def base_config(args):
    if args.quick:
        return config_from_dict(overrides=args.set, d={
            "name": "bench_cone_quick",
            "scene": {"procedural": "straight", "scale": 0.05},
            "image": {"width": args.size, "height": args.size},
            "render": {"method": "cone", "rate": 2, "bvh": args.bvh},
        })
    cfg = load_config(ROOT / "configs" / "scenes" / "straight_real.toml",
                      [f"image.width={args.size}", f"image.height={args.size}",
                       f'render.bvh="{args.bvh}"', *args.set])
    return cfg


# Render keys the ray tracer never reads: a new cone option must not invalidate the references.
CONE_ONLY_KEYS = ("coverage", "coverage_rule", "shading_points", "cone_points", "composite")


def reference_cache(folder, cfg):
    """(image .npy, row .json) paths of a cached reference render, keyed by its config (a hash
    of ``cfg.to_dict()`` without ``CONE_ONLY_KEYS``), or None without ``--ref-cache``."""
    if not folder:
        return None
    import hashlib

    d = cfg.to_dict()
    d["render"] = {k: v for k, v in d["render"].items() if k not in CONE_ONLY_KEYS}
    key = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode())
    stem = Path(folder) / f"ref_{cfg.render.rate}x{cfg.render.rate}_seed{cfg.render.seed}_" \
        f"{key.hexdigest()[:12]}"
    return stem.with_suffix(".npy"), stem.with_suffix(".json")



def run_one(cfg, scene, label, log, repeat=1, progress=False):
    t0 = time.perf_counter()
    out = render(cfg, scene, progress=progress)
    wall = time.perf_counter() - t0
    tm = out.timings
    for _ in range(repeat - 1):  # the fastest of `repeat` renders (compiled once, then cached)
        again = render(cfg, scene)
        if again.timings["total"] < tm["total"]:
            tm = {**again.timings, "compile": tm["compile"]}
    row = {
        "label": label,
        "method": cfg.render.method,
        "rate": cfg.render.rate,
        "coverage": cfg.render.coverage if cfg.render.method == "cone" else None,
        "coverage_rule": cfg.render.coverage_rule if cfg.render.method == "cone" else None,
        "seed": cfg.render.seed,
        "seconds": tm["total"],
        "cpu_seconds": tm["cpu"],
        "trace": tm["trace"],
        "transmittance": tm["transmittance"],
        "shading": tm["shading"],
        "compile": tm["compile"],
        "wall": wall,
        "node_tests_per_pixel": out.counters["node_tests_per_pixel"],
        "prim_tests_per_pixel": out.counters["prim_tests_per_pixel"],
        "overflow_samples": out.status.fragment_overflow_samples,
        "samples": out.status.samples,
    }
    log(f"# {label}: {tm['total']:.2f} s (+{tm['compile']:.1f} s compile), "
        f"{row['node_tests_per_pixel']:.0f} node / {row['prim_tests_per_pixel']:.1f} prim "
        f"tests per pixel")
    return row, out.image


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="procedural scene, 64x64, rates 1..3, "
                    "reference 8x8")
    ap.add_argument("--size", type=int, default=None, help="image width = height (256; quick 64)")
    ap.add_argument("--rates", default=None, help="cone rates, e.g. 1-6 or 1,2,4 (quick 1-3)")
    ap.add_argument("--ref-rate", type=int, default=None, help="reference rate (16; quick 8)")
    ap.add_argument("--repeat", type=int, default=1, help="renders per run; the fastest is "
                    "reported (the machine's other load makes single timings noisy)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run, e.g. render.memory_budget_mb=512")
    ap.add_argument("--progress", action="store_true", help="per-tile progress bars (stderr)")
    ap.add_argument("--bvh", default="aabb", choices=("aabb", "hybrid"),
                    help="BVH variant (default aabb, the config default)")
    ap.add_argument("--tuned", default="cutoff=exact,fragments=32,at_nodes=16,composite=mask,"
                    "shadow_min_weight=0.01",
                    help="render overrides of the extra analytic runs (beyond the paper)")
    ap.add_argument("--tuned-rates", default="", help="rates of the extra analytic runs, e.g. "
                    "1-3 (default: none)")
    ap.add_argument("--ref-cache", default=None, metavar="DIR",
                    help="keep the reference renders here and reuse them when the config "
                    "matches (they take most of a full run's time)")
    ap.add_argument("--paper-threshold", type=float, default=1.5, metavar="PERCENT",
                    help="the second equivalence rule: RMS at most this")
    ap.add_argument("--json", default=None, help="write all rows and the summary here")
    ap.add_argument("--save-images", default=None, help="folder for .npy images")
    args = ap.parse_args(argv)
    args.size = args.size or (64 if args.quick else 256)
    rates = parse_rates(("1-3" if args.quick else "1-6") if args.rates is None else args.rates)
    ref_rate = args.ref_rate or (8 if args.quick else 16)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        cfg = base_config(args)
        tuned = tuned_overrides(cfg, args.tuned)  # before any render: a typo costs no minutes
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    host_devices()
    t0 = time.perf_counter()
    scene = prepare(cfg)
    log(f"# scene: {scene.num_strands} strands, {scene.bvh['leaves']} segments, "
        f"{scene.bvh['variant']} BVH ({scene.bvh['obb_leaves']} OBB leaves), "
        f"prepared in {time.perf_counter() - t0:.1f} s")
    print(f"# bench_cone {'quick' if args.quick else 'full'}: {cfg.scene.file or 'procedural '}"
          f"{cfg.scene.procedural or ''} scale {cfg.scene.scale:g}, {args.size}x{args.size}, "
          f"{scene.num_strands} strands / {scene.bvh['leaves']} segments, {args.bvh} BVH; "
          f"jax {jax.__version__} {jax.default_backend()} x{len(jax.devices())} python {platform.python_version()} "
          f"{platform.machine()}")

    images = {}
    rows = []
    for seed in (0, 1):
        ref_cfg = cfg.with_render(method="ray", rate=ref_rate, seed=seed)
        cached = reference_cache(args.ref_cache, ref_cfg)
        if cached is not None and cached[0].exists():
            row, img = json.loads(cached[1].read_text()), np.load(cached[0])
            log(f"# {row['label']}: {row['seconds']:.2f} s, read from {cached[0]}")
        else:
            row, img = run_one(ref_cfg, scene, f"ray {ref_rate}x{ref_rate} seed {seed}", log,
                               args.repeat, args.progress)
            if cached is not None:  # the reference is the slow part: keep it for the next run
                cached[0].parent.mkdir(parents=True, exist_ok=True)
                np.save(cached[0], img)
                cached[1].write_text(json.dumps(row))
        rows.append(row)
        images[("ref", seed)] = img
    ref = images[("ref", 0)]
    noise = rms_percent(ref, images[("ref", 1)])
    rows[0]["rms"] = 0.0
    rows[1]["rms"] = noise
    rows[0]["error_parts"] = error_parts(ref, ref)
    rows[1]["error_parts"] = error_parts(images[("ref", 1)], ref)
    ref_seconds = rows[0]["seconds"]

    log(f"# reference seed-to-seed RMS {noise:.3f}%")
    # rate-major, so a run stopped early still has both modes at the low rates
    runs = [(cov, rate, True, {}) for rate in rates for cov in ("rays5", "analytic")]
    if 2 in rates:
        runs.append(("rays5", 2, False, {}))
    runs += [("analytic", rate, True, tuned) for rate in parse_rates(args.tuned_rates)]
    for cov, rate, rule, extra in runs:
        tag = "".join(f" {k}={v}" for k, v in extra.items())
        label = f"cone {cov}{'' if rule else ' rule-off'}{tag} {rate}x{rate}"
        row, img = run_one(cfg.with_render(method="cone", rate=rate, coverage=cov,
                                           coverage_rule=rule, **extra), scene, label, log,
                           args.repeat, args.progress)
        row["rms"] = rms_percent(img, ref)
        row["error_parts"] = error_parts(img, ref)
        row["speedup"] = ref_seconds / max(row["seconds"], 1e-9)
        row["cpu_speedup"] = rows[0].get("cpu_seconds", float("nan")) / max(
            row["cpu_seconds"], 1e-9)
        row["tuned"] = bool(extra)
        log(f"#   RMS {row['rms']:.3f}%, {row['speedup']:.2f}x faster than the reference")
        rows.append(row)
        images[(cov, rate, rule, *extra.values())] = img

    if args.save_images:
        out = Path(args.save_images)
        out.mkdir(parents=True, exist_ok=True)
        for key, img in images.items():
            np.save(out / ("_".join(str(k) for k in key) + ".npy"), img)

    head = (f"{'run':<52}{'seconds':>9}{'compile':>9}{'RMS %':>8}{'lowpass':>9}{'mean %':>8}"
            f"{'vs ref':>8}{'nodes/px':>10}{'prims/px':>10}{'overflow':>10}")
    print(head)
    print("-" * len(head))
    for r in rows:
        sp = f"{r['speedup']:.2f}x" if "speedup" in r else "-"
        ep = r["error_parts"]
        print(f"{r['label']:<52}{r['seconds']:>9.2f}{r['compile']:>9.1f}{r['rms']:>8.3f}"
              f"{ep['lowpass']:>9.3f}{sum(ep['mean']) / len(ep['mean']):>+8.3f}"
              f"{sp:>8}{r['node_tests_per_pixel']:>10.0f}{r['prim_tests_per_pixel']:>10.1f}"
              f"{r['overflow_samples']:>10}")
    print(f"# lowpass: RMS % of both images blurred by a {ep['sigma']:g}-pixel Gaussian (noise "
          "averages out, bias stays); mean %: mean brightness difference (negative: darker)")
    rules = {"strict": noise, "paper": args.paper_threshold}
    summary = {"reference_seed_to_seed_rms": noise, "reference_seconds": ref_seconds,
               "reference_cpu_seconds": rows[0].get("cpu_seconds"),
               "rules": {"strict": "RMS(cone, ref seed 0) <= RMS(ref seed 0, ref seed 1) = "
                         f"{noise:.3f}%",
                         "paper": f"RMS(cone, ref seed 0) <= {args.paper_threshold:g}%"}}
    print(f"# equivalence, strict: RMS(cone, reference seed 0) <= the reference's seed-to-seed "
          f"RMS = {noise:.3f}%; paper: RMS <= {args.paper_threshold:g}% (the RMS at which the "
          f"paper's Tables 2-3 call its Straight scene equivalent, 5x5: 1.49%)")
    groups = [(cov, lambda r, c=cov: r.get("coverage") == c and r["coverage_rule"]
               and not r["tuned"]) for cov in ("rays5", "analytic")]
    if any(r.get("tuned") for r in rows):
        groups.append(("analytic_tuned", lambda r: bool(r.get("tuned"))))
    for name, pick in groups:
        runs = [r for r in rows if pick(r)]
        if not runs:
            continue
        summary[name] = {}
        for rule, limit in rules.items():
            eq = [r for r in runs if r["rms"] <= limit]
            best = min(eq, key=lambda r: r["rate"]) if eq else None
            summary[name][rule] = None if best is None else {
                k: best[k] for k in ("rate", "rms", "seconds", "speedup", "cpu_seconds",
                                     "cpu_speedup")}
            if best is None:
                closest = min(runs, key=lambda r: r["rms"])
                print(f"# {name}, {rule}: no rate is equivalent (lowest RMS "
                      f"{closest['rms']:.3f}% at {closest['rate']}x{closest['rate']})")
            else:
                print(f"# {name}, {rule}: lowest equivalent rate {best['rate']}x{best['rate']} "
                      f"(RMS {best['rms']:.3f}%), {best['seconds']:.2f} s vs reference "
                      f"{ref_seconds:.2f} s: speedup {best['speedup']:.2f}x (CPU time "
                      f"{best['cpu_speedup']:.2f}x)")
    if "analytic_tuned" in summary:
        summary["analytic_tuned"]["overrides"] = tuned
    on = next((r for r in rows if r.get("coverage") == "rays5" and r["rate"] == 2
               and r["coverage_rule"] and not r["tuned"]), None)
    off = next((r for r in rows if r.get("coverage") == "rays5" and r["rate"] == 2
                and r["coverage_rule"] is False), None)
    if on and off:
        summary["coverage_rule_2x2"] = {"on": on["rms"], "off": off["rms"]}
        print(f"# coverage rule at 2x2 (rays5): RMS {on['rms']:.3f}% with, {off['rms']:.3f}% "
              f"without")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "summary": summary,
                                               "config": cfg.to_dict()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
