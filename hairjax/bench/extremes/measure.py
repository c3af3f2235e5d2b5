"""Each check of a case against the oracle, as a dict of problems and largest errors: closest-k,
any-hit transmittance, the cone walk, the fragment-list overflow."""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp
import numpy as np

from hairjax import oracle
from hairjax.bench.extremes.cases import CASE
from hairjax.bench.extremes.geo import THRESHOLD, K, R, unit
from hairjax.bench.extremes.kernels import (
    at_finite,
    bvh_of,
    geo_of,
    np_tree,
    prims_of,
    run_closest,
    run_cone,
    run_shadow,
    tolerance,
    tree_of,
    truth_primary,
    truth_shadow,
)
from hairjax.bench.extremes.truth import RayTruth, check_k_nearest, oracle_truth, spiral_rays_np
from hairjax.fragments import at as atmod
from hairjax.traverse.closest import FAR
from hairjax.traverse.prims import strand_end_flags


def measure_closest(name, variant):
    case, g = CASE[name], geo_of(name)
    res = np_tree(run_closest(tree_of(name, variant), prims_of(name), jnp.asarray(g.o),
                              jnp.asarray(g.d)))
    truth = truth_primary(name)
    tol = tolerance(case, g.size)
    opaque = np.flatnonzero(g.tau <= 0).tolist()
    probs, errs, rels, amb, at_errs, trel = [], [0.0], [0.0], 0, [0.0], [0.0]
    must = {}
    for i, p in g.must_hit:
        must.setdefault(i, []).append(p)
    for i in range(R):
        pr, er, rl, am = check_k_nearest(res.frag_prim[i], res.frag_t[i], truth[i], tol,
                                         must.get(i, ()), opaque)
        probs += [f"ray {i}: {p}" for p in pr]
        errs += er
        rels += rl
        amb += am
        tr = truth[i]
        trel += [abs(float(t) - tr.exact[int(p)]) / tr.exact[int(p)] for p, t in
                 zip(res.frag_prim[i], res.frag_t[i]) if p >= 0 and int(p) in tr.exact
                 and tr.exact[int(p)] > 0]
        if 0 < len(tr.exact) <= K and set(tr.possible) == set(tr.certain) == set(tr.exact):
            want = float(np.prod(g.tau[list(tr.exact)].astype(np.float64)))
            got = float(atmod.at_total(atmod.ATState(*(a[i] for a in res.at))))
            at_errs.append(abs(got - want))
            if abs(got - want) > 1e-5 * want + 1e-7:
                probs.append(f"ray {i}: AT total {got:.7g}, product of taus {want:.7g}")
    if not at_finite(res.at):
        probs.append("non-finite AT state")
    _, stats = bvh_of(name)
    if not np.isfinite(stats["sah"]):
        probs.append(f"SAH cost not finite: {stats['sah']}")
    return {"problems": probs, "t_abs": max(errs), "t_rel": max(trel), "t_ratio": max(rels),
            "undecidable": amb, "at_err": max(at_errs), "overflow": res.overflow,
            "culled": res.culled_full,
            "hits": sum(len(t.exact) for t in truth), "res": res}


def measure_shadow(name, variant):
    case, g = CASE[name], geo_of(name)
    res = np_tree(run_shadow(tree_of(name, variant), prims_of(name), jnp.asarray(g.so),
                             jnp.asarray(g.sd), jnp.asarray(g.stmax), jnp.asarray(g.sskip)))
    truth = truth_shadow(name)
    tau = g.tau.astype(np.float64)
    rt = case.trans_rtol
    probs, errs, amb, blocked = [], [0.0], 0, 0
    for i in range(R):
        got = float(res["trans"][i])
        skip = int(g.sskip[i])
        tr = truth[i]
        def prod(s, skip=skip):
            return float(np.prod([tau[p] for p in s if p != skip]))

        lo, hi, ex = prod(tr.possible), prod(tr.certain), prod(tr.exact)
        if not math.isfinite(got) or not 0.0 <= got <= 1.0:
            probs.append(f"ray {i}: transmittance {got}")
            continue
        amb += lo != hi
        blocked += ex < 1.0
        # Partial products only decrease and the walk stops at the first one below the
        # threshold: it returns the full product (of a hit set between certain and possible)
        # when that is >= threshold, else some value below the threshold but >= the full one.
        ok = got >= lo * (1 - rt) - 1e-7
        if got >= THRESHOLD:
            ok = ok and got <= hi * (1 + rt) + 1e-7
        else:
            ok = ok and lo < THRESHOLD * (1 + rt)
        if not ok:
            probs.append(f"ray {i}: transmittance {got:.7g}, oracle in [{lo:.7g}, {hi:.7g}] "
                         f"(exact {ex:.7g}; skip {skip}; hits {sorted(tr.exact)})")
        if lo == hi and ex >= THRESHOLD:
            errs.append(abs(got - ex) / max(ex, 1e-30))
        if g.lit is not None and g.lit[i] and got != 1.0:
            probs.append(f"ray {i}: lit-side shadow ray from prim {skip} has trans {got} "
                         f"(self-shadowing acne)")
    return {"problems": probs, "trans_rel": max(errs), "undecidable": amb, "shadowed": blocked,
            "res": res}



@functools.cache
def truth_cone_rays5(name):
    """Per cone: fragments of the rays5 paper rule (>= 2 of 5 spiral rays hit; depth = the
    nearest hit's axial depth) from a float64 trace of the 5 spiral rays, as a RayTruth of
    depths, and each segment's (certain, possible) spiral-hit counts."""
    g = geo_of(name)
    org, dn, nrm = spiral_rays_np(g.o, g.d, g.tan)
    per_ray = oracle_truth(org, dn, g.p0, g.p1, g.r, 0.0, FAR * nrm, CASE[name].band)
    out = []
    for c in range(R):
        rays, nr = per_ray[5 * c:5 * c + 5], nrm[5 * c:5 * c + 5]
        exact, possible, certain, counts, sens = {}, {}, {}, {}, {}
        for e in set().union(*(set(t.possible) for t in rays)):
            h_ex = [j for j in range(5) if e in rays[j].exact]
            h_lo = sum(e in rays[j].certain for j in range(5))
            h_hi = sum(e in rays[j].possible for j in range(5))
            counts[e] = (h_lo, h_hi)
            decided = all((e in rays[j].certain) == (e in rays[j].possible) for j in range(5))
            if h_hi >= 2:
                possible[e] = min(rays[j].possible[e] / nr[j] for j in range(5)
                                  if e in rays[j].possible)
            if h_lo >= 2:
                certain[e] = min(rays[j].exact.get(e, rays[j].certain[e]) / nr[j]
                                 for j in range(5) if e in rays[j].certain)
            if decided and len(h_ex) >= 2:
                exact[e] = min(rays[j].exact[e] / nr[j] for j in h_ex)
                sens[e] = max(rays[j].sens.get(e, 0.0) / nr[j] for j in h_ex)
        out.append((RayTruth(exact, possible, certain, sens), counts))
    return out


def measure_cone(name, variant, coverage):
    case, g = CASE[name], geo_of(name)
    tan = jnp.full((R,), g.tan, jnp.float32)
    res = np_tree(run_cone(tree_of(name, variant), prims_of(name), jnp.asarray(g.o),
                           jnp.asarray(g.d), tan, coverage))
    probs, errs, rels, amb, f_errs = [], [0.0], [0.0], 0, [0.0]
    for key in ("frag_t", "frag_f"):
        if not np.isfinite(getattr(res, key)).all():
            probs.append(f"non-finite {key}")
    if not at_finite(res.at):
        probs.append("non-finite AT state")
    f = res.frag_f
    if ((f < 0) | (f > 1)).any():
        probs.append(f"coverage outside [0, 1]: {f[(f < 0) | (f > 1)]}")
    frags = int((res.frag_prim >= 0).sum())
    tol = tolerance(case, g.size)
    if coverage == "rays5":
        truth = truth_cone_rays5(name)
        for c in range(R):
            tr, counts = truth[c]
            pr, er, rl, am = check_k_nearest(res.frag_prim[c], res.frag_t[c], tr, tol)
            probs += [f"cone {c}: {p}" for p in pr]
            errs += er
            rels += rl
            amb += am
            for p, fk in zip(res.frag_prim[c], f[c]):
                if p < 0:
                    continue
                lo_h, hi_h = counts.get(int(p), (0, 0))
                allowed = [min((h + 0.2) / 5, 1.0) for h in range(max(lo_h, 2), hi_h + 1)]
                if not any(abs(fk - a) <= 1e-6 for a in allowed):
                    probs.append(f"cone {c}: prim {p} f = {fk}, spiral hits in "
                                 f"[{lo_h}, {hi_h}]")
    else:
        ends = strand_end_flags(g.strand)
        for c in range(16):  # analytic: kept fragments' coverage vs the dense float64 integral
            for p, fk, tk in zip(res.frag_prim[c], f[c], res.frag_t[c]):
                if p < 0:
                    continue
                cone = (g.o[c], g.d[c], float(np.float32(g.tan)), 0.0)
                fe = oracle.coverage_exact_np(cone, g.p0[p], g.p1[p], g.r[p], n=1 << 13)
                lo_f, hi_f = fe, fe
                if g.tan > 0:
                    # At an interior joint the model drops the cap's half-ellipse (it lies in
                    # the neighbour's rectangle); the capped cylinder has it: allow its area.
                    w = unit(g.p1[p].astype(np.float64) - g.p0[p])
                    big_r = max(float(tk), 1e-30) * float(np.float32(g.tan))
                    inner = 2 - int(ends[p]).bit_count()
                    lo_f = fe - inner * g.r[p] ** 2 * abs(w @ g.d[c]) / (2 * big_r**2)
                err = max(lo_f - fk, fk - hi_f, 0.0)
                f_errs.append(err)
                if err > case.f_atol + 3e-3:
                    probs.append(f"cone {c}: prim {p} analytic f = {fk:.4f}, capped cylinder "
                                 f"{fe:.4f}, allowed [{lo_f:.4f}, {hi_f:.4f}] +- tolerance")
    return {"problems": probs, "t_abs": max(errs), "t_ratio": max(rels), "undecidable": amb,
            "f_err": max(f_errs), "fragments": frags, "res": res}



def overflow_run(name, kernel):
    g = geo_of(name)
    if kernel == "ray":
        return measure_closest(name, "aabb")
    res = np_tree(run_cone(tree_of(name, "aabb"), prims_of(name), jnp.asarray(g.o),
                           jnp.asarray(g.d), jnp.zeros((R,), jnp.float32), "rays5"))
    probs = []
    for i, tr in enumerate(truth_primary(name)):  # zero spread: the fragments are the ray hits
        pr, _, _, _ = check_k_nearest(res.frag_prim[i], res.frag_t[i], tr,
                                      tolerance(CASE[name], 1.0))
        probs += [f"cone {i}: {p}" for p in pr]
    return {"problems": probs, "overflow": res.overflow, "culled": res.culled_full,
            "res": res}
