"""Markdown of a table's results, laid out like the paper's, the paper's numbers beside ours.

Every scene gets two rows: ``ours`` (this run, at its preset's scale) and ``paper`` (the
paper's Table 2-6 values, GTX 780 Ti, 1024x1024). The header states the preset and every scaled
quantity, so a small table never passes for the paper's.
"""

from __future__ import annotations

from hairjax.experiments import paper_numbers as paper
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


def header(res: dict) -> str:
    spec, env = res["spec"], res["environment"]
    title = spec["title"] or CAPTIONS[spec["table"]]
    w, h = spec["width"], spec["height"]
    frame = spec["frame"] or h
    img = f"{w}x{h}" if frame == h else (
        f"{w}x{h} centred window of a {round(frame * w / h)}x{frame} frame")
    foot = 1024 / frame
    intro = (f"Preset **`{res['preset']}`** (`{res['command']}`), {res['created']}; "
             f"{env['backend']} backend ({env['device']}, {env['cpus']} CPUs), jax {env['jax']}; "
             f"renderer {res['code']} (rays {res.get('code_ray', res['code'])}). Times exclude "
             "jit compilation. Paper: "
             f"{paper.SETTINGS['gpu']}, 1024x1024.")
    ref = (f"stochastic {spec['reference_rate']}x{spec['reference_rate']}, "
           f"{spec['repeats']} frame(s)")
    lines = [f"# {title}", "", intro, "",
             _table(["quantity", "ours", "paper"], [
                 ["image", img + (f" (pixel footprint {foot:g}x the paper's)" if foot != 1 else
                                  ""), "1024x1024"],
                 ["reference", ref, "stochastic 16x16, 10 frames"],
                 ["cone rates", ", ".join(f"{r}x{r}" for r in spec["rates"]), "1x1 .. 6x6"],
                 ["BVH", " / ".join(spec["bvh"]), "—"],
                 ["coverage", " / ".join(spec["coverage"]), "5 rays"],
                 ["equivalence", res["equivalence_rule"], "judged by eye (asterisks)"],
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


def cone_sweep(res: dict) -> str:
    spec = res["spec"]
    cols = spec["rates"]
    head = ["Scene", ""]
    for r in cols:
        head += [f"{r}x{r} time", f"{r}x{r} RMS"]
    head += ["Ref. avg time", "Ref. variation", "Seed-to-seed RMS", "Equiv. rate", "Speedup"]
    body = []
    for row in res["rows"]:
        cones = {c["rate"]: c for c in row["cones"] if c["coverage"] == spec["coverage"][0]}
        ours = [row["scene"], "ours"]
        for r in cols:
            c = cones[r]
            star = "* " if row["equivalent_rate"] == r else ""
            ours += [_s(c["seconds"]), star + _pct(c["rms"])]
        ref = row["reference"]
        eq = row["equivalent_rate"]
        ours += [_s(ref["mean_seconds"]), _s(ref["variation_seconds"]),
                 _pct(ref["seed_rms_mean"]), f"{eq}x{eq}" if eq else "none",
                 f"{row['speedup_at_equivalence']:.2f}" if eq else "—"]
        body.append(ours)
        name = _row_name(row)
        if name in paper.CONE:
            pe = paper.EQUIVALENT_RATE[name]
            theirs = [name, "paper"]
            for r in cols:
                t, e = paper.CONE[name][r]
                theirs += [_s(t), ("* " if pe == r else "") + _pct(e)]
            theirs += [_s(paper.REFERENCE[name][0]), _s(paper.REFERENCE[name][1]), "—",
                       f"{pe}x{pe}", f"{paper.speedup_at_equivalence(name):.2f}"]
            body.append(theirs)
    out = [_table(head, body), "",
           "`*`: the lowest rate equivalent to the reference (searched over "
           + ", ".join(f"{r}x{r}" for r in res["spec_sweep"]) + "). Speedup: reference average "
           "time over the cone time at the equivalent rate. Variation: standard deviation of the "
           "reference frames' times."]
    extra = [p for p in res["points"] if p["method"] == "ray" or (
        p["coverage"] not in (None, spec["coverage"][0]))]
    if extra:
        out += ["", ("Error against run time (the other coverage modes and stochastic rates; "
                     "the Pareto plot is `error_vs_time`):"), "",
                _table(["Scene", "method", "rate", "coverage", "time", "RMS"], [
                    [p["scene"], p["method"] + (" (reference frame)" if p.get("reference_frame")
                                                else ""), f"{p['rate']}x{p['rate']}",
                     p["coverage"] or "—", _s(p["seconds"]), _pct(p["rms"])]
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
    return _table(head, body) + ("\n\nRay at the reference rate (all its frames); cone at the "
                                 "lowest equivalent rate of the ones listed, or the highest "
                                 "when none is.")


def _mib(n) -> str:
    return f"{n / 2**20:.3g} MiB"


def bvh_table(res: dict) -> str:
    methods = res["spec"]["methods"]
    head = ["Scene", "", "AABB size", "AABB transfer", "Hybrid size", "Hybrid transfer",
            "Memory"] + [f"Speedup ({m})" for m in methods] + [
            f"Trace speedup ({m})" for m in methods]
    body = []
    for row in res["rows"]:
        a, h = row["aabb"], row["hybrid"]
        ms = {v: f"{row[v]['transfer_seconds'] * 1e3:.3g} ms" for v in ("aabb", "hybrid")}
        body.append([row["scene"], "ours", _mib(a["bytes"]), ms["aabb"], _mib(h["bytes"]),
                     ms["hybrid"],
                     f"{row['memory_overhead_percent']:+.1f}%"]
                    + [f"{row[m]['speedup']:.2f} ({row[m]['rate']}x{row[m]['rate']})"
                       for m in methods] + [f"{row[m]['trace_speedup']:.2f}" for m in methods])
        name = _row_name(row)
        if name in paper.BVH:
            b = paper.BVH[name]
            sp = {"ray": f"{b[4]:.2f}", "cone": f"{b[5]:.2f}"}
            body.append([name, "paper", f"{b[0]} MB", f"{b[1]:.2f} s", f"{b[2]} MB",
                         f"{b[3]:.2f} s", f"{100 * (b[2] / b[0] - 1):+.1f}%"]
                        + [sp[m] for m in methods] + ["—" for _ in methods])
    return _table(head, body) + (
        "\n\nSpeedup: AABB time over hybrid time (below 1: the hybrid is slower), whole render; "
        "trace speedup: the tracing phase alone. Transfer: median of "
        f"{res['spec']['transfer_repeats']} `jax.device_put` copies of the threaded BVH arrays "
        "from numpy to the default device (on the CPU backend this is a host-memory copy, or "
        "none where XLA aliases the buffer).")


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

