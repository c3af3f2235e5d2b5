"""What each paper table measures, from the renders a ``Runner`` makes.

Errors (``metrics``): RMS, FLIP and SSIM over the counted pixels (the window interiors with
``spec.windows``), each cone row against reference frame 0, and against the mean of the
reference frames for the equal-error speedup. Equivalence (``equivalence``): all three rules
are reported; ``spec.equivalence`` ("paper" or "strict") picks the one behind the starred rate
and the Speedup column. Times are medians over a render's timing runs (cones) or frames
(reference), with their range; the reference also reports the paper's mean and standard
deviation ("variation").
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from hairjax.experiments import equivalence as eqv
from hairjax.experiments.metrics import error_metrics
from hairjax.experiments.runner import Runner, mean_time, time_variation

__all__ = ["TABLES", "equivalence_rule", "run_table"]

PHASES = ("shading", "transmittance", "trace")  # the paper's column order


def equivalence_rule(spec) -> str:
    """The rule behind the Equiv. and Speedup columns."""
    if spec.equivalence == "strict":
        return eqv.RULES["strict"]
    return f"(a) paper: RMS against reference frame 0 <= {spec.equivalence_threshold:g}%"


def _times(renders) -> dict:
    t = [r.seconds for r in renders]
    return {"seconds": t, "median_seconds": statistics.median(t), "min_seconds": min(t),
            "max_seconds": max(t)}


def reference_stats(run: Runner, scene: str, bvh: str) -> dict:
    """Reference frames: times (median, range, mean, variation), frame 1.. against frame 0
    (RMS, FLIP, SSIM: the strict rule's bounds), frame 0 and the frames' mean image."""
    s = run.spec
    refs = run.references(scene, bvh)
    wins = run.windows
    frame_err = [error_metrics(refs[0].image, r.image, wins) for r in refs[1:]]
    mean_image = np.mean([np.asarray(r.image, np.float64) for r in refs], axis=0)
    phases = {p: sum(r.phases[p] for r in refs) for p in PHASES}
    rms = [e["rms"] for e in frame_err]
    return {"rate": s.reference_rate, "frames": len(refs), "keys": [r.key for r in refs],
            **_times(refs), "mean_seconds": mean_time(refs),
            "variation_seconds": time_variation(refs), "frame_errors": frame_err,
            "seed_rms": rms, "seed_rms_mean": statistics.fmean(rms) if rms else None,
            "seed_flip_mean": statistics.fmean(e["flip"] for e in frame_err) if rms else None,
            "phase_seconds": phases, "image": refs[0].image, "mean_image": mean_image,
            "alpha_mean": float(refs[0].alpha.mean())}


def passes(spec, point: dict, ref: dict) -> bool:
    """``point`` equivalent under the spec's rule (``equivalence_rule``)."""
    if spec.equivalence == "strict":
        b = eqv.strict_bounds(ref["seed_rms"], [e["flip"] for e in ref["frame_errors"]])
        return eqv.strict_margin(point, b) <= 1.0
    return point["rms"] <= spec.equivalence_threshold


def cone_point(run: Runner, scene, bvh, rate, ref, coverage=None) -> dict:
    rs = run.frames(scene, bvh, "cone", rate, run.spec.timing_repeats, coverage)
    times = _times(rs)
    err = error_metrics(ref["image"], rs[0].image, run.windows)
    vs_mean = error_metrics(ref["mean_image"], rs[0].image, run.windows)
    p = {"rate": rate, "spp": rate * rate, "coverage": rs[0].coverage, **times, **err,
         "vs_mean": vs_mean, "keys": [r.key for r in rs],
         "phase_seconds": {p: sum(r.phases[p] for r in rs) for p in PHASES},
         "alpha_mean": float(rs[0].alpha.mean()),
         "overflow_samples": sum(r.status["fragment_overflow_samples"] for r in rs)}
    p["equivalent"] = passes(run.spec, p, ref)
    p["speedup"] = ref["median_seconds"] / max(p["median_seconds"], 1e-12)
    return p


def lowest_equivalent(run, scene, bvh, ref, rates, known: dict) -> int | None:
    """The lowest of ``rates`` whose cone image is equivalent, rendering upward and stopping at
    the first; ``known`` (rate -> point) is used and filled in."""
    for rate in sorted(rates):
        if rate not in known:
            known[rate] = cone_point(run, scene, bvh, rate, ref)
        if known[rate]["equivalent"]:
            return rate
    return None


def _ref_public(ref: dict) -> dict:
    return {k: v for k, v in ref.items() if k not in ("image", "mean_image")}


def ray_points(run: Runner, scene: str, bvh: str, ref: dict) -> list[dict]:
    """The stochastic ray tracer's error-vs-time points at ``spec.ray_rates``, against the mean
    of the reference frames. Their seeds follow the reference's (frame ``repeats``), so no
    point shares a jitter sequence with a frame of that mean."""
    s = run.spec
    out = []
    for rate in s.ray_rates:
        r = run.render(scene, bvh, "ray", rate, frame=s.repeats)
        e = error_metrics(ref["mean_image"], r.image, run.windows)
        out.append({"method": "ray", "rate": rate, "spp": rate * rate, "seconds": r.seconds,
                    "rms": e["rms"], "flip": e["flip"], "ssim": e["ssim"], "key": r.key,
                    "vs_frame0": error_metrics(ref["image"], r.image, run.windows)})
    return out


def rules(spec, cones: list[dict], ref: dict, rays: list[dict]) -> dict:
    """The three rules (``equivalence``) over a scene's cone rows of the table's coverage."""
    out = {"paper": eqv.paper_rule(cones, spec.equivalence_threshold)}
    if ref["frame_errors"]:
        out["strict"] = eqv.strict_rule(cones, ref["seed_rms"],
                                        [e["flip"] for e in ref["frame_errors"]])
    else:
        out["strict"] = {"rate": None, "margin": None, "note": "one reference frame"}
    eq = {}
    for c in cones:
        eq[c["rate"]] = {m: eqv.equal_error_speedup(
            [(p["seconds"], p[m]) for p in rays], c["vs_mean"][m], c["median_seconds"])
            for m in ("flip", "rms")}
    out["equal_error"] = eq
    return out


def cone_sweep(run: Runner) -> dict:
    """Tables 2 and 3: cone time and errors per rate, the reference's time and variation, the
    three equivalence rules."""
    s = run.spec
    bvh = s.bvh[0]
    rows, points = [], []
    for scene in run.scenes():
        ref = reference_stats(run, scene, bvh)
        cols = {r: cone_point(run, scene, bvh, r, ref) for r in s.rates}
        known = dict(cols)
        eq = lowest_equivalent(run, scene, bvh, ref, s.sweep_rates, known)
        rays = ray_points(run, scene, bvh, ref)
        variants, extra = {}, []
        for cov in s.coverage[1:]:  # the other cone variants: rows of their own, all rules
            pts = [cone_point(run, scene, bvh, r, ref, cov) for r in s.rates]
            v_eq = next((p["rate"] for p in pts if p["equivalent"]), None)
            variants[cov] = {"cones": pts, "equivalent_rate": v_eq,
                             "rules": rules(s, pts, ref, rays),
                             "speedup_at_equivalence": next(
                                 (p["speedup"] for p in pts if p["rate"] == v_eq), None)}
            extra += pts
        cones = [known[r] for r in sorted(known)]
        for p in [*cones, *extra]:
            points.append({"scene": scene, "method": "cone", "seconds": p["median_seconds"],
                           **{k: p[k] for k in ("rate", "spp", "coverage", "rms", "flip",
                                                "ssim")}, "vs_mean": p["vs_mean"]})
        points += [{"scene": scene, "coverage": None, **p} for p in rays]
        if ref["frame_errors"]:  # the reference's own frames 1.. against frame 0
            fe = ref["frame_errors"]
            points.append({"scene": scene, "method": "reference", "coverage": None,
                           "rate": s.reference_rate, "spp": s.reference_rate ** 2,
                           "seconds": ref["median_seconds"],
                           "vs_frame0": {m: statistics.fmean(e[m] for e in fe)
                                         for m in ("rms", "flip", "ssim")}})
        rows.append({"scene": scene, "reference": _ref_public(ref), "cones": cones,
                     "columns": list(s.rates), "equivalent_rate": eq,
                     "rules": rules(s, cones, ref, rays), "variants": variants,
                     "speedup_at_equivalence": known[eq]["speedup"] if eq else None})
        run.release(scene)
    return {"rows": rows, "points": points}


def phases(run: Runner) -> dict:
    """Table 4: share of the render time per phase, ray at the reference rate and cone at its
    lowest equivalent rate (the highest of ``rates`` when none is)."""
    s = run.spec
    bvh = s.bvh[0]
    rows = []
    for scene in run.scenes():
        ref = reference_stats(run, scene, bvh)
        known: dict = {}
        eq = lowest_equivalent(run, scene, bvh, ref, s.rates, known)
        rate = eq if eq is not None else max(s.rates)
        if rate not in known:
            known[rate] = cone_point(run, scene, bvh, rate, ref)
        cone = known[rate]
        rows.append({"scene": scene, "cone_rate": rate, "equivalent": eq is not None,
                     "cone_rms": cone["rms"], "rule": equivalence_rule(s),
                     "ray_percent": _shares(ref["phase_seconds"]),
                     "cone_percent": _shares(cone["phase_seconds"]),
                     "ray_seconds": ref["phase_seconds"], "cone_seconds": cone["phase_seconds"],
                     "shadow_options": {opt: shadow_option(run, scene, bvh, rate, opt)
                                        for opt in s.shadows[1:]}})
        run.release(scene)
    return {"rows": rows, "shadows": list(s.shadows)}


def shadow_option(run: Runner, scene: str, bvh: str, rate: int, shadows: str) -> dict:
    """Table 4 with another light transmittance: phase shares and seconds of reference frame 0
    and of the cone at ``rate``, each rendered as with ``spec.shadows[0]`` but for the shadows,
    so that its error against that render is the transmittance's alone."""
    s = run.spec
    out = {}
    for method, r, count in (("ray", s.reference_rate, 1), ("cone", rate, s.timing_repeats)):
        base = run.frames(scene, bvh, method, r, count)
        alt = run.frames(scene, bvh, method, r, count, shadows=shadows)
        sec = {p: statistics.median(x.phases[p] for x in alt) for p in PHASES}
        base_sec = {p: statistics.median(x.phases[p] for x in base) for p in PHASES}
        err = error_metrics(base[0].image, alt[0].image, run.windows)
        out[method] = {"rate": r, "percent": _shares(sec), **_times(alt),
                       "phase_seconds": sec, "base_phase_seconds": base_sec,
                       "transmittance_speedup": base_sec["transmittance"] / max(
                           sec["transmittance"], 1e-12),
                       "rms_vs_base": err["rms"], "flip_vs_base": err["flip"]}
    return out


def _shares(sec: dict) -> dict:
    total = sum(sec.values()) or 1.0
    return {p: 100.0 * sec[p] / total for p in PHASES}


def transfer_seconds(tree, repeats: int) -> float | None:
    """Median seconds of ``jax.device_put`` of the threaded BVH arrays from numpy (one untimed
    copy first), each copy waited for with ``block_until_ready``. Only the arrays the BVH owns
    (``Threaded.owned``: a "derived" hybrid's segment references are the primitives'). None on
    a CPU backend: there the put is no host-to-device transfer (it may alias the buffer, and
    trees of every size take the same fraction of a millisecond), so it measures nothing the
    paper's does."""
    import jax

    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return None
    host = jax.tree.map(np.asarray, tree.owned())
    jax.block_until_ready(jax.device_put(host, dev))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(jax.device_put(host, dev))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _pair_renders(run, scene) -> dict:
    """(method, variant) -> the renders table5/6 compare."""
    s = run.spec
    out = {}
    for v in ("aabb", "hybrid"):
        if "ray" in s.methods:
            out[("ray", v)] = run.frames(scene, v, "ray", s.ray_rates[0],
                                         s.repeats if run.spec.table == "table5" else 1)
        if "cone" in s.methods:
            out[("cone", v)] = run.frames(scene, v, "cone", s.rates[0],
                                          s.timing_repeats if run.spec.table == "table5" else 1)
    return out


def bvh_table(run: Runner) -> dict:
    """Table 5: BVH bytes, host-to-device transfer time, hybrid-vs-AABB rendering speedup."""
    s = run.spec
    rows = []
    for scene in run.scenes():
        row = {"scene": scene}
        # the hybrid's two OBB layouts: its frames derived from the segments at traversal
        # ("derived", the renders') or stored as matrices ("matrix")
        for v, storage in (("aabb", None), ("hybrid", None), ("hybrid_matrix", "matrix")):
            prepared = run.prepared(scene, v.split("_")[0], obb_storage=storage)
            row[v] = {"bytes": prepared.bvh["bytes"], "array_bytes": prepared.bvh["array_bytes"],
                      "nodes": prepared.bvh["nodes"], "obb_leaves": prepared.bvh["obb_leaves"],
                      "obb_storage": prepared.bvh["obb_storage"],
                      "build_seconds": prepared.bvh["build_seconds"],
                      "transfer_seconds": transfer_seconds(prepared.tree, s.transfer_repeats)}
        for v in ("hybrid", "hybrid_matrix"):
            row[v]["memory_overhead_percent"] = 100.0 * (row[v]["bytes"] / row["aabb"]["bytes"]
                                                         - 1.0)
        row["memory_overhead_percent"] = row["hybrid"]["memory_overhead_percent"]
        pairs = _pair_renders(run, scene)
        for m in s.methods:
            a, h = pairs[(m, "aabb")], pairs[(m, "hybrid")]
            trace = [statistics.median(r.phases["trace"] for r in x) for x in (a, h)]
            ta, th = _times(a), _times(h)
            row[m] = {"rate": a[0].rate, "aabb_seconds": ta["median_seconds"],
                      "hybrid_seconds": th["median_seconds"], "aabb_times": ta,
                      "hybrid_times": th,
                      "speedup": ta["median_seconds"] / max(th["median_seconds"], 1e-12),
                      "trace_speedup": trace[0] / max(trace[1], 1e-12), "frames": len(a)}
        rows.append(row)
        run.release(scene)
    return {"rows": rows}


def tests_table(run: Runner) -> dict:
    """Table 6: reduction of intersection tests per sample, hybrid vs AABB, rays and cones."""
    s = run.spec
    rows = []
    for scene in run.scenes():
        pairs = _pair_renders(run, scene)
        row = {"scene": scene}
        for m in s.methods:
            a, h = pairs[(m, "aabb")][0], pairs[(m, "hybrid")][0]
            per = {}
            for kind, i in (("prim", 1), ("node", 0)):
                ta = float(a.tests[..., i].mean()) / a.spp
                th = float(h.tests[..., i].mean()) / h.spp
                per[kind] = {"aabb_per_sample": ta, "hybrid_per_sample": th,
                             "reduction_percent": 100.0 * (1.0 - th / ta) if ta else None}
            row[m] = {"rate": a.rate, "frames": len(pairs[(m, "aabb")]), **per,
                      "keys": {"aabb": a.key, "hybrid": h.key}}
        rows.append(row)
        run.release(scene)
    return {"rows": rows}


TABLES = {"table2": cone_sweep, "table3": cone_sweep, "table4": phases, "table5": bvh_table,
          "table6": tests_table}


def run_table(run: Runner) -> dict:
    return TABLES[run.spec.table](run)

