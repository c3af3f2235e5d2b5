"""Where the cone's error comes from: each approximation swapped for its exact counterpart.

    python -m hairjax.bench.cone_budget [--scenes straight_real,curly,wavy_thin] [--rates 1,2,4]
        [--md out.md] [--json out.json] [--cache DIR] [--no-times] [--images maps.npz]
    python -m hairjax.bench.cone_budget --quick     # the ci preset's thinned scene, seconds
    python -m hairjax.bench.cone_budget --draw maps.npz --scenes straight_real --rates 2 \
        --out flip.png    # FLIP maps of --images' renders: each setting beside the paper cone

A cone carries approximations a stochastic ray does not. Starting from the paper's cone (rays5,
AT composite, the paper's cut-off, 8 fragments and 8 AT nodes, spiral shading points), each
component is swapped alone for the exact counterpart the renderer has (``SWAPS``), and then all
of them together; the drop of the cone's RMS and FLIP against reference frame 0 (stochastic
16x16, on table2's window sample of the preset) is that component's share. The reference's own
distance to a second reference frame is the floor no cone can go below. With times (default),
every render is also timed on the whole frame's strided sample (``experiments/frame_time.py``),
so each swap's cost is a whole-frame time beside the paper cone's.

Two approximations have no exact counterpart in the renderer yet and are not swapped: the few
stored shading points of a fragment in place of the shading integral over its footprint, and
one shadow ray per shading point in place of one per sample. Their share is part of what is
left when everything else is exact.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from hairjax.bench import (
    ROOT,
    log_stderr,
    publish,
    repo_path,
    result_header,
    window_args,
    window_errors,
    window_spec,
    windows_runner,
)
from hairjax.errors import ConfigError, HairjaxError
from hairjax.experiments.metrics import error_metrics
from hairjax.experiments.runner import Runner, timed_frame
from hairjax.renderer import driver

SPEC = ROOT / "configs" / "experiments" / "table2.toml"

# component -> (what the paper's cone does, render settings of the exact counterpart, the
# component whose exact counterpart it needs). The chord's shading points exist only with the
# analytic coverage (``traverse/cone.py``), so that swap is measured on top of the exact
# coverage and its share is the error it removes from that render's.
SWAPS = {
    "coverage": ("5-ray area estimate", {"coverage": "analytic"}, None),
    "coverage rule": ("coverage <= 0.3 dropped", {"coverage_rule": False}, None),
    "visibility": ("coverage as AT alpha", {"composite": "mask"}, None),
    "fragment list": ("paper cut-off, 8 fragments, 8 AT nodes",
                      {"cutoff": "exact", "fragments": 32, "at_nodes": 32}, None),
    "shading points": ("spiral rays' hits", {"cone_points": "chord"}, "coverage"),
}
EXACT = {k: v for _, (_, s, _) in SWAPS.items() for k, v in s.items()}


def swap_settings(component: str) -> dict:
    """The render settings of ``component`` exact, with those of the swap it needs."""
    _, own, base = SWAPS[component]
    return {**(swap_settings(base) if base else {}), **own}


def all_but(component: str) -> dict:
    """Every swap exact except ``component`` and the swaps that need it."""
    drop = {c for c, (_, _, b) in SWAPS.items() if c == component or b == component}
    return {k: v for c in SWAPS if c not in drop for k, v in SWAPS[c][1].items()}


def settings() -> list[tuple[str, dict]]:
    """(name, swap) of one rate's renders: the paper cone, each swap, all, all but each."""
    out = [("paper cone (rays5)", {})]
    out += [(f"{c} exact", swap_settings(c)) for c in SWAPS]
    out.append(("all exact", EXACT))
    out += [(f"all exact but {c}", all_but(c)) for c in SWAPS]
    return out


def baseline(setting: str) -> str:
    """The row a setting's share is measured from: the paper cone, or for a swap that needs
    another, that other swap's row."""
    c = setting.removesuffix(" exact")
    base = SWAPS[c][2] if c in SWAPS else None
    return f"{base} exact" if base else "paper cone (rays5)"


def measure(runner: Runner, scene: str, rates, *, times: bool, frame_samples: int, log,
            images=None):
    """Rows of one scene: per rate, the paper cone, each swap, all swaps; and the floor.
    ``images``, a dict, collects each render's window mosaic [H, W, 3] under
    "scene/rate/setting" (rate 0: the references), for FLIP maps drawn afterwards."""
    s = runner.spec
    bvh = s.bvh[0]
    refs = [runner.render(scene, bvh, "ray", s.reference_rate, frame=i) for i in range(2)]
    ref = refs[0].image
    if images is not None:
        for i, r in enumerate(refs):
            images[f"{scene}/0/reference frame {i}"] = np.asarray(r.image, np.float32)
    floor = error_metrics(ref, refs[1].image, runner.windows)
    prepared = runner.prepared(scene, bvh)
    ids = runner.windows.pixel_ids()
    rows = [{"scene": scene, "rate": None, "setting": "reference frame 1 (floor)",
             "errors": floor, "seconds": refs[1].seconds if times else None}]
    for rate in rates:
        paper = runner.config(scene, bvh, "cone", rate, "rays5")
        for name, swap in settings():
            cfg = paper.with_render(**swap) if swap else paper
            res = driver.render(cfg, prepared, pixels=ids)
            if images is not None:
                images[f"{scene}/{rate}/{name}"] = np.asarray(runner.windows.mosaic(res.image),
                                                              np.float32)
            row = {"scene": scene, "rate": rate, "setting": name, "swap": swap,
                   "errors": window_errors(ref, res.image, runner.windows), "seconds": None}
            if times:
                row["frame_time"] = timed_frame(cfg, prepared, frame_samples)
                row["seconds"] = row["frame_time"]["seconds"]
            log(f"# {scene} {rate}x{rate} {name}: RMS {row['errors']['rms']:.3f}% FLIP "
                f"{row['errors']['flip']:.4f}" + (f", {row['seconds']:.1f} s / frame"
                                                   if times else ""))
            rows.append(row)
    runner.release(scene)
    return rows


def shares(rows) -> list[dict]:
    """Per scene and rate, each component's share: its baseline's error (the paper cone's, see
    ``baseline``) minus the error with that component exact, over the paper cone's error above
    the floor (RMS and FLIP). An "all exact but X" row's share is the error X adds to the
    all-exact render's, over the same. Cost is over the paper cone's seconds."""
    out = []
    floor = {r["scene"]: r["errors"] for r in rows if r["rate"] is None}
    for r in rows:
        if r["rate"] is None or r["setting"] == "paper cone (rays5)":
            continue
        paper = next(p for p in rows if p["scene"] == r["scene"] and p["rate"] == r["rate"]
                     and p["setting"] == "paper cone (rays5)")
        base = next(p for p in rows if p["scene"] == r["scene"] and p["rate"] == r["rate"]
                    and p["setting"] == baseline(r["setting"]))
        exact = next((p for p in rows if p["scene"] == r["scene"] and p["rate"] == r["rate"]
                      and p["setting"] == "all exact"), None)
        d = {}
        for m in ("rms", "flip"):
            above = paper["errors"][m] - floor[r["scene"]][m]
            if r["setting"].startswith("all exact but "):
                # the error the component adds when everything else is exact
                d[m] = ((r["errors"][m] - exact["errors"][m]) / above
                        if above > 0 and exact else None)
            else:
                d[m] = (base["errors"][m] - r["errors"][m]) / above if above > 0 else None
        cost = (r["seconds"] / paper["seconds"] if r["seconds"] and paper["seconds"]
                else None)
        out.append({"scene": r["scene"], "rate": r["rate"], "setting": r["setting"],
                    "share": d, "cost": cost})
    return out


def markdown(result) -> str:
    lines = [
        "# The cone's error budget: each approximation swapped for its exact counterpart",
        "",
        (f"`{result['command']}` at {result['commit']}, {result['date']}, {result['devices']} "
         f"host device(s); windows and reference of {result['spec']} (preset "
         f"{result['preset']}). Errors against reference frame 0 over the counted pixels; "
         "share = (baseline's error - error with the swap) / (paper cone's error - the "
         "floor, reference frame 1's error), the baseline being the paper cone, or the swap a "
         "swap needs; cost = whole-frame seconds over the paper cone's "
         "(`experiments/frame_time.py`). Written by `python -m hairjax.bench.cone_budget`."),
        "",
        "| component | the paper's cone | exact counterpart |",
        "|---|---|---|",
    ]
    for k, (paper, swap, base) in SWAPS.items():
        lines.append(f"| {k} | {paper} | {', '.join(f'`{a} = {b!r}`' for a, b in swap.items())}"
                     + (f" (on top of {base} exact)" if base else "") + " |")
    lines += ["", ("| scene | rate | setting | RMS % | FLIP | RMS share | FLIP share | "
                   "s / frame | cost |"), "|---|---:|---|---:|---:|---:|---:|---:|---:|"]
    sh = {(s["scene"], s["rate"], s["setting"]): s for s in result["shares"]}

    def pct(v):
        return "—" if v is None else f"{100 * v:.0f}%"

    for r in result["rows"]:
        s = sh.get((r["scene"], r["rate"], r["setting"]), {"share": {}, "cost": None})
        rate = "—" if r["rate"] is None else f"{r['rate']}x{r['rate']}"
        sec = "—" if r["seconds"] is None else f"{r['seconds']:.1f}"
        cost = "—" if s["cost"] is None else f"{s['cost']:.2f}x"
        lines.append(f"| {r['scene']} | {rate} | {r['setting']} | {r['errors']['rms']:.3f} | "
                     f"{r['errors']['flip']:.4f} | {pct(s['share'].get('rms'))} | "
                     f"{pct(s['share'].get('flip'))} | {sec} | {cost} |")
    return "\n".join(lines) + "\n"


DRAWN = ("paper cone (rays5)", "coverage exact", "shading points exact", "all exact")


def draw_maps(images: dict, wins, scene: str, rate: int, out, settings=DRAWN) -> Path:
    """A PNG of the reference's window mosaic and each setting's FLIP map against it (one
    colour scale, 0 to the largest value drawn), from ``--images``' arrays. Raises
    ConfigError naming a render the arrays do not hold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hairjax.experiments.metrics import flip_map

    def get(key):
        if key not in images:
            raise ConfigError(f"--draw: no render {key!r} among the images (rendered: "
                              f"{', '.join(sorted(images))})")
        return np.asarray(images[key], np.float32)

    ref = get(f"{scene}/0/reference frame 0")
    maps = [(name, flip_map(ref, get(f"{scene}/{rate}/{name}"), wins)) for name in settings]
    top = max(float(m.max()) for _, m in maps) or 1.0
    fig, axes = plt.subplots(1, len(maps) + 1, figsize=(3.2 * (len(maps) + 1), 3.6))
    axes[0].imshow(np.clip(ref, 0.0, 1.0) ** (1 / 2.2))
    axes[0].set_title(f"{scene}: reference", fontsize=9)
    for ax, (name, m) in zip(axes[1:], maps, strict=True):
        im = ax.imshow(m, cmap="magma", vmin=0.0, vmax=top)
        ax.set_title(f"{rate}x{rate} {name}\nmean FLIP {m.mean():.4f}", fontsize=9)
    for ax in axes:
        ax.set_axis_off()
    fig.colorbar(im, ax=list(axes), shrink=0.8, label="FLIP")
    out = Path(out)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def main(argv=None) -> int:
    ap = window_args(__doc__, SPEC, "straight_real,curly,wavy_thin", "1,2,4",
                     "the ci preset's scene, rates 1,2")
    ap.add_argument("--no-times", action="store_true", help="errors only: no whole-frame times")
    ap.add_argument("--images", default=None, help="an .npz of every render's window mosaic")
    ap.add_argument("--draw", default=None, help="draw FLIP maps from an --images .npz (first "
                    "of --scenes, first of --rates) into --out, and render nothing")
    ap.add_argument("--out", default="cone_budget_flip.png", help="--draw's PNG")
    args = ap.parse_args(argv)

    log = log_stderr
    try:
        spec, preset, scenes, rates, frame_samples = window_spec(
            args.spec, args.preset, args.scenes, args.rates, quick=args.quick,
            quick_rates="1,2", max_rate=16)
        if args.draw:
            from hairjax.experiments.windows import spec_windows

            try:
                with np.load(args.draw) as z:
                    images = {k: z[k] for k in z.files}
            except (OSError, ValueError) as e:
                raise ConfigError(f"--draw {args.draw}: cannot read: {e}") from None
            out = draw_maps(images, spec_windows(spec), scenes[0], rates[0], args.out)
            print(f"wrote {out}", file=sys.stderr)
            return 0
    except HairjaxError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    with windows_runner(spec, args.cache, log) as runner:
        rows, images = [], ({} if args.images else None)
        for scene in scenes:
            rows += measure(runner, scene, rates, times=not args.no_times,
                            frame_samples=frame_samples, log=log, images=images)
    if args.images:
        np.savez_compressed(args.images, **images)
    result = result_header("cone_budget", argv, spec=repo_path(args.spec), preset=preset,
                           rows=rows, shares=shares(rows))
    publish(result, markdown(result), args.md, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
