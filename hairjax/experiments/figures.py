"""The paper's Figures 2-10 and the error-against-run-time plot, from a results folder.

``make_figures(results_dir)`` reads every ``tableN.json`` there (and the EXRs their renders
name in the render cache) and draws what they support, each as PNG and PDF:

- ``fig6_rms_vs_rate``: cone RMS against the rate, per scene (table2/3), ours beside the paper's;
- ``fig7_speedup_vs_spp``: reference time over cone time against samples per pixel (table2/3);
- ``fig8_speedup_at_equivalence``: that speedup at the lowest equivalent rate, per scene;
- ``error_vs_time``: RMS against reference frame 0 against the tables' times, stochastic rays
  at every rate rendered, every cone variant at every rate and the reference's other frames,
  per scene, with the Pareto front (table2/3);
- ``fig9_tests`` / ``fig10_tests``: per-pixel primitive (ray/cone-cylinder) tests per sample,
  AABB vs hybrid, rays vs cones, in the paper's colour bins (table6, or table5);
- ``detail_SCENE``: the cone images at each rate, the reference, |cone - reference| x 5
  (linear, clipped) and the FLIP error map, a ``figure_pixels.DETAIL_CROP``-pixel crop with
  its pixels repeated (no smoothing), as Figures 2-5 (table2/3); on a window sample, a centred
  ``detail_size`` crop of the full frame rendered when the figures are drawn (the render
  cache serves a re-run), since the windows are no contiguous part of it;
- ``fig1_scenes``: a whole ``figure1_size``-square frame of each scene by the cone at its
  equivalent rate (rendered when the figures are drawn; the render cache serves a re-run).

Speedups (Figures 7, 8) are against the stochastic reference's median time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hairjax.experiments import paper_numbers as paper
from hairjax.experiments.spec import PAPER_ROWS

__all__ = ["make_figures"]

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load_results(results_dir) -> dict:
    out = {}
    for p in sorted(Path(results_dir).glob("table*.json")):
        try:
            d = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(d, dict) and d.get("table"):
            out[d["table"]] = d
    return out


def _save(fig, figures_dir: Path, name: str, written: list) -> None:
    figures_dir.mkdir(parents=True, exist_ok=True)
    for ext in ("png", "pdf"):
        p = figures_dir / f"{name}.{ext}"
        fig.savefig(p, dpi=130, bbox_inches="tight")
        written.append(p)
    _plt().close(fig)


def _sweep_rows(results: dict) -> dict:
    """scene -> merged table2/3 row: reference, cones by (rate, coverage), equivalent rate."""
    rows: dict = {}
    for t in ("table2", "table3"):
        for row in results.get(t, {}).get("rows", []):
            m = rows.setdefault(row["scene"], {"cones": {}, "equivalent_rate": None})
            m["reference"] = row["reference"]
            for c in row["cones"]:
                m["cones"][(c["rate"], c["coverage"])] = c
            if row["equivalent_rate"] is not None:
                eq = m["equivalent_rate"]
                m["equivalent_rate"] = min(eq, row["equivalent_rate"]) if eq else row[
                    "equivalent_rate"]
    return rows


def _primary(results: dict) -> str:
    for t in ("table2", "table3"):
        if t in results:
            return results[t]["spec"]["coverage"][0]
    return "rays5"


def _label(scene: str) -> str:
    return PAPER_ROWS.get(scene, scene)


def fig_rms_speedup(results, figures_dir, written, cache) -> None:
    rows = _sweep_rows(results)
    if not rows:
        return
    plt = _plt()
    cov = _primary(results)
    res0 = next(iter(results.values()))
    band = estimate_band(res0["spec"])
    for name, ylabel, value, paper_value, xs in (
        ("fig6_rms_vs_rate", "RMS error (%)", lambda c, ref: c["rms"],
         lambda row, r: paper.CONE[row][r][1], "rate"),
        ("fig7_speedup_vs_spp", "speedup over the reference",
         lambda c, ref: ref["median_seconds"] / max(c["median_seconds"], 1e-12),
         lambda row, r: paper.speedup(row, r), "spp"),
    ):
        fig, (ax, axp) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
        for scene, row in rows.items():
            cones = sorted((r, c) for (r, cv), c in row["cones"].items() if cv == cov)
            x = [r if xs == "rate" else r * r for r, _ in cones]
            y = [value(c, row["reference"]) for _, c in cones]
            if xs == "spp":  # the spread: the reference frames' and the timing runs' ranges
                lo, hi = zip(*(_speedup_range(c, row["reference"]) for _, c in cones))
                line = ax.errorbar(x, y, yerr=[np.subtract(y, lo), np.subtract(hi, y)],
                                   fmt="o-", capsize=2, label=scene)
                if band:  # and, fainter, that widened by the whole-frame estimate's error
                    blo, bhi = zip(*(_banded(a, b, band) for a, b in zip(lo, hi)))
                    ax.errorbar(x, y, yerr=[np.subtract(y, blo), np.subtract(bhi, y)], fmt="none",
                                elinewidth=4, alpha=0.25, color=line.lines[0].get_color())
            else:
                ax.plot(x, y, "o-", label=scene)
        for prow in paper.ROWS:
            rs = sorted(paper.CONE[prow])
            axp.plot([r if xs == "rate" else r * r for r in rs], [paper_value(prow, r) for r in rs],
                     "s--", label=prow)
        ours_title = f"ours ({res0['preset']})" + (
            f"; times: {_time_label(res0['spec'])}" if xs == "spp" else "")
        if xs == "spp":
            ours_title += ("\nbars: range over the reference frames' and cone runs' times"
                           + (f"; faint: also +-{100 * band:.0f}%, the estimate's largest error "
                              "against whole-frame renders" if band else ""))
        for a, title in ((ax, ours_title), (axp, "paper (GTX 780 Ti, 1024x1024)")):
            a.set_xlabel("super-sampling rate N (NxN)" if xs == "rate" else "samples per pixel")
            a.set_ylabel(ylabel)
            a.set_title(title)
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
            a.xaxis.get_major_locator().set_params(integer=True)
        _save(fig, figures_dir, name, written)


def fig_speedup_at_equivalence(results, figures_dir, written, cache) -> None:
    rows = _sweep_rows(results)
    if not rows:
        return
    plt = _plt()
    cov = _primary(results)
    scenes = list(rows)
    res = next(results[t] for t in ("table2", "table3") if t in results)
    band = estimate_band(res["spec"])
    ours, err, berr = [], [], []
    for s in scenes:
        eq = rows[s]["equivalent_rate"]
        c = rows[s]["cones"].get((eq, cov)) if eq else None
        ours.append(rows[s]["reference"]["median_seconds"] / c["median_seconds"] if c else
                    np.nan)
        lo, hi = _speedup_range(c, rows[s]["reference"]) if c else (np.nan, np.nan)
        err.append((ours[-1] - lo, hi - ours[-1]))
        blo, bhi = _banded(lo, hi, band)
        berr.append((ours[-1] - blo, bhi - ours[-1]))
    theirs = [paper.speedup_at_equivalence(_label(s)) if _label(s) in paper.CONE else np.nan
              for s in scenes]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    x = np.arange(len(scenes))
    ax.bar(x - 0.2, ours, 0.4, yerr=np.transpose(err), capsize=3,
           label="ours (range: reference frames' and cone runs' times)")
    if band:
        ax.errorbar(x - 0.2, ours, yerr=np.transpose(berr), fmt="none", elinewidth=5,
                    alpha=0.25, color="k", label=f"also +-{100 * band:.0f}% on each time: "
                    "the whole-frame estimate's largest error")
    ax.bar(x + 0.2, theirs, 0.4, label="paper")
    for i, s in enumerate(scenes):
        eq = rows[s]["equivalent_rate"]
        ax.annotate(f"{eq}x{eq}" if eq else "none", (x[i] - 0.2, 0 if np.isnan(ours[i])
                                                     else ours[i]), ha="center", va="bottom",
                    fontsize=7)
    ax.set_xticks(x, [_label(s) for s in scenes], rotation=20)
    ax.set_ylabel("speedup at the equivalent rate")
    rr = res["spec"]["reference_rate"]
    ax.set_title(f"against the stochastic {rr}x{rr} reference's median time "
                 f"({res['spec']['repeats']} frames); equivalence: {res['equivalence_rule']}\n"
                 f"times: {_time_label(res['spec'])}", fontsize=7)
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    _save(fig, figures_dir, "fig8_speedup_at_equivalence", written)


# The whole-frame estimate's check against renders of every pixel (bench frame_time)
FRAME_TIME_CHECK = Path(__file__).resolve().parents[2] / "experiments" / "results" / "bench" \
    / "frame_time.json"


def estimate_band(spec: dict, path: Path = FRAME_TIME_CHECK) -> float | None:
    """The largest relative error of the whole-frame time estimate measured against renders
    of every pixel (``python -m hairjax.bench.frame_time``'s JSON), when the tables' times are
    such estimates and that check is at hand; else None."""
    if not (spec.get("windows") and spec.get("frame_samples")):
        return None
    try:
        rows = json.loads(Path(path).read_text())["rows"]
        return max(abs(float(r["ratio"]) - 1.0) for r in rows)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _banded(lo: float, hi: float, band: float | None) -> tuple[float, float]:
    """A speedup's range widened by the estimate's error on both of its times."""
    if not band:
        return lo, hi
    return lo * (1 - band) / (1 + band), hi * (1 + band) / (1 - band)


def _speedup_range(cone: dict, ref: dict) -> tuple[float, float]:
    """The reference-over-cone speedup's range over the reference frames' and the cone's
    timing runs' times: (fastest reference / slowest cone, slowest reference / fastest cone)."""
    return (ref["min_seconds"] / max(cone["max_seconds"], 1e-12),
            ref["max_seconds"] / max(cone["min_seconds"], 1e-12))


def _pareto(points):
    best, front = np.inf, []
    for t, e in sorted(points):
        if e < best:
            best = e
            front.append((t, e))
    return front


def fig_error_vs_time(results, figures_dir, written, cache) -> None:
    """RMS against reference frame 0 (the basis of the paper rule's 1.5% line) against the
    tables' times: stochastic rays at every rate, each cone variant at every rate, and the
    reference's other frames, per scene, with the Pareto front."""
    pts = [p for t in ("table2", "table3") for p in results.get(t, {}).get("points", [])]
    if not pts:
        return
    plt = _plt()
    spec = next(results[t]["spec"] for t in ("table2", "table3") if t in results)
    scenes = list(dict.fromkeys(p["scene"] for p in pts))
    n = len(scenes)
    cols = min(3, n)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(4.2 * cols, 3.6 * (
        (n + cols - 1) // cols)), squeeze=False, layout="constrained")
    for ax, scene in zip(axes.flat, scenes):
        mine = {(p["method"], p["coverage"], p["rate"]): p
                for p in pts if p["scene"] == scene}.values()
        groups: dict = {}
        for p in mine:
            groups.setdefault((p["method"], p["coverage"]), []).append(p)
        for (method, cov), g in sorted(groups.items(), key=lambda kv: str(kv[0])):
            g = sorted(g, key=lambda p: p["seconds"])
            lab = {"ray": "stochastic rays", "reference": "reference, other frames"}.get(
                method, f"cone ({cov})")
            style = {"ray": "s:", "reference": "*"}.get(method, "o-")
            ax.plot([p["seconds"] for p in g], [_vs_frame0(p) for p in g], style, label=lab,
                    **({"ms": 10, "color": "k"} if method == "reference" else {}))
            for p in g:
                ax.annotate(f"{p['rate']}", (p["seconds"], _vs_frame0(p)), fontsize=6,
                            xytext=(2, 2), textcoords="offset points")
        front = _pareto([(p["seconds"], _vs_frame0(p)) for p in mine])
        if front:
            ax.step([t for t, _ in front], [e for _, e in front], where="post", color="k",
                    alpha=0.35, lw=3, label="Pareto front")
        ax.axhline(spec["equivalence_threshold"], color="gray", ls="--", lw=1,
                   label="(a) paper bound")
        ax.set_xscale("log")
        ax.set_yscale("log")
        from matplotlib.ticker import FuncFormatter

        for axis in (ax.xaxis, ax.yaxis):  # plain numbers; minor labels at 2 and 5 x 10^k
            axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            axis.set_minor_formatter(FuncFormatter(
                lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "25" else ""))
        ax.set_xlabel(_time_label(spec))
        ax.set_ylabel("RMS vs reference frame 0 (%)")
        ax.set_title(scene)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    _save(fig, figures_dir, "error_vs_time", written)


def _time_label(spec) -> str:
    """What the tables' times are, for a time axis."""
    if spec.get("windows") and spec.get("frame_samples"):
        return (f"whole {spec['width']}x{spec['height']} frame's render time (s), from a "
                "strided sample")
    return "render time (s)"


def _vs_frame0(p) -> float:
    """A point's RMS against reference frame 0 (a cone's own ``rms`` is)."""
    return p["vs_frame0"]["rms"] if "vs_frame0" in p else p["rms"]


def _figures():
    from hairjax.experiments.figure_pixels import fig1_scenes, fig_details, fig_tests

    return (fig_rms_speedup, fig_speedup_at_equivalence, fig_error_vs_time, fig_tests,
            fig_details, fig1_scenes)


def make_figures(results_dir, figures_dir=None, cache_dir=None) -> list[Path]:
    """Draw every figure the results in ``results_dir`` support; returns the files written.

    ``cache_dir``: the render cache the results' renders are in (default
    ``cache.default_cache_dir()``, as ``run_experiment``'s); a record's ``exr`` is relative to it.
    """
    from hairjax.experiments.cache import RenderCache, default_cache_dir

    cache = RenderCache(cache_dir or default_cache_dir())
    results = load_results(results_dir)
    figures_dir = Path(figures_dir) if figures_dir else Path(results_dir) / "figures"
    written: list[Path] = []
    for fig in _figures():
        fig(results, figures_dir, written, cache)
    return written
