"""Run every extreme case (``hairjax.bench.extremes``) and print the largest error per case.

For each case of the suite's case table: closest-k (exact cut-off) vs the float64 oracle on the
AABB and hybrid trees (largest |dt| and |dt| / t), any-hit transmittance (largest relative
error where the oracle's answer is decidable and above the shadow threshold), the cone walk's
coverage error (cone cases), the undecidable hits (rounding-level ties, counted not checked),
and the end-to-end render (finite, hair pixels, fragment-overflow samples in the status).

    python -m hairjax.bench.extremes_report            # the default (fast) cases
    python -m hairjax.bench.extremes_report --slow     # also 1e6 segments and the slow renders
    python -m hairjax.bench.extremes_report --cases offset_1e6,grazing_tangent --json out.json

Exit status 1 if any check outside the known library bugs (the cases' ``xfail``) fails. It runs on
the CPU unless JAX_PLATFORMS says otherwise; JAX_COMPILATION_CACHE_DIR keeps its compilations.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from hairjax.bench.extremes import cases, geo, kernels, measure, renders, truth


def _g(x):
    return f"{x:.2g}" if isinstance(x, float) else str(x)


def run_case(case, slow):
    row = {"case": case.name, "what": case.what, "note": case.note,
           "t_tol": f"{case.t_rtol / truth.EPS:g} eps t + {case.t_atol:g} S",
           "trans_tol": f"{case.trans_rtol:g}", "checks": 0, "problems": {}}
    t0 = time.perf_counter()
    t_abs = t_rel = t_ratio = tr_rel = 0.0
    undecidable = 0
    if case in cases.KERNEL_CASES:
        for v in case.variants:
            c = measure.measure_closest(case.name, v)
            s = measure.measure_shadow(case.name, v)
            row["checks"] += 2
            t_abs, t_rel = max(t_abs, c["t_abs"]), max(t_rel, c["t_rel"])
            t_ratio = max(t_ratio, c["t_ratio"])
            tr_rel = max(tr_rel, s["trans_rel"])
            undecidable += c["undecidable"] + s["undecidable"]
            for key, m in ((f"closest-{v}", c), (f"anyhit-{v}", s)):
                if m["problems"]:
                    row["problems"][key] = m["problems"]
            row["hits"] = c["hits"]
            row["overflow_rays"] = int((c["overflow"] > 0).sum())
        row.update(t_abs=t_abs, t_rel=t_rel, t_ratio=t_ratio, trans_rel=tr_rel)
    else:
        f_err = 0.0
        for cov in ("rays5", "analytic"):
            m = measure.measure_cone(case.name, "aabb", cov)
            row["checks"] += 1
            t_abs, t_ratio = max(t_abs, m["t_abs"]), max(t_ratio, m["t_ratio"])
            if cov == "analytic":
                f_err = m["f_err"]
            undecidable += m["undecidable"]
            row[f"fragments_{cov}"] = m["fragments"]
            if m["problems"]:
                row["problems"][f"cone-{cov}"] = m["problems"]
        row.update(t_abs=t_abs, t_rel=float("nan"), t_ratio=t_ratio, f_err=f_err,
                   f_tol=case.f_atol)
    row["undecidable"] = undecidable
    if case.render and (slow or not case.render_slow):
        m = renders.measure_render(case.name)
        row["checks"] += 1
        row.update(render="finite" if not m["problems"] else "BAD",
                   hair_pixels=m["hair_pixels"],
                   overflow_samples=m["overflow_samples"]
                   + m["out"].status.culled_beyond_k_samples)
        if m["problems"]:
            row["problems"]["render"] = m["problems"]
    else:
        row["render"] = "slow" if case.render else "-"
    row["seconds"] = time.perf_counter() - t0
    return row


def overflow_rows():
    """Per overflow scene, rays with > k hits vs rays that report an overflow."""
    out = []
    for name in ("overflow_far_first", "overflow_near_first"):
        many = sum(len(t.exact) > geo.K for t in kernels.truth_primary(name))
        for kernel in ("ray", "cone"):
            m = measure.overflow_run(name, kernel)
            total = [float(x) for x in m["res"].at.trans[:, -1]]
            want = [float(np.prod(kernels.geo_of(name).tau[list(t.exact)].astype("float64")))
                    for t in kernels.truth_primary(name)]
            culled = m["culled"] > 0  # nodes culled beyond a full list: their hits miss AT
            err = [abs(a - b) for a, b, c in zip(total, want, culled) if not c]
            out.append({"scene": name, "kernel": kernel, "rays_over_k": many,
                        "rays_reporting_overflow": int((m["overflow"] > 0).sum()),
                        "rays_reporting_culled": int(culled.sum()),
                        "rays_reporting_either": int(((m["overflow"] > 0) | culled).sum()),
                        "max_at_total_error_unculled": max(err, default=0.0)})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slow", action="store_true", help="include the slow cases and renders")
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--json", default="", help="write the rows to this JSON file")
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax

    jax.config.update("jax_numpy_rank_promotion", "raise")  # as the tests run them
    todo = [c for c in cases.CASES if args.slow or not c.slow]
    if args.cases:
        want = set(args.cases.split(","))
        todo = [c for c in todo if c.name in want]
    t0 = time.perf_counter()
    rows = []
    for case in todo:
        rows.append(run_case(case, args.slow))
        r = rows[-1]
        print(f"  {r['case']}: {r['checks']} checks, {len(r['problems'])} failing "
              f"({r['seconds']:.1f} s)", file=sys.stderr, flush=True)
    known = {c.name: set(c.xfail) for c in todo}
    checks = sum(r["checks"] for r in rows)
    print(f"\n{len(rows)} extreme cases, {checks} oracle/render checks "
          f"({time.perf_counter() - t0:.0f} s)\n")
    head = (f"{'case':<22} {'t tolerance':<22} {'max |dt|':>9} {'max dt/t':>9} {'dt/tol':>6} "
            f"{'trans tol':>9} {'max dtr/tr':>10} {'f err/tol':>12} {'undec':>6} "
            f"{'render':>7} {'hair px':>7} {'ovf smp':>7}  status")
    print(head)
    print("-" * len(head))
    bad = 0
    for r in rows:
        f = f"{r['f_err']:.2g}/{r['f_tol']:g}" if "f_err" in r else "-"
        unexpected = {k: v for k, v in r["problems"].items() if k not in known[r["case"]]}
        bad += bool(unexpected)
        status = "ok" if not r["problems"] else (
            "known bug" if not unexpected else "FAIL " + ",".join(unexpected))
        rel = "-" if r["t_rel"] != r["t_rel"] else f"{r['t_rel']:.2g}"
        print(f"{r['case']:<22} {r['t_tol']:<22} {r['t_abs']:>9.2g} {rel:>9} "
              f"{r['t_ratio']:>6.2f} "
              f"{r['trans_tol'] if 'trans_rel' in r else '-':>9} "
              f"{_g(r.get('trans_rel', '-')):>10} {f:>12} {r['undecidable']:>6} "
              f"{r['render']:>7} {_g(r.get('hair_pixels', '-')):>7} "
              f"{_g(r.get('overflow_samples', '-')):>7}  {status}")
    print("\nfragment-list overflow (k = 8, exact cut-off):")
    for o in overflow_rows():
        print(f"  {o['scene']:<20} {o['kernel']:<5} rays with > k hits {o['rays_over_k']:>3}, "
              f"reporting overflow {o['rays_reporting_overflow']:>3} / culled beyond k "
              f"{o['rays_reporting_culled']:>3} / either {o['rays_reporting_either']:>3}; rays "
              f"without a cull: max |AT total - product of all taus| "
              f"{o['max_at_total_error_unculled']:.3g}")
    print("\ncolumns: |dt| of kept hits vs the exact oracle (cone cases: axial depth), dt/tol the"
          " largest error over its tolerance (with the hit's conditioning), dtr/tr any-hit "
          "transmittance relative error, f err analytic coverage error / f_atol, undec "
          "undecidable hits (counted, not checked), hair px / ovf smp of the render (samples "
          "reporting a list overflow or nodes culled beyond k)")
    print("\nnotes (documented status or fallback):")
    for c in todo:
        if c.note:
            print(f"  {c.name}: {c.note}")
    for r in rows:
        for k, v in r["problems"].items():
            print(f"\n{r['case']} / {k}: {len(v)} problem(s), e.g. {v[0]}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
