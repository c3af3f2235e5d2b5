"""The paper's Figures 2-10 and the error-against-run-time plot, from a results folder.

``make_figures(results_dir)`` reads every ``tableN.json`` there (and the cached EXRs their
renders point to) and draws what they support, each as PNG and PDF:

- ``fig6_rms_vs_rate``: cone RMS against the rate, per scene (table2/3), ours beside the paper's;
- ``fig7_speedup_vs_spp``: reference time over cone time against samples per pixel (table2/3);
- ``fig8_speedup_at_equivalence``: that speedup at the lowest equivalent rate, per scene;
- ``error_vs_time``: RMS against seconds, stochastic rays at every rate rendered and the cone at
  every rate and coverage mode, per scene, with the Pareto front (table2/3);
- ``fig9_tests`` / ``fig10_tests``: per-pixel primitive (ray/cone-cylinder) tests per sample,
  AABB vs hybrid, rays vs cones, in the paper's colour bins (table6, or table5);
- ``detail_SCENE``: the cone images at each rate, the reference, and |cone - reference| x 5
  (linear, clipped), as Figures 2-5 (table2/3).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hairjax.experiments import paper_numbers as paper
from hairjax.experiments.spec import PAPER_ROWS

__all__ = ["make_figures"]

FIG9_SCENES = ("curly", "dark_straight", "natural")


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


def fig_rms_speedup(results, figures_dir, written) -> None:
    rows = _sweep_rows(results)
    if not rows:
        return
    plt = _plt()
    cov = _primary(results)
    for name, ylabel, value, paper_value, xs in (
        ("fig6_rms_vs_rate", "RMS error (%)", lambda c, ref: c["rms"],
         lambda row, r: paper.CONE[row][r][1], "rate"),
        ("fig7_speedup_vs_spp", "speedup over the reference",
         lambda c, ref: ref["mean_seconds"] / max(c["seconds"], 1e-12),
         lambda row, r: paper.speedup(row, r), "spp"),
    ):
        fig, (ax, axp) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
        for scene, row in rows.items():
            cones = sorted((r, c) for (r, cv), c in row["cones"].items() if cv == cov)
            x = [r if xs == "rate" else r * r for r, _ in cones]
            ax.plot(x, [value(c, row["reference"]) for _, c in cones], "o-", label=scene)
        for prow in paper.ROWS:
            rs = sorted(paper.CONE[prow])
            axp.plot([r if xs == "rate" else r * r for r in rs], [paper_value(prow, r) for r in rs],
                     "s--", label=prow)
        for a, title in ((ax, f"ours ({next(iter(results.values()))['preset']})"),
                         (axp, "paper (GTX 780 Ti, 1024x1024)")):
            a.set_xlabel("super-sampling rate N (NxN)" if xs == "rate" else "samples per pixel")
            a.set_ylabel(ylabel)
            a.set_title(title)
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
            a.xaxis.get_major_locator().set_params(integer=True)
        _save(fig, figures_dir, name, written)


def fig_speedup_at_equivalence(results, figures_dir, written) -> None:
    rows = _sweep_rows(results)
    if not rows:
        return
    plt = _plt()
    cov = _primary(results)
    scenes = list(rows)
    ours = []
    for s in scenes:
        eq = rows[s]["equivalent_rate"]
        c = rows[s]["cones"].get((eq, cov)) if eq else None
        ours.append(rows[s]["reference"]["mean_seconds"] / c["seconds"] if c else np.nan)
    theirs = [paper.speedup_at_equivalence(_label(s)) if _label(s) in paper.CONE else np.nan
              for s in scenes]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    x = np.arange(len(scenes))
    ax.bar(x - 0.2, ours, 0.4, label="ours")
    ax.bar(x + 0.2, theirs, 0.4, label="paper")
    for i, s in enumerate(scenes):
        eq = rows[s]["equivalent_rate"]
        ax.annotate(f"{eq}x{eq}" if eq else "none", (x[i] - 0.2, 0 if np.isnan(ours[i])
                                                     else ours[i]), ha="center", va="bottom",
                    fontsize=7)
    ax.set_xticks(x, [_label(s) for s in scenes], rotation=20)
    ax.set_ylabel("speedup at the equivalent rate")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    _save(fig, figures_dir, "fig8_speedup_at_equivalence", written)


def _pareto(points):
    best, front = np.inf, []
    for t, e in sorted(points):
        if e < best:
            best = e
            front.append((t, e))
    return front


def fig_error_vs_time(results, figures_dir, written) -> None:
    pts = [p for t in ("table2", "table3") for p in results.get(t, {}).get("points", [])]
    rows = _sweep_rows(results)
    if not pts:
        return
    plt = _plt()
    scenes = list(dict.fromkeys(p["scene"] for p in pts))
    n = len(scenes)
    cols = min(3, n)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(4.2 * cols, 3.6 * (
        (n + cols - 1) // cols)), squeeze=False, layout="constrained")
    for ax, scene in zip(axes.flat, scenes):
        mine = {(p["method"], p["coverage"], p["rate"], p.get("reference_frame")): p
                for p in pts if p["scene"] == scene}.values()
        groups: dict = {}
        for p in mine:
            groups.setdefault((p["method"], p["coverage"]), []).append(p)
        for (method, cov), g in sorted(groups.items(), key=lambda kv: str(kv[0])):
            g = sorted(g, key=lambda p: p["seconds"])
            lab = "stochastic rays" if method == "ray" else f"cone ({cov})"
            ax.plot([p["seconds"] for p in g], [p["rms"] for p in g],
                    "o-" if method == "cone" else "s:", label=lab)
            for p in g:
                ax.annotate(f"{p['rate']}", (p["seconds"], p["rms"]), fontsize=6,
                            xytext=(2, 2), textcoords="offset points")
        front = _pareto([(p["seconds"], p["rms"]) for p in mine])
        if front:
            ax.step([t for t, _ in front], [e for _, e in front], where="post", color="k",
                    alpha=0.35, lw=3, label="Pareto front")
        bound = rows.get(scene, {}).get("reference", {}).get("bound")
        if bound:
            ax.axhline(bound, color="gray", ls="--", lw=1, label="equivalence bound")
        ax.set_xscale("log")
        ax.set_yscale("log")
        from matplotlib.ticker import FuncFormatter

        for axis in (ax.xaxis, ax.yaxis):  # plain numbers; minor labels at 2 and 5 x 10^k
            axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            axis.set_minor_formatter(FuncFormatter(
                lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "25" else ""))
        ax.set_xlabel("render time (s)")
        ax.set_ylabel("RMS vs reference (%)")
        ax.set_title(scene)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    _save(fig, figures_dir, "error_vs_time", written)


def _renders(results) -> dict:
    return {r["key"]: r for res in results.values() for r in res.get("renders", [])}


def _read(rec) -> dict | None:
    from hairjax.experiments.cache import read_channels

    try:
        return read_channels(rec["exr"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def fig_tests(results, figures_dir, written) -> None:
    res = results.get("table6") or results.get("table5")
    if not res:
        return
    from matplotlib.colors import BoundaryNorm, ListedColormap

    plt = _plt()
    recs = _renders(results)
    cmap = ListedColormap(paper.TEST_BIN_COLORS)
    norm = BoundaryNorm(np.arange(len(paper.TEST_BINS) + 1) - 0.5, cmap.N)
    rows = res["rows"]
    for name, chosen in (("fig9_tests", [r for r in rows if r["scene"] in FIG9_SCENES]),
                         ("fig10_tests", [r for r in rows if r["scene"] not in FIG9_SCENES])):
        if not chosen:
            continue
        panels = []
        for row in chosen:
            for m in res["spec"]["methods"]:
                keys = row[m].get("keys") or _keys_of(recs, row["scene"], m, row[m]["rate"])
                for v in ("aabb", "hybrid"):
                    rec = recs.get(keys.get(v)) if keys else None
                    px = _read(rec) if rec else None
                    if px is not None:
                        data = _bin(px["tests"][..., 1] / (rec["rate"] ** 2))
                        variant = "AABB" if v == "aabb" else "hybrid"
                        panels.append((f"{_label(row['scene'])} - {variant} ({m}s)", data))
        if not panels:
            continue
        cols = 4
        nrow = (len(panels) + cols - 1) // cols
        fig, axes = plt.subplots(nrow, cols, figsize=(3 * cols, 3 * nrow + 0.6), squeeze=False)
        for ax, (title, data) in zip(axes.flat, panels):
            im = ax.imshow(data, cmap=cmap, norm=norm, interpolation="nearest")
            ax.set_title(title, fontsize=7)
            ax.axis("off")
        for ax in list(axes.flat)[len(panels):]:
            ax.axis("off")
        cb = fig.colorbar(im, ax=axes, orientation="horizontal", fraction=0.05, pad=0.04,
                          ticks=np.arange(len(paper.TEST_BINS)))
        cb.ax.set_xticklabels(paper.TEST_BIN_LABELS, fontsize=7)
        cb.set_label("primitive intersection tests per sample (the paper's bins)", fontsize=8)
        _save(fig, figures_dir, name, written)


def _bin(per_sample: np.ndarray) -> np.ndarray:
    """Bin index of each pixel: 0 for no test, then [1, 20), [20, 40), ... as the paper's
    colours (a per-sample mean below 1 but above 0 counts as the 1-19 bin)."""
    x = np.asarray(per_sample, np.float64)
    return np.where(x <= 0, 0, np.clip(np.searchsorted(paper.TEST_BINS[1:], x, side="right"),
                                       1, len(paper.TEST_BINS) - 1))


def _keys_of(recs, scene, method, rate) -> dict:
    out = {}
    for r in recs.values():
        if r["scene"] == scene and r["method"] == method and r["rate"] == rate and r["frame"] == 0:
            out.setdefault(r["bvh"], r["key"])
    return out


def fig_details(results, figures_dir, written) -> None:
    rows = _sweep_rows(results)
    if not rows:
        return
    from hairjax.render.output import srgb_encode

    plt = _plt()
    cov = _primary(results)
    for scene, row in rows.items():
        ref_rec = _renders(results).get(row["reference"]["keys"][0])
        ref = _read(ref_rec) if ref_rec else None
        if ref is None:
            continue
        cones = sorted((r, c) for (r, cv), c in row["cones"].items() if cv == cov)
        imgs = []
        for r, c in cones:
            rec = _renders(results).get(c["keys"][0])
            px = _read(rec) if rec else None
            if px is not None:
                imgs.append((r, px["image"]))
        if not imgs:
            continue
        sl = _crop(ref["image"].shape[:2])
        n = len(imgs) + 1
        fig, axes = plt.subplots(2, n, figsize=(2.2 * n, 4.6), squeeze=False)
        for i, (r, im) in enumerate(imgs):
            axes[0, i].imshow(srgb_encode(im[sl]), interpolation="nearest")
            axes[0, i].set_title(f"{r}x{r} detail", fontsize=8)
            diff = np.clip(5 * np.abs(np.clip(im, 0, 1) - np.clip(ref["image"], 0, 1)), 0, 1)
            axes[1, i].imshow(diff[sl], interpolation="nearest")
            axes[1, i].set_title(f"difference {r}x{r} (x5)", fontsize=8)
        rr = results.get("table2", results.get("table3"))["spec"]["reference_rate"]
        axes[0, -1].imshow(srgb_encode(ref["image"][sl]), interpolation="nearest")
        axes[0, -1].set_title(f"reference {rr}x{rr}", fontsize=8)
        for ax in axes.flat:
            ax.axis("off")
        fig.suptitle(f"{_label(scene)}: cone tracing against the stochastic reference", fontsize=9)
        _save(fig, figures_dir, f"detail_{scene}", written)


def _crop(shape):
    """The whole image up to 256 pixels; a centred quarter of a larger one (the paper's
    details are crops of 1024x1024 images)."""
    h, w = shape
    if max(h, w) <= 256:
        return np.s_[:, :]
    ch, cw = h // 4, w // 4
    return np.s_[h // 2 - ch // 2: h // 2 + ch // 2, w // 2 - cw // 2: w // 2 + cw // 2]


FIGURES = (fig_rms_speedup, fig_speedup_at_equivalence, fig_error_vs_time, fig_tests,
           fig_details)


def make_figures(results_dir, figures_dir=None) -> list[Path]:
    """Draw every figure the results in ``results_dir`` support; returns the files written."""
    results = load_results(results_dir)
    figures_dir = Path(figures_dir) if figures_dir else Path(results_dir) / "figures"
    written: list[Path] = []
    for fig in FIGURES:
        fig(results, figures_dir, written)
    return written
