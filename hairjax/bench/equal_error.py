"""Cones against stochastic rays at equal error, on the whole-frame time basis (rule (c)).

    python -m hairjax.bench.equal_error [--scenes straight_real] [--rates 1,2] [--repeats 2]
        [--cones paper,analytic,chord,mask] [--ray-rates 1,2,3,4] [--cache DIR] [--md out.md]
        [--json out.json]
    python -m hairjax.bench.equal_error --quick     # the ci preset's thinned scene, seconds

On table2's window sample and reference frame 0 (the ``--preset``), renders the stochastic rays
at ``--ray-rates`` (default 1-4; seed 2, neither reference frame's) and each cone of ``CONES``
named by ``--cones`` (default the four of ``DEFAULT_CONES``) at ``--rates``; measures each one's
RMS and FLIP on the windows and its whole-frame seconds (the median of ``--repeats`` renders of
the frame's strided sample after one discarded render, ``experiments/frame_time.py``), with the
median of each phase (trace, transmittance, shading), and its work per sample from the window
render's counters (node and segment tests, shadow rays): where a cone's time goes against a
ray's. Rule (c) is the time the rays need for a cone's error, by log-log interpolation between
the ray rates that bracket it (extrapolated from the nearest two where none does, and marked),
over the cone's time: above 1 the cone is ahead.
"""

from __future__ import annotations

import itertools
import math
import statistics
import sys

from hairjax.bench import (
    ROOT,
    log_stderr,
    parse_jobs,
    parse_rates,
    publish,
    repo_path,
    result_header,
    window_args,
    window_errors,
    window_spec,
    windows_runner,
)
from hairjax.errors import ConfigError, HairjaxError
from hairjax.experiments.spec import CONE_VARIANTS

SPEC = ROOT / "configs" / "experiments" / "table2.toml"
RAY_RATES = (1, 2, 3, 4)
RAY_SEED = 2  # reference frames 0 and 1 have seeds 0 and 1
_MASK = {"coverage": "analytic", "cone_points": "chord", "composite": "mask"}
_MASK16 = {**_MASK, "fragments": 16}
# --cones key -> (the row's name, its render settings over the paper cone's)
CONES = {
    "paper": ("paper cone (rays5)", {}),
    "analytic": ("analytic", {"coverage": "analytic"}),
    "chord": ("analytic + chord", {"coverage": "analytic", "cone_points": "chord"}),
    "amask": ("analytic + mask", {"coverage": "analytic", "composite": "mask"}),
    "mask": ("analytic + chord + mask", _MASK),
    # 16 fragments in place of the paper's 8: with the mask, thin hairs (wavy_thin,
    # straight.hair at 1x1) leave background between them that the 9th-16th hairs fill
    "mask16": ("analytic + chord + mask, 16 fragments", _MASK16),
    # no shadow ray from a fragment adding at most 1% to its pixel: the image moves by at most
    # that per skipped fragment (renderer/stages.py::shadow_points)
    "skip": ("analytic + chord + mask, shadow_min_weight 0.01", {**_MASK,
                                                                "shadow_min_weight": 0.01}),
    # the experiments' named cone (``coverage = ["skip16"]`` in a table spec)
    "skip16": ("analytic + chord + mask, 16 fragments, shadow_min_weight 0.01",
               CONE_VARIANTS["skip16"]),
    # one shadow ray per fragment, shared by its points (``render.shadow_per``)
    "shared16": ("analytic + chord + mask, 16 fragments, shadow per fragment",
                 {**_MASK16, "shadow_per": "fragment"}),
    "skipshared16": ("skip16, shadow per fragment",
                     {**CONE_VARIANTS["skip16"], "shadow_per": "fragment"}),
}
DEFAULT_CONES = "paper,analytic,chord,mask"
PHASES = ("trace", "transmittance", "shading")


def ray_time_at(rays, metric: str, error: float) -> tuple[float, bool]:
    """(seconds, extrapolated): the rays' time at ``error`` of ``metric``, interpolating
    log(seconds) linearly in log(error) between the two ray rows that bracket it, or
    extrapolating from the nearest two. ``rays``: rows with "errors" and "seconds", at least
    two, their errors falling as the rate rises."""
    pts = sorted(((math.log(r["errors"][metric]), math.log(r["seconds"])) for r in rays),
                 reverse=True)  # largest error first
    if len(pts) < 2:
        raise ValueError("ray_time_at: needs at least two ray rows")
    x = math.log(error)
    for (x0, y0), (x1, y1) in itertools.pairwise(pts):
        if x1 <= x <= x0:
            return math.exp(y0 + (x - x0) / (x1 - x0) * (y1 - y0)), False
    (x0, y0), (x1, y1) = pts[-2:] if x < pts[-1][0] else pts[:2]
    return math.exp(y0 + (x - x0) / (x1 - x0) * (y1 - y0)), True


def ratios(rows) -> list[dict]:
    """Rule (c) of every cone row, per scene: {metric: (ratio, extrapolated)}."""
    out = []
    for r in rows:
        if r["method"] != "cone":
            continue
        rays = [q for q in rows if q["scene"] == r["scene"] and q["method"] == "ray"]
        rule = {}
        for m in ("flip", "rms"):
            t, extra = ray_time_at(rays, m, r["errors"][m])
            rule[m] = (t / r["seconds"], extra)
        out.append({**r, "rule_c": rule})
    return out


def per_sample(counters: dict, pixels: int, rate: int, trace_s: float,
               frame_pixels: int) -> dict:
    """Work per sample: a window render's (``pixels``) BVH node and segment tests of the trace
    pass, shadow rays and their node and segment tests (``RenderResult.counters``; the light
    grid's walk tests no node), and the whole frame's trace pass ``trace_s`` in microseconds
    per sample of its ``frame_pixels``."""
    spp = rate * rate
    n = pixels * spp
    return {"node_tests": counters["node_tests_per_pixel"] / spp,
            "prim_tests": counters["prim_tests_per_pixel"] / spp,
            "shadow_rays": counters["shadow_rays"] / n,
            "shadow_node_tests": counters["shadow_node_tests"] / n,
            "shadow_prim_tests": counters["shadow_prim_tests"] / n,
            "trace_us": trace_s / (frame_pixels * spp) * 1e6}


def measure(runner, scene: str, rates, *, repeats: int, frame_samples: int, log,
            cones=tuple(CONES), ray_rates=RAY_RATES) -> list[dict]:
    from hairjax.experiments.runner import timed_frame
    from hairjax.renderer import driver

    s = runner.spec
    bvh = s.bvh[0]
    ref = runner.render(scene, bvh, "ray", s.reference_rate, frame=0).image
    prepared = runner.prepared(scene, bvh)
    ids = runner.windows.pixel_ids()
    jobs = [("stochastic rays", "ray", rate, runner.config(scene, bvh, "ray", rate, seed=RAY_SEED))
            for rate in ray_rates]
    for rate in rates:
        paper = runner.config(scene, bvh, "cone", rate, "rays5")
        jobs += [(name, "cone", rate, paper.with_render(**sw) if sw else paper)
                 for name, sw in (CONES[c] for c in cones)]
    rows = []
    for name, method, rate, cfg in jobs:
        res = driver.render(cfg, prepared, pixels=ids)
        errors = window_errors(ref, res.image, runner.windows)
        times = [timed_frame(cfg, prepared, frame_samples, warm_up=i == 0)
                 for i in range(repeats)]
        secs = [t["seconds"] for t in times]
        phases = {p: statistics.median(t["phases"][p] for t in times) for p in PHASES}
        row = {"scene": scene, "method": method, "setting": name, "rate": rate,
               "errors": errors, "seconds": statistics.median(secs), "all_seconds": secs,
               "phases": phases, "per_sample": per_sample(
                   res.counters, len(ids), rate, phases["trace"], s.width * s.height)}
        log(f"# {scene} {rate}x{rate} {name}: RMS {errors['rms']:.3f}% FLIP "
            f"{errors['flip']:.4f}, {row['seconds']:.1f} s / frame")
        rows.append(row)
    runner.release(scene)
    return rows


def markdown(result) -> str:
    lines = [
        "# Cones against stochastic rays at equal error (rule (c), whole-frame times)", "",
        (f"`{result['command']}` at {result['commit']}, {result['date']}, {result['devices']} "
         f"host device(s); windows and reference of {result['spec']} (preset "
         f"{result['preset']}). Seconds: whole frame, median of {result['repeats']}. Rule (c): "
         "the rays' time at the cone's error (log-log interpolation between ray rates) over "
         "the cone's; above 1 the cone is ahead; * extrapolated beyond the rays' rates. "
         "Written by `python -m hairjax.bench.equal_error`."), "",
        ("| scene | setting | rate | RMS % | FLIP | s / frame | trace / transmittance / shading "
         "| at equal FLIP | at equal RMS |"),
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    rule = {(r["scene"], r["setting"], r["rate"]): r["rule_c"] for r in result["ratios"]}

    def cell(c, m):
        return "—" if c is None else f"{c[m][0]:.2f}" + ("*" if c[m][1] else "")

    for r in result["rows"]:
        c = rule.get((r["scene"], r["setting"], r["rate"]))
        ph = r.get("phases")
        split = " / ".join(f"{ph[p]:.1f}" for p in PHASES) if ph else "—"
        lines.append(f"| {r['scene']} | {r['setting']} | {r['rate']}x{r['rate']} | "
                     f"{r['errors']['rms']:.3f} | {r['errors']['flip']:.4f} | "
                     f"{r['seconds']:.1f} | {split} | {cell(c, 'flip')} | {cell(c, 'rms')} |")
    lines += ["", ("Work per sample (the window render's counters) and the trace pass's "
                   "microseconds per sample of the whole frame:"), "",
              ("| scene | setting | rate | node tests | segment tests | shadow rays | shadow "
               "segment tests | trace us |"), "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in result["rows"]:
        ps = r.get("per_sample")
        if not ps:
            continue
        lines.append(f"| {r['scene']} | {r['setting']} | {r['rate']}x{r['rate']} | "
                     f"{ps['node_tests']:.1f} | {ps['prim_tests']:.1f} | "
                     f"{ps['shadow_rays']:.2f} | {ps['shadow_prim_tests']:.1f} | "
                     f"{ps['trace_us']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = window_args(__doc__, SPEC, "straight_real", "1,2", "the ci preset's scene, rate 1")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--cones", default=DEFAULT_CONES, help=f"of {', '.join(CONES)}")
    ap.add_argument("--ray-rates", default=",".join(map(str, RAY_RATES)),
                    help="the stochastic rays' rates the cones' errors are interpolated between")
    args = ap.parse_args(argv)

    log = log_stderr
    try:
        if args.repeats < 1:
            raise ConfigError(f"--repeats {args.repeats}: must be at least 1")
        cones = parse_jobs(args.cones, CONES, "--cones", "cone")
        ray_rates = parse_rates(args.ray_rates, "--ray-rates", 16)
        spec, preset, scenes, rates, frame_samples = window_spec(
            args.spec, args.preset, args.scenes, args.rates, quick=args.quick, quick_rates="1",
            max_rate=8)
    except HairjaxError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    with windows_runner(spec, args.cache, log) as runner:
        rows = []
        for scene in scenes:
            rows += measure(runner, scene, rates, repeats=args.repeats,
                            frame_samples=frame_samples, log=log, cones=cones,
                            ray_rates=ray_rates)
    result = result_header("equal_error", argv, spec=repo_path(args.spec), preset=preset,
                           repeats=args.repeats, rows=rows, ratios=ratios(rows))
    publish(result, markdown(result), args.md, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
