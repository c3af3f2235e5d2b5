"""Brute-force float64 numpy references of the geometry queries, for tests and checks.

Deliberately *different algorithms* from ``hairjax.geometry`` where practical, so that a shared
mistake is unlikely: the cylinder is solved in the segment's local frame (Gram-Schmidt basis,
textbook quadratic formula) instead of frame-free cross products; the slab test branches on zero
direction components instead of using finite inverse directions; coverage is integrated by
tracing many rays of the cone against the real capped cylinder instead of a projected area.

All functions broadcast over leading dimensions: a vector argument is ``[..., 3]``, a scalar
argument ``[...]``; e.g. one ray (``[3]``) against ``E`` segments (``[E, 3]``), or many rays
against one segment. Inputs are converted to float64 (float32 inputs are represented exactly, so
the oracle answers the query for the very same geometry the float32 code sees).
"""

from __future__ import annotations

import numpy as np


def _f64(*xs):
    return [np.asarray(x, np.float64) for x in xs]


def ray_aabb_np(o, d, lo, hi, tmin=0.0, tmax=np.inf):
    """Closed slab test: ``(hit, t_enter)``; t_enter = max(tmin, entry), tmax on a miss.

    A zero direction component is handled by a branch: the ray is inside that slab for all t if
    lo <= o <= hi, and never otherwise.
    """
    o, d, lo, hi, tmin, tmax = _f64(o, d, lo, hi, tmin, tmax)
    shape = np.broadcast_shapes(o.shape, d.shape, lo.shape, hi.shape)[:-1]
    t0 = np.broadcast_to(tmin, shape).copy()
    t1 = np.broadcast_to(tmax, shape).copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            ok, dk, lk, hk = o[..., k], d[..., k], lo[..., k], hi[..., k]
            zero = dk == 0
            ta = np.where(zero, -np.inf, (lk - ok) / np.where(zero, 1.0, dk))
            tb = np.where(zero, np.inf, (hk - ok) / np.where(zero, 1.0, dk))
            near, far = np.minimum(ta, tb), np.maximum(ta, tb)
            outside = zero & ((ok < lk) | (ok > hk))
            near = np.where(outside, np.inf, near)
            t0 = np.maximum(t0, near)
            t1 = np.minimum(t1, far)
    hit = (t0 <= t1) & np.all(lo <= hi, axis=-1)
    return hit, np.where(hit, t0, np.broadcast_to(tmax, shape))


def local_frames_np(p0, p1):
    """Gram-Schmidt frames: ``(e1, e2, w, length)``; w = +z for zero-length segments.

    The helper vector is the coordinate axis least aligned with w (a different construction from
    the Duff basis of ``hairjax.geometry.obb``).
    """
    p0, p1 = _f64(p0, p1)
    a = p1 - p0
    length = np.linalg.norm(a, axis=-1)
    w = np.where(length[..., None] > 0, a / np.maximum(length, 1e-300)[..., None], [0.0, 0, 1])
    k = np.argmin(np.abs(w), axis=-1)
    helper = np.eye(3)[k]
    e1 = helper - np.sum(helper * w, axis=-1, keepdims=True) * w
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(w, e1)
    return e1, e2, w, length


def ray_cylinder_np(o, d, p0, p1, r, tmin=0.0, tmax=np.inf):
    """First hit with t in [tmin, tmax] of rays vs capped cylinders (same semantics as
    ``hairjax.geometry.ray_cylinder``): ``(hit, t, u, n[..., 3])``; zero length or r <= 0: miss.
    """
    o, d, p0, p1, r, tmin, tmax = _f64(o, d, p0, p1, r, tmin, tmax)
    e1, e2, w, length = local_frames_np(p0, p1)
    rel = o - p0
    q = np.stack([np.sum(rel * e, axis=-1) for e in (e1, e2, w)], axis=-1)
    dl = np.stack([np.sum(d * e, axis=-1) for e in (e1, e2, w)], axis=-1)
    qx, qy, qz = q[..., 0], q[..., 1], q[..., 2]
    dx, dy, dz = dl[..., 0], dl[..., 1], dl[..., 2]
    shape = qx.shape
    ok_seg = (length > 0) & (r > 0)
    a = dx * dx + dy * dy
    b = 2.0 * (qx * dx + qy * dy)
    c = qx * qx + qy * qy - r * r
    disc = b * b - 4.0 * a * c
    cands = []  # (valid, t, kind) kind: 0 side, 1 cap p0, 2 cap p1
    with np.errstate(divide="ignore", invalid="ignore"):
        side = ok_seg & (a > 0) & (disc >= 0)
        sq = np.sqrt(np.where(side, disc, 0.0))
        for sgn in (-1.0, 1.0):
            t = (-b + sgn * sq) / np.where(side, 2.0 * a, 1.0)
            z = qz + t * dz
            cands.append((side & (z >= 0) & (z <= length), t, 0))
        capok = ok_seg & (dz != 0)
        for kind, zc in ((1, 0.0), (2, length)):
            t = (zc - qz) / np.where(capok, dz, 1.0)
            x, y = qx + t * dx, qy + t * dy
            cands.append((capok & (x * x + y * y <= r * r), t, kind))
    best = np.full(shape, np.inf)
    kind = np.zeros(shape, np.int64)
    for valid, t, kd in cands:
        valid = valid & (t >= tmin) & (t <= tmax) & (t < best)
        best = np.where(valid, t, best)
        kind = np.where(valid, kd, kind)
    hit = np.isfinite(best)
    t = np.where(hit, best, np.broadcast_to(tmax, shape))
    tt = np.where(hit, best, 0.0)
    x, y, z = qx + tt * dx, qy + tt * dy, qz + tt * dz
    rr = np.maximum(np.hypot(x, y), 1e-300)
    n_side = (x / rr)[..., None] * e1 + (y / rr)[..., None] * e2
    n = np.where((kind == 0)[..., None], n_side, np.where((kind == 1)[..., None], -w, w))
    n = np.where(hit[..., None], n, 0.0)
    u = np.where(hit, np.clip(z / np.maximum(length, 1e-300), 0.0, 1.0), 0.0)
    return hit, t, u, n


def all_hits_np(o, d, p0, p1, r, tmin=0.0, tmax=np.inf):
    """Every segment a ray hits, nearest first: ``(t[K], seg_index[K])`` (one hit per segment).

    ``o``, ``d``: ``[3]``; ``p0``, ``p1``: ``[E, 3]``; ``r``: ``[E]``. Ties keep index order.
    """
    hit, t, _, _ = ray_cylinder_np(o, d, p0, p1, r, tmin, tmax)
    idx = np.flatnonzero(hit)
    order = np.argsort(t[idx], kind="stable")
    return t[idx][order], idx[order]


def _cone_rays(cone, xy):
    """Rays of the cone through unit-disc points xy[N, 2]: origins, unit dirs, |D| (see
    ``hairjax.geometry.coverage``: o + r0 v, d + tan_a v). Basis of d by Gram-Schmidt."""
    o, d, tan_a, r0 = cone
    o, d = _f64(o, d)
    e1, e2, _, _ = local_frames_np(np.zeros(3), d)
    v = xy[:, :1] * e1 + xy[:, 1:2] * e2
    D = d + float(tan_a) * v
    nrm = np.linalg.norm(D, axis=-1)
    return o + float(r0) * v, D / nrm[:, None], nrm


def _coverage_of(cone, xy, p0, p1, r, tmin, tmax, chunk=1 << 18):
    hits = 0
    for s in range(0, xy.shape[0], chunk):
        org, dn, nrm = _cone_rays(cone, xy[s : s + chunk])
        h, _, _, _ = ray_cylinder_np(org, dn, p0, p1, r, tmin * nrm, tmax * nrm)
        hits += int(np.count_nonzero(h))
    return hits / xy.shape[0]


def coverage_mc_np(cone, p0, p1, r, n_samples=100_000, seed=0, tmin=0.0, tmax=np.inf):
    """Monte-Carlo coverage: the fraction of ``n_samples`` random rays of the cone (uniform over
    its cross-section disc) that hit the capped cylinder. ``cone`` = (o, d, tan_a, r0).
    Standard error sqrt(f (1 - f) / n)."""
    rng = np.random.default_rng(seed)
    rad = np.sqrt(rng.random(n_samples))
    th = 2.0 * np.pi * rng.random(n_samples)
    xy = np.stack([rad * np.cos(th), rad * np.sin(th)], axis=1)
    return _coverage_of(cone, xy, p0, p1, r, tmin, tmax)


def coverage_exact_np(cone, p0, p1, r, n=1 << 20, tmin=0.0, tmax=np.inf):
    """Deterministic dense integration of the coverage: ``n`` rays through a sunflower (Vogel)
    lattice of the disc, an equal-area low-discrepancy point set whose error on a region bounded
    by a few smooth curves is <~3e-5 at n = 2^20 (<~1e-4 at 2^18) (checked in the tests against the closed form)."""
    i = np.arange(n, dtype=np.float64) + 0.5
    rad = np.sqrt(i / n)
    th = i * (np.pi * (3.0 - np.sqrt(5.0)))
    xy = np.stack([rad * np.cos(th), rad * np.sin(th)], axis=1)
    return _coverage_of(cone, xy, p0, p1, r, tmin, tmax)


def band_fraction_np(big_r, offset, r):
    """Closed form, float64: fraction of a disc of radius big_r inside the band |y - offset| <= r
    (circular-segment antiderivative A(x) = x sqrt(R^2 - x^2) + R^2 asin(x / R))."""
    big_r, offset, r = _f64(big_r, offset, r)

    def anti(x):
        x = np.clip(x, -big_r, big_r)
        return x * np.sqrt(np.maximum(big_r**2 - x**2, 0.0)) + big_r**2 * np.arcsin(x / big_r)

    hi = np.minimum(big_r, offset + r)
    lo = np.maximum(-big_r, offset - r)
    return np.where(hi > lo, (anti(hi) - anti(lo)) / (np.pi * big_r**2), 0.0)


def cone_contains_np(cone, x, tmin=0.0, tmax=np.inf):
    """Whether points x[..., 3] lie in the cone (axial distance in [tmin, tmax])."""
    o, d, tan_a, r0 = cone
    o, d, x = _f64(o, d, x)
    rel = x - o
    t = np.sum(rel * d, axis=-1)
    radial = np.linalg.norm(rel - t[..., None] * d, axis=-1)
    r_at = np.asarray(r0, np.float64) + np.maximum(t, 0.0) * np.asarray(tan_a, np.float64)
    return (t >= tmin) & (t <= tmax) & (radial <= r_at)
