"""Markdown of a table's results, laid out like the paper's, the paper's numbers beside ours.

Every scene gets two rows: ``ours`` (this run, at its preset's scale) and ``paper`` (the
paper's Table 2-6 values, GTX 780 Ti, 1024x1024). The header states the preset and every scaled
quantity, so a small table never passes for the paper's.
"""

from __future__ import annotations

from hairjax.experiments import paper_numbers as paper
from hairjax.experiments.equivalence import RULES, describe_speedup
from hairjax.experiments.frame_time import METHOD
from hairjax.experiments.spec import PAPER_ROWS
from hairjax.experiments.tables import PHASES

__all__ = ["markdown"]

CAPTIONS = {
    "table2": "Table 2: rendering times and RMS errors of cone tracing against the stochastic "
              "reference, rates 1x1 to 4x4",
    "table3": "Table 3: rendering times and RMS errors of cone tracing against the stochastic "
              "reference, rates 5x5 and 6x6, and the reference's average time and variation",
    "table4": "Table 4: render time distribution per phase (shading, light transmittance "
              "estimate, tracing), ray tracing at the reference rate and cone tracing at its "
              "equivalent rate",
    "table5": "Table 5: BVH memory, host-to-device transfer time of the BVH arrays, and the "
              "hybrid BVH's rendering speedup over the AABB BVH",
    "table6": "Table 6: intersection-test reduction of the hybrid BVH against the AABB BVH",
}
PHASE_NAMES = {"shading": "Shading", "transmittance": "Light transmittance", "trace": "Tracing"}


def _s(x) -> str:
    if x is None:
        return "—"
    return f"{x:.3g} s" if x < 100 else f"{x:.0f} s"


def _pct(x, digits=2) -> str:
    return "—" if x is None else f"{x:.{digits}f}%"


def _table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def times_basis(spec: dict) -> str:
    """What the tables' times measure, in one sentence."""
    if spec.get("windows") and spec.get("frame_samples"):
        return (f"Times are the whole {spec['width']}x{spec['height']} frame's, estimated from "
                f"a render of a strided sample of it ({METHOD}; at least "
                f"{spec['frame_samples']:,} samples) scaled to its pixels, the light grid's or "
                "shadow map's build counted once (`experiments/frame_time.py`); errors come "
                "from the windows. Compilation is excluded.")
    return "Times are the rendered pixels' own, compilation excluded."


def header(res: dict) -> str:
    spec, env = res["spec"], res["environment"]
    title = spec["title"] or CAPTIONS[spec["table"]]
    w, h = spec["width"], spec["height"]
    frame = spec["frame"] or h
    img = f"{w}x{h}" if frame == h else (
        f"{w}x{h} centred window of a {round(frame * w / h)}x{frame} frame")
    wins = (res["scenes"][0].get("window") or {}).get("windows") if res["scenes"] else None
    if wins:
        img = (f"{w}x{h} frame at full density, measured on {wins['count']} stratified windows "
               f"of {wins['size']}x{wins['size']} (margin {wins['margin']}): "
               f"{wins['fraction']:.2%} of the frame counted, {wins['rendered_fraction']:.2%} "
               "rendered")
    foot = 1024 / frame
    intro = (f"Preset **`{res['preset']}`** (`{res['command']}`), {res['created']}; "
             f"{env['backend']} backend ({env['device']}, {env['cpus']} CPUs), jax {env['jax']}; "
             f"renderer git {res.get('git', 'unknown')}, source hash {res['code']} (rays "
             f"{res.get('code_ray', res['code'])}). {times_basis(spec)} Cone times "
             f"are medians of {spec['timing_repeats']} timing run(s), min-max beside them. Paper: "
             f"{paper.SETTINGS['gpu']}, 1024x1024.")
    if res.get("cluster"):  # the renders' times were measured on the workers, not here
        intro += " " + res["cluster"]["summary"]
    ref = (f"stochastic {spec['reference_rate']}x{spec['reference_rate']}, "
           f"{spec['repeats']} frame(s)")
    if spec["table"] in ("table5", "table6") and res["rows"]:  # they compare BVHs, not images
        done = [f"{'stochastic ' if m == 'ray' else 'cone '}{c['rate']}x{c['rate']}, "
                f"{c.get('frames', 1)} frame(s)" for m in spec["methods"]
                if (c := res["rows"][0].get(m))]
        ref = "none rendered: per BVH, " + " and ".join(done)
    lines = [f"# {title}", "", intro, "",
             _table(["quantity", "ours", "paper"], [
                 ["image", img + (f" (pixel footprint {foot:g}x the paper's)" if foot != 1 else
                                  ""), "1024x1024"],
                 ["reference", ref, "stochastic 16x16, 10 frames"],
                 ["cone rates", ", ".join(f"{r}x{r}" for r in spec["rates"]), "1x1 .. 6x6"],
                 ["BVH", " / ".join(spec["bvh"]), "—"],
                 ["coverage", " / ".join(spec["coverage"]), "5 rays"],
                 ["equivalence (Equiv., Speedup)", res["equivalence_rule"],
                  "judged by eye (asterisks)"],
                 ["errors", "RMS (%), FLIP (mean), SSIM over the counted pixels", "RMS"],
             ]), "", _table(["scene", "source", "strands (paper)", "segments (paper)", "scale"], [
                 [sc["scene"], sc["source"] + (f" — {sc['note']}" if sc.get("note") else ""),
                  _pair(sc.get("strands"), sc["paper_strands"]),
                  _pair(sc.get("segments"), sc["paper_segments"]), f"{sc['scale']:g}"]
                 for sc in res["scenes"]])]
    return "\n".join(lines)


def _pair(ours, theirs) -> str:
    o = "—" if ours is None else f"{ours:,}"
    return o if theirs is None else f"{o} ({theirs:,})"


def _row_name(row) -> str:
    return PAPER_ROWS.get(row["scene"], row["scene"])


def _rate(r) -> str:
    return "none" if r is None else f"{r}x{r}"


def _spread(c) -> str:
    return f"{_s(c['median_seconds'])} ({c['min_seconds']:.3g}-{c['max_seconds']:.3g})"


def _margin(rule: dict) -> str:
    if rule.get("rate") is not None:
        return _rate(rule["rate"])
    if rule.get("margin") is None:
        return "none" + (f" ({rule['note']})" if rule.get("note") else "")
    return f"none (best {_rate(rule['closest_rate'])}: {rule['margin']:.2f}x the bound)"


def _equal_error(row, rate) -> dict:
    ee = row["rules"]["equal_error"]
    return ee.get(str(rate)) or ee.get(rate) or {}


def cone_sweep(res: dict) -> str:
    spec = res["spec"]
    cols = spec["rates"]
    head = ["Scene", ""]
    for r in cols:
        head += [f"{r}x{r} time", f"{r}x{r} RMS", f"{r}x{r} FLIP", f"{r}x{r} SSIM"]
    head += ["Ref. median time", "Ref. avg time", "Ref. variation", "Equiv. rate", "Speedup"]
    body = []
    for row in res["rows"]:
        cones = {c["rate"]: c for c in row["cones"] if c["coverage"] == spec["coverage"][0]}
        ours = [row["scene"], "ours"]
        for r in cols:
            c = cones[r]
            star = "* " if row["equivalent_rate"] == r else ""
            ours += [_spread(c), star + _pct(c["rms"]), f"{c['flip']:.4f}", f"{c['ssim']:.4f}"]
        ref = row["reference"]
        eq = row["equivalent_rate"]
        ours += [_spread(ref), _s(ref["mean_seconds"]), _s(ref["variation_seconds"]),
                 _rate(eq), f"{row['speedup_at_equivalence']:.2f}" if eq else "—"]
        body.append(ours)
        for cov, v in (row.get("variants") or {}).items():  # the other cone variants' rows
            vc = {c["rate"]: c for c in v["cones"]}
            cells = [row["scene"], f"ours ({cov})"]
            for r in cols:
                c = vc[r]
                star = "* " if v["equivalent_rate"] == r else ""
                cells += [_spread(c), star + _pct(c["rms"]), f"{c['flip']:.4f}",
                          f"{c['ssim']:.4f}"]
            veq = v["equivalent_rate"]
            cells += ["—", "—", "—", _rate(veq),
                      f"{v['speedup_at_equivalence']:.2f}" if veq else "—"]
            body.append(cells)
        name = _row_name(row)
        if name in paper.CONE:
            pe = paper.EQUIVALENT_RATE[name]
            theirs = [name, "paper"]
            for r in cols:
                t, e = paper.CONE[name][r]
                theirs += [_s(t), ("* " if pe == r else "") + _pct(e), "—", "—"]
            theirs += ["—", _s(paper.REFERENCE[name][0]), _s(paper.REFERENCE[name][1]),
                       f"{pe}x{pe}", f"{paper.speedup_at_equivalence(name):.2f}"]
            body.append(theirs)
    out = [_table(head, body), "",
           f"`*`: the lowest rate equivalent to the reference by {res['equivalence_rule']} "
           "(searched over " + ", ".join(f"{r}x{r}" for r in res["spec_sweep"]) + "; the "
           "other cone variants' rows, `ours (VARIANT)`, over their columns). Errors "
           "against reference frame 0. Speedup: the reference's median time over the cone's "
           "median time at that rate. Variation: standard deviation of the reference frames' "
           "times; times are median (min-max)."]
    out += ["", ("Equivalence by each rule (the lowest passing rate of the rates rendered; "
            "\"none\" gives the closest rate and its error over the rule's bound):"), "",
            "- " + RULES["paper"].replace("1.5%", f"{spec['equivalence_threshold']:g}%"),
            "- " + RULES["strict"],
            "- " + RULES["equal_error"] + "; \"beyond range\": the cone's error lies outside "
            "the ray points' errors, and only the bound the slowest (or fastest) ray point "
            "gives is stated.", ""]
    head2 = ["Scene", "(a) paper", "(b) strict", "Ref. frames vs frame 0: RMS / FLIP"] + [
        f"(c) {r}x{r}: FLIP / RMS" for r in cols]
    body2 = []
    for row in res["rows"]:
        ref = row["reference"]
        fr = ("—" if ref["seed_rms_mean"] is None else
              f"{ref['seed_rms_mean']:.3f}% / {ref['seed_flip_mean']:.4f}")
        named = [(row["scene"], row)] + [(f"{row['scene']} ({cov})", v) for cov, v in
                                         (row.get("variants") or {}).items()]
        for label, src in named:
            ru = src["rules"]
            cells = [label, _margin(ru["paper"]), _margin(ru["strict"]), fr]
            for r in cols:
                e = _equal_error(src, r)
                cells.append(f"{describe_speedup(e.get('flip', {}))} / "
                             f"{describe_speedup(e.get('rms', {}))}")
            body2.append(cells)
    out.append(_table(head2, body2))
    extra = [p for p in res["points"] if p["method"] == "ray" or (
        p["coverage"] not in (None, spec["coverage"][0]))]
    if extra:
        vs = lambda p: p.get("vs_mean", p)
        out += ["", ("Error against run time, against the mean of the reference frames (the "
                "stochastic rates and the other coverage modes; the plot is `error_vs_time`):"),
                "", _table(["Scene", "method", "rate", "coverage", "time", "RMS", "FLIP"], [
                    [p["scene"], p["method"], f"{p['rate']}x{p['rate']}", p["coverage"] or "—",
                     _s(p["seconds"]), _pct(vs(p)["rms"]), f"{vs(p)['flip']:.4f}"]
                    for p in extra])]
    return "\n".join(out)


def phases(res: dict) -> str:
    head = ["Scene", ""] + [f"Ray {PHASE_NAMES[p]}" for p in PHASES] + [
        "Cone rate"] + [f"Cone {PHASE_NAMES[p]}" for p in PHASES]
    body = []
    for row in res["rows"]:
        rate = f"{row['cone_rate']}x{row['cone_rate']}" + ("" if row["equivalent"] else
                                                           " (none equivalent)")
        body.append([row["scene"], "ours"] + [_pct(row["ray_percent"][p]) for p in PHASES]
                    + [rate] + [_pct(row["cone_percent"][p]) for p in PHASES])
        name = _row_name(row)
        if name in paper.PHASES_RAY:
            pe = paper.EQUIVALENT_RATE[name]
            body.append([name, "paper"] + [_pct(x) for x in paper.PHASES_RAY[name]]
                        + [f"{pe}x{pe}"] + [_pct(x) for x in paper.PHASES_CONE[name]])
    text = _table(head, body) + ("\n\nRay at the reference rate (all its frames); cone at the "
                                 "lowest equivalent rate of the ones listed, or the highest "
                                 "when none is.")
    shadows = res.get("shadows") or ["rays"]
    if len(shadows) > 1:
        text += "\n\n" + shadow_options(res, shadows)
    return text


def shadow_options(res: dict, shadows: list[str]) -> str:
    """Table 4's shares with each light transmittance option beside the first's."""
    first = shadows[0]
    head = ["Scene", "method", "shadows"] + [PHASE_NAMES[p] for p in PHASES] + [
        "Light transmittance time", "Transmittance speedup", f"RMS vs {first}",
        f"FLIP vs {first}"]
    body = []
    for row in res["rows"]:
        for method in ("ray", "cone"):
            opts = row.get("shadow_options", {})
            if not opts:
                continue
            m0 = next(iter(opts.values()))[method]
            label = f"{method} {m0['rate']}x{m0['rate']}"
            base = m0["base_phase_seconds"]
            total = sum(base.values()) or 1.0
            body.append([row["scene"], label, first] + [_pct(100 * base[p] / total)
                                                        for p in PHASES]
                        + [f"{base['transmittance']:.3g} s", "1", "—", "—"])
            for opt, per in opts.items():
                m = per[method]
                body.append([row["scene"], label, opt] + [_pct(m["percent"][p]) for p in PHASES]
                            + [f"{m['phase_seconds']['transmittance']:.3g} s",
                               f"{m['transmittance_speedup']:.2f}x",
                               f"{m['rms_vs_base']:.2f}%", f"{m['flip_vs_base']:.4f}"])
    return ("Light transmittance options: the same renders with the experiment's `shadows` "
            f"= {', '.join(repr(x) for x in shadows[1:])} in place of {first!r} (rays: shadow "
            "rays, through the light grid with directional lights; grid, bvh: shadow rays "
            "through that walk, bvh the paper's; avsm, volume: shadow maps), phase shares of the render time (medians: reference frame 0; the cone's "
            "timing runs), the transmittance time and its speedup over the first option's, and "
            "the image's error against the first option's image of the same render (the "
            "transmittance's error alone).\n\n" + _table(head, body))


def _mib(n) -> str:
    return f"{n / 2**20:.3g} MiB"


def bvh_table(res: dict) -> str:
    """Table 5. The paper stores its OBB leaves as matrices, so the matrix layout leads the
    memory comparison; the derived layout (the renders') follows. The paper's transfer time is
    a host-to-device copy: on a CPU backend ``jax.device_put`` copies nothing of the kind (it
    may alias the buffer), so the column is left out there."""
    methods = res["spec"]["methods"]
    host = res["environment"]["backend"] == "cpu"
    layouts = (("Hybrid (matrix)", "hybrid_matrix", "Memory (matrix)"),
               ("Hybrid (derived)", "hybrid", "Memory (derived)"))
    head = ["Scene", "", "AABB size"] + ([] if host else ["AABB transfer"])
    for name, _, mem in layouts:
        head += [f"{name} size"] + ([] if host else [f"{name} transfer"]) + [mem]
    head += [f"Speedup ({m})" for m in methods] + [f"Trace speedup ({m})" for m in methods]
    body = []
    ms = lambda v: [] if host else [f"{v['transfer_seconds'] * 1e3:.3g} ms"]
    for row in res["rows"]:
        a = row["aabb"]
        cells = [row["scene"], "ours", _mib(a["bytes"])] + ms(a)
        for _, key, _ in layouts:
            v = row.get(key)
            over = row["memory_overhead_percent"] if key == "hybrid" else (
                v["memory_overhead_percent"] if v else None)
            cells += ([_mib(v["bytes"])] + ms(v) + [f"{over:+.1f}%"] if v else
                      ["—"] * (2 if host else 3))
        body.append(cells + [f"{row[m]['speedup']:.2f} ({row[m]['rate']}x{row[m]['rate']})"
                             for m in methods] + [f"{row[m]['trace_speedup']:.2f}"
                                                  for m in methods])
        name = _row_name(row)
        if name in paper.BVH:
            b = paper.BVH[name]
            sp = {"ray": f"{b[4]:.2f}", "cone": f"{b[5]:.2f}"}
            theirs = [name, "paper", f"{b[0]} MB"] + ([] if host else [f"{b[1]:.2f} s"])
            theirs += [f"{b[2]} MB"] + ([] if host else [f"{b[3]:.2f} s"])
            theirs += [f"{100 * (b[2] / b[0] - 1):+.1f}%"] + ["—"] * (2 if host else 3)
            body.append(theirs + [sp[m] for m in methods] + ["—" for _ in methods])
    copy = ("Transfer: median of {n} `jax.device_put` copies of the threaded BVH arrays from "
            "numpy to the device. ").format(n=res["spec"]["transfer_repeats"]) if not host else (
            "No transfer column: on a CPU backend `jax.device_put` makes no bus transfer (it may "
            "alias the host buffer), so it measures nothing the paper's column does. ")
    return _table(head, body) + (
        "\n\nHybrid (matrix): OBB frames stored as 3x4 matrices (`obb_storage = \"matrix\"`), "
        "the paper's layout and the one its memory overhead compares with; hybrid (derived): "
        "frames rebuilt from the segments at traversal (`obb_storage = \"derived\"`, the "
        "renders' layout, one byte per node). Memory: size over the AABB tree's. "
        + copy + "Speedup: AABB time over hybrid time (below 1: the hybrid is slower), whole "
        "render; trace speedup: the tracing phase alone; times are medians over the frames.")


def tests_table(res: dict) -> str:
    methods = res["spec"]["methods"]
    head = ["Scene", ""] + [f"Primitive-test reduction ({m})" for m in methods] + [
        f"Node-test reduction ({m})" for m in methods] + [
        f"Primitive tests / sample, AABB → hybrid ({m})" for m in methods]
    body = []
    for row in res["rows"]:
        body.append([row["scene"], "ours"]
                    + [_pct(row[m]["prim"]["reduction_percent"], 0) for m in methods]
                    + [_pct(row[m]["node"]["reduction_percent"], 0) for m in methods]
                    + [f"{row[m]['prim']['aabb_per_sample']:.3g} → "
                       f"{row[m]['prim']['hybrid_per_sample']:.3g}" for m in methods])
        name = _row_name(row)
        if name in paper.TEST_REDUCTION:
            t = dict(zip(("ray", "cone"), paper.TEST_REDUCTION[name]))
            body.append([name, "paper"] + [f"{t[m]}%" for m in methods]
                        + ["—" for _ in methods] * 2)
    rates = ", ".join(f"{m} {res['rows'][0][m]['rate']}x{res['rows'][0][m]['rate']}"
                      for m in methods) if res["rows"] else ""
    return _table(head, body) + (
        f"\n\nTests of the primary samples ({rates}), per sample (ray or cone), averaged over "
        "the image; reduction = 1 - hybrid / AABB. Primitive tests are ray- or cone-cylinder "
        "tests; node tests are the box (AABB or OBB) tests of the traversal. The paper does not "
        "say which count its reduction is of; the primitive tests are what OBB leaves cut.")


BODIES = {"table2": cone_sweep, "table3": cone_sweep, "table4": phases, "table5": bvh_table,
          "table6": tests_table}


def markdown(res: dict) -> str:
    notes = res.get("notes") or []
    tail = ("\n\n" + "\n".join(f"- {n}" for n in notes)) if notes else ""
    return header(res) + "\n\n" + BODIES[res["spec"]["table"]](res) + tail + "\n"

