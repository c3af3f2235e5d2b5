"""The float64 oracle with an ambiguity band: per ray the exact, possible and certain hits,
and the check of one kernel k-list against them (see ``hairjax.bench.extremes``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hairjax import oracle
from hairjax.geometry.coverage import spiral_offsets
from hairjax.traverse.closest import FAR

EPS = 2.0**-24


@dataclasses.dataclass
class RayTruth:
    exact: dict  # prim -> t (float64 oracle on the float32 geometry)
    possible: dict  # prim -> t: hits of the grown cylinders (a superset)
    certain: dict  # prim -> t: hits of the shrunk cylinders (a subset; t from exact)
    sens: dict = dataclasses.field(default_factory=dict)  # prim -> conditioning of exact t


def oracle_truth(o, d, p0, p1, r, tmin, tmax, band_c):
    """Per ray, the exact, possible and certain hit sets (see the module docstring)."""
    p0 = np.asarray(p0, np.float64)
    p1 = np.asarray(p1, np.float64)
    r = np.asarray(r, np.float64)
    a = p1 - p0
    length = np.linalg.norm(a, axis=1)
    w = a / np.where(length > 0, length, 1.0)[:, None]
    mid = 0.5 * (p0 + p1)
    blo = np.minimum(p0, p1) - r[:, None]
    bhi = np.maximum(p0, p1) + r[:, None]
    bc, half = 0.5 * (blo + bhi), 0.5 * np.linalg.norm(bhi - blo, axis=1)
    reach = float(np.max(np.linalg.norm(bc - bc.mean(0), axis=1) + half))
    tmins = np.broadcast_to(np.asarray(tmin, np.float64), (o.shape[0],))
    tmaxs = np.broadcast_to(np.asarray(tmax, np.float64), (o.shape[0],))
    out = []
    for i in range(o.shape[0]):
        oi, di = np.asarray(o[i], np.float64), np.asarray(d[i], np.float64)
        t0, t1 = float(tmins[i]), float(tmaxs[i])
        # Candidates: boxes whose bounding sphere (grown by the largest band) the ray meets.
        bmax = band_c * EPS * (np.linalg.norm(oi - bc.mean(0)) + 5 * reach) + 4e-6 * r.max()
        nd = float(np.linalg.norm(di))
        u = di / nd
        rel = bc - oi
        tp = rel @ u
        cx = rel[:, 1] * u[2] - rel[:, 2] * u[1]
        cy = rel[:, 2] * u[0] - rel[:, 0] * u[2]
        cz = rel[:, 0] * u[1] - rel[:, 1] * u[0]
        near = cx * cx + cy * cy + cz * cz <= (half + bmax) ** 2
        inside = (tp >= t0 * nd - half - bmax) & (tp <= min(t1, 1e300) * nd + half + bmax)
        c = np.flatnonzero(near & inside)
        if not len(c):
            out.append(RayTruth({}, {}, {}))
            continue
        dist = np.linalg.norm(oi - mid[c], axis=1) + 0.5 * length[c]
        band = band_c * EPS * (dist + length[c] + r[c]) + (4e-6 * r[c] if band_c else 0.0)
        q0, q1, rr, ww, ll, bb = p0[c], p1[c], r[c], w[c], length[c], band
        he, te, _, _ = oracle.ray_cylinder_np(oi, di, q0, q1, rr, t0, t1)
        if band_c == 0:
            ex = {int(c[j]): float(te[j]) for j in np.flatnonzero(he)}
            out.append(RayTruth(ex, dict(ex), dict(ex)))
            continue
        bw = bb[:, None] * ww
        hg, tg, _, _ = oracle.ray_cylinder_np(oi, di, q0 - bw, q1 + bw,
                                              np.where(ll > 0, rr + bb, 0.0), t0 - bb, t1 + bb)
        ok = (ll > 2 * bb) & (rr > bb)
        hs, ts, _, _ = oracle.ray_cylinder_np(oi, di, q0 + bw, q1 - bw,
                                              np.where(ok, rr - bb, 0.0), t0 + bb, t1 - bb)
        exact = {int(c[j]): float(te[j]) for j in np.flatnonzero(he)}
        possible = {int(c[j]): float(te[j] if he[j] else tg[j]) for j in np.flatnonzero(hg | he)}
        certain = {int(c[j]): float(te[j] if he[j] else ts[j]) for j in np.flatnonzero(hs)}
        # How far t moves under the band (beyond the band itself): ~0 for a clean crossing,
        # ~sqrt(2 r band) / sin for a grazing one, whose t is that ill-conditioned.
        sens = {}
        for j in np.flatnonzero(he):
            moved = abs(te[j] - tg[j]) if hg[j] else 0.0
            if hs[j]:
                moved = max(moved, abs(ts[j] - te[j]))
            sens[int(c[j])] = max(0.0, float(moved) - 2.0 * float(bb[j]))
        out.append(RayTruth(exact, possible, certain, sens))
    return out


def check_k_nearest(prims, ts, truth, tol, must=(), opaque=()):
    """Problems of one k-list (kernel) vs the truth: (problems, abs errors, errors / their
    tolerance, undecidable count). ``opaque``: the segments of transparency 0; the walk culls
    behind the nearest one it hits (``closest_kernel``'s opaque cut), so a certain hit beyond
    the nearest certain opaque hit need not be kept."""
    probs, errs, rels = [], [], []
    n = int((prims >= 0).sum())
    amb = 0
    certain = dict(truth.certain)
    for p in must:
        if p in truth.exact:
            certain[p] = truth.exact[p]
        else:
            probs.append(f"must-hit prim {p} not hit by the exact oracle")
    if (prims[:n] < 0).any() or (prims[n:] >= 0).any():
        probs.append(f"list not packed: {prims}")
    if (ts[n:] != np.float32(FAR)).any():
        probs.append(f"empty slots not FAR: {ts[n:]}")
    if (np.diff(ts[:n]) < 0).any():
        probs.append(f"t not ascending: {ts[:n]}")
    if len(set(prims[:n].tolist())) != n:
        probs.append(f"duplicate prims: {prims[:n]}")
    if not np.isfinite(ts).all():
        probs.append(f"non-finite t: {ts}")
    tol_of = lambda p, t: tol(t) + truth.sens.get(p, 0.0)
    for g, t in zip(prims[:n].tolist(), ts[:n].tolist()):
        if g not in truth.possible and g not in certain:
            probs.append(f"prim {g} at t={t:.9g}: no such hit (oracle: {truth.exact})")
        elif g in truth.exact:
            te = truth.exact[g]
            e = abs(t - te)
            errs.append(e)
            rels.append(e / tol_of(g, te))
            if e > tol_of(g, te):
                probs.append(f"prim {g}: t = {t:.9g}, oracle {te:.9g} (|dt| = {e:.3g} > "
                             f"{tol_of(g, te):.3g})")
        else:
            amb += 1
    t_last = float(ts[n - 1]) if n == len(prims) else math.inf
    got = set(prims[:n].tolist())
    # Required: the nearest certain opaque hit and every hit clearly in front of it (a hit
    # within tolerance of it may lie, in float32, just behind it and be culled).
    opaque = set(opaque)
    front = min(((tc, c) for c, tc in certain.items() if c in opaque), default=(math.inf, -1))
    t_cut = front[0] - tol_of(front[1], front[0]) if front[1] >= 0 else math.inf
    for c, tc in certain.items():
        visible = c == front[1] or tc + tol_of(c, tc) < t_cut
        if c not in got and tc < t_last - tol_of(c, tc) and visible:
            probs.append(f"missed prim {c} at t={tc:.9g} (k-th kept t = {t_last:.9g})")
    amb += sum(1 for p in truth.possible if p not in certain and p not in got)
    return probs, errs, rels, amb



def onb64(d):
    """The library's (Duff) basis of d [n, 3], in float64 (hairjax.geometry.obb.onb)."""
    nx, ny, nz = d[:, 0], d[:, 1], d[:, 2]
    sign = np.copysign(1.0, nz)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    e1 = np.stack([1.0 + sign * nx * nx * a, sign * b, -sign * nx], 1)
    e2 = np.stack([b, sign + ny * ny * a, -ny], 1)
    return e1, e2


def spiral_rays_np(o, d, tan):
    """The 5 spiral rays of each cone (float64): origins [C*5, 3], unit dirs, |D| [C*5]."""
    off = spiral_offsets().astype(np.float64)
    d64 = np.asarray(d, np.float64)
    e1, e2 = onb64(d64)
    v = off[None, :, :1] * e1[:, None, :] + off[None, :, 1:] * e2[:, None, :]  # [C, 5, 3]
    dd = d64[:, None, :] + float(np.float32(tan)) * v
    nrm = np.linalg.norm(dd, axis=-1)
    org = np.broadcast_to(np.asarray(o, np.float64)[:, None, :], dd.shape)
    return org.reshape(-1, 3), (dd / nrm[..., None]).reshape(-1, 3), nrm.reshape(-1)

