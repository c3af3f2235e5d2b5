"""The figures that show pixels: Figures 9-10 (per-pixel test counts), the detail sheets
(Figures 2-5) and Figure 1, read from the render cache or, on a window sample, rendered when
they are drawn (a centred crop of the full frame, or whole small frames: the windows are no
contiguous image). ``figures.make_figures`` draws them beside the plots of the tables.
"""

from __future__ import annotations

import numpy as np

from hairjax.experiments import paper_numbers as paper
from hairjax.experiments.figures import _label, _plt, _primary, _save, _sweep_rows

__all__ = ["fig1_scenes", "fig_details", "fig_tests"]

FIG9_SCENES = ("curly", "dark_straight", "natural")


def _renders(results) -> dict:
    return {r["key"]: r for res in results.values() for r in res.get("renders", [])}


def _read(cache, rec) -> dict | None:
    """The channels of a render record's EXR (its path relative to the render cache)."""
    from hairjax.experiments.cache import read_channels

    try:
        return read_channels(cache.root / rec["exr"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def fig_tests(results, figures_dir, written, cache) -> None:
    res = results.get("table6") or results.get("table5")
    if not res:
        return
    from matplotlib.colors import BoundaryNorm, ListedColormap

    plt = _plt()
    recs = _renders(results)
    cmap = ListedColormap(paper.TEST_BIN_COLORS)
    norm = BoundaryNorm(np.arange(len(paper.TEST_BINS) + 1) - 0.5, cmap.N)
    rows = res["rows"]
    # on a window sample the windows' mosaic says nothing of where the tests go: a centred
    # crop of the full frame, every pixel rendered (as the detail sheets'), per BVH and tracer
    crops = _test_crops(res, cache) if res["scaled"].get("windows") else None
    for name, chosen in (("fig9_tests", [r for r in rows if r["scene"] in FIG9_SCENES]),
                         ("fig10_tests", [r for r in rows if r["scene"] not in FIG9_SCENES])):
        if not chosen:
            continue
        panels = []
        for row in chosen:
            for m in res["spec"]["methods"]:
                keys = row[m].get("keys") or _keys_of(recs, row["scene"], m, row[m]["rate"])
                for v in ("aabb", "hybrid"):
                    if crops is not None:
                        px = crops.get((row["scene"], m, v))
                    else:
                        rec = recs.get(keys.get(v)) if keys else None
                        px = _read(cache, rec) if rec else None
                    if px is not None:
                        data = _bin(px["tests"][..., 1] / (row[m]["rate"] ** 2))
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
        if crops is not None:
            size = res["spec"].get("detail_size", DETAIL_CROP)
            fig.suptitle(f"a centred {size}x{size} crop of the "
                         f"{res['spec']['width']}x{res['spec']['height']} frame, every pixel",
                         fontsize=8)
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


# The paper's detail crops (Figures 2-5), in pixels of its 1024x1024 frame; a sheet shows that
# many pixels of our image (the window mosaic's first windows on a window sample), each pixel
# upscaled to DETAIL_PIXEL x DETAIL_PIXEL screen pixels by repetition (no smoothing).
DETAIL_CROP = 128
DETAIL_PIXEL = 4
HAIR_ALPHA = 0.01  # a pixel the reference covers at least this much counts as hair
FIG1_SIZE = 512
FIG1_BACKGROUND = (0.5, 0.5, 0.5)


def _detail(img: np.ndarray) -> np.ndarray:
    crop = img[:DETAIL_CROP, :DETAIL_CROP]
    k = max(1, DETAIL_PIXEL * DETAIL_CROP // max(crop.shape[:2]))
    return np.repeat(np.repeat(crop, k, axis=0), k, axis=1)


def fig_details(results, figures_dir, written, cache) -> None:
    """Per scene: each rate's detail, its x5 absolute difference from reference frame 0 and
    its FLIP error map (per window on a window sample), beside the reference's detail."""
    rows = _sweep_rows(results)
    if not rows:
        return
    from hairjax.experiments.metrics import flip_map
    from hairjax.experiments.windows import sample_windows
    from hairjax.renderer.output import srgb_encode

    plt = _plt()
    cov = _primary(results)
    res = next(results[t] for t in ("table2", "table3") if t in results)
    w = (res["scaled"].get("windows") or {})
    wins = None if not w else sample_windows(*w["frame"], w["count"], w["size"], w["margin"],
                                             res["spec"]["seed"])
    crops = _detail_crops(res, rows, cov, cache) if wins is not None else {}
    for scene, row in rows.items():
        if scene in crops:
            ref, imgs = crops[scene]
        else:
            ref_rec = _renders(results).get(row["reference"]["keys"][0])
            ref = _read(cache, ref_rec) if ref_rec else None  # image, alpha, tests
            if ref is None:
                continue
            cones = sorted((r, c) for (r, cv), c in row["cones"].items() if cv == cov)
            imgs = []
            for r, c in cones:
                rec = _renders(results).get(c["keys"][0])
                px = _read(cache, rec) if rec else None
                if px is not None:
                    imgs.append((r, px["image"]))
        if not imgs:
            continue
        fwins = None if scene in crops else wins
        n = len(imgs) + 1
        fig, axes = plt.subplots(3, n, figsize=(2.2 * n, 6.9), squeeze=False)
        for i, (r, im) in enumerate(imgs):
            axes[0, i].imshow(_detail(srgb_encode(im)), interpolation="nearest")
            axes[0, i].set_title(f"{r}x{r} detail", fontsize=8)
            diff = np.clip(5 * np.abs(np.clip(im, 0, 1) - np.clip(ref["image"], 0, 1)), 0, 1)
            axes[1, i].imshow(_detail(diff), interpolation="nearest")
            axes[1, i].set_title(f"difference {r}x{r} (x5)", fontsize=8)
            fm = flip_map(ref["image"], im, fwins)
            shown = axes[2, i].imshow(_detail(fm), cmap="magma", vmin=0, vmax=1,
                                      interpolation="nearest")
            hair = np.asarray(ref["alpha"]) > HAIR_ALPHA
            on_hair = f", hair {fm[hair].mean():.3f}" if hair.any() else ""
            axes[2, i].set_title(f"FLIP {r}x{r}: mean {fm.mean():.3f}{on_hair}", fontsize=7)
        rr = res["spec"]["reference_rate"]
        axes[0, -1].imshow(_detail(srgb_encode(ref["image"])), interpolation="nearest")
        axes[0, -1].set_title(f"reference {rr}x{rr} (frame 0)", fontsize=8)
        for ax in axes.flat:
            ax.axis("off")
        cb = fig.colorbar(shown, ax=axes[2, :], orientation="horizontal", fraction=0.04,
                          pad=0.02)
        cb.set_label("FLIP error per pixel (0: none, 1: largest); means over every pixel "
                     f"shown and over hair (reference alpha > {HAIR_ALPHA:g})", fontsize=7)
        if scene in crops:
            size, (fw, fh) = res["spec"].get("detail_size", DETAIL_CROP), w["frame"]
            where = f"a centred {size}x{size} crop of the {fw}x{fh} frame, pixels repeated"
        else:
            where = f"{DETAIL_CROP}-pixel crop of the image's corner, pixels repeated"
        fig.suptitle(f"{_label(scene)}: cone tracing against the stochastic reference "
                     f"({where})", fontsize=9)
        _save(fig, figures_dir, f"detail_{scene}", written)


def _square_runner(res, cache, size: int, frame: int, what: str, overrides=()):
    """A Runner of the results' spec for a ``size``-square image with every pixel rendered: the
    whole frame (``frame`` 0) or its centred window of a ``frame``-high frame. It renders in the
    table's tile shape, so its renders compile nothing new, and shares the render cache."""
    from hairjax.experiments.runner import Runner
    from hairjax.experiments.spec import spec_from_dict

    table = Runner(spec_from_dict(res["spec"], source=res["config"]), cache)
    d = {**res["spec"], "windows": 0, "width": size, "height": size, "frame": frame,
         "overrides": [*res["spec"].get("overrides", []), *overrides]}
    spec = spec_from_dict(d, source=f"{res['config']} ({what})")
    return Runner(spec, cache, tile_pixels=table.rendered_pixels)


def _detail_crops(res, rows, cov, cache) -> dict:
    """On a window sample: scene -> (reference frame 0 {"image"}, [(rate, cone image)]) of a
    centred ``detail_size`` crop of the full frame (the render cache serves a re-run)."""
    run = _square_runner(res, cache, res["spec"].get("detail_size", DETAIL_CROP),
                         res["spec"]["height"], "detail crops")
    spec = run.spec
    out = {}
    for scene in spec.scenes:
        if scene not in rows:
            continue
        ref = run.render(scene, spec.bvh[0], "ray", spec.reference_rate)
        rates = sorted(r for (r, cv) in rows[scene]["cones"] if cv == cov)
        out[scene] = ({"image": ref.image, "alpha": ref.alpha},
                      [(r, run.render(scene, spec.bvh[0], "cone", r, cov).image) for r in rates])
        run.release(scene)
    return out


def _test_crops(res, cache) -> dict:
    """(scene, method, "aabb" / "hybrid") -> {"tests"} of a centred ``detail_size`` crop of
    the full frame at each method's compared rate (table5/6's)."""
    run = _square_runner(res, cache, res["spec"].get("detail_size", DETAIL_CROP),
                         res["spec"]["height"], "test-count crops")
    out = {}
    for row in res["rows"]:
        scene = row["scene"]
        for m in res["spec"]["methods"]:
            for v in ("aabb", "hybrid"):
                r = run.render(scene, v, m, row[m]["rate"])
                out[(scene, m, v)] = {"tests": r.tests}
        run.release(scene)
    return out


def fig1_scenes(results, figures_dir, written, cache) -> None:
    """Figure 1: a whole frame (the spec's ``figure1_size`` square) of each scene by the cone
    tracer at its equivalent rate (the highest rate rendered when none is), rendered here (the
    results' cache serves a re-run) at the results' scene scales."""
    res = next((results[t] for t in ("table2", "table3") if t in results), None)
    if res is None:
        return
    size = res["spec"].get("figure1_size", FIG1_SIZE)
    from hairjax.renderer.output import srgb_encode

    rows = _sweep_rows(results)
    # one background for every scene (a scene config's own, dark_straight's light grey, would
    # set one panel apart): mid grey, on which both dark and blond hair read
    run = _square_runner(res, cache, size, 0, "Figure 1",
                         [f"image.background={list(FIG1_BACKGROUND)}"])
    spec = run.spec
    panels = []
    for scene in spec.scenes:
        eq = rows.get(scene, {}).get("equivalent_rate")
        rate = eq or max(spec.rates)
        r = run.render(scene, spec.bvh[0], "cone", rate)
        panels.append((scene, rate, eq is not None, srgb_encode(r.image)))
        run.release(scene)
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.6), squeeze=False)
    for ax, (scene, rate, eq, img) in zip(axes.flat, panels):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(f"{_label(scene)}: cone {rate}x{rate}"
                     + ("" if eq else " (none equivalent: highest rate)"), fontsize=8)
        ax.axis("off")
    fig.suptitle(f"cone tracing at the equivalent rate ({res['equivalence_rule']}), "
                 f"{size}x{size}, on a mid-grey background", fontsize=9)
    _save(fig, figures_dir, "fig1_scenes", written)
