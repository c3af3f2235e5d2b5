"""One extreme case's scene and rays (``Geo``), the settings every case shares, and the
helpers the case scenes are built with: grooms, padding, aimed rays, shadow rays from hits."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hairjax.bench.extremes.truth import oracle_truth
from hairjax.traverse.closest import FAR

E_PAD, R, K, LANES = 256, 64, 8, 32
ROUNDS = 3  # TRBVH rounds (the renderer's default)
THRESHOLD = 0.05  # shadow rays stop below this transmittance (the config default)
IMAGE = 15  # e2e renders are IMAGE x IMAGE (odd: the centre pixel looks at the target)
RATE = 2  # ray renders: RATE x RATE jittered rays per pixel; cone renders: 1 cone per pixel
FOV = 40.0
FOV_90 = 2.0 * math.degrees(math.atan(IMAGE))  # a cone per pixel of half-angle 45 degrees
BACKGROUND = (0.2, 0.3, 0.4)
DEFAULT_LIGHTS = (
    {"kind": "directional", "direction": [-0.4, -0.8, -0.45], "intensity": 3.0},
    {"kind": "point", "position": [0.5, -1.5, 1.6], "intensity": 2.0},
)



@dataclasses.dataclass
class Geo:
    """One case's scene and rays (host numpy, float32 as the kernels see them)."""

    p0: np.ndarray  # [E, 3]
    p1: np.ndarray  # [E, 3]
    r: np.ndarray  # [E]
    tau: np.ndarray  # [E]
    strand: np.ndarray  # [E] int32
    size: float  # scene size (for the tolerances' absolute part)
    o: np.ndarray  # [R, 3] primary ray origins
    d: np.ndarray  # [R, 3] unit directions
    cam: tuple  # (position, target) for the e2e render
    lights: tuple  # config light tables (2)
    real: int  # segments before padding
    so: np.ndarray = None  # [R, 3] shadow ray origins
    sd: np.ndarray = None
    stmax: np.ndarray = None
    sskip: np.ndarray = None
    must_hit: tuple = ()  # (ray, prim) pairs the exact answer hits robustly (end-on, centred)
    lit: np.ndarray = None  # [R] bool: shadow rays that must arrive unshadowed (trans == 1)
    fov: float = FOV
    tan: float | None = None  # cone cases: tan of the cone half-angle


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def perp(w):
    """A unit vector perpendicular to each row of w [n, 3] (float64)."""
    helper = np.where(np.abs(w[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    return unit(np.cross(w, helper))


def groom_points(rng, strands=16, seg=16, size=1.0, wiggle=0.35):
    """[strands, seg + 1, 3] float64: strands rooted on z = 0 of the box [0, size]^3 going up."""
    roots = np.c_[rng.uniform(0.2, 0.8, (strands, 2)), np.zeros(strands)] * size
    pts = [roots]
    heading = np.tile([0.0, 0.0, 1.0], (strands, 1))
    for _ in range(seg):
        heading = unit(heading + wiggle * rng.normal(size=(strands, 3)) * [1, 1, 0.3])
        heading[:, 2] = np.abs(heading[:, 2])
        pts.append(pts[-1] + heading * (0.9 * size / seg))
    return np.stack(pts, 1)


def segments_of_points(pts, offset=0.0):
    """Strands [S, P, 3] (float64) -> p0, p1 [E, 3] float32 sharing joints, strand [E]."""
    p32 = (np.asarray(pts, np.float64) + offset).astype(np.float32)
    p0 = p32[:, :-1].reshape(-1, 3)
    p1 = p32[:, 1:].reshape(-1, 3)
    strand = np.repeat(np.arange(p32.shape[0]), p32.shape[1] - 1).astype(np.int32)
    return p0, p1, strand


def pad(p0, p1, r, tau, strand, centre, size, e_pad=E_PAD):
    """Pad to ``e_pad`` segments with short dummies 1000 scene sizes below the scene."""
    n = p0.shape[0]
    if n >= e_pad:
        return p0, p1, r, tau, strand
    m = e_pad - n
    base = np.asarray(centre, np.float64) + [0.0, 0.0, -1000.0 * size]
    q0 = base + np.c_[np.arange(m) * 0.02 * size, np.zeros(m), np.zeros(m)]
    q1 = q0 + [0.01 * size, 0.0, 0.0]
    f32 = lambda a: np.asarray(a, np.float32)
    return (np.concatenate([p0, f32(q0)]), np.concatenate([p1, f32(q1)]),
            np.concatenate([r, np.full(m, np.median(r), np.float32)]),
            np.concatenate([tau, np.full(m, 0.5, np.float32)]),
            np.concatenate([strand, strand.max(initial=-1) + 1 + np.arange(m, dtype=np.int32)]))


def aim(rng, origins, p0, p1, r, n, spread=1.5, pick=None):
    """n rays from ``origins`` ([3] or [n, 3]) at random points of the segments ``pick``
    (default all), offset sideways by up to ``spread`` radii: (o [n, 3], d [n, 3]) float32."""
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    pick = np.arange(p0.shape[0]) if pick is None else np.asarray(pick)
    e = rng.choice(pick, n)
    u = rng.uniform(0.05, 0.95, (n, 1))
    pt = p0[e] + u * (p1[e] - p0[e])
    o = np.broadcast_to(np.asarray(origins, np.float64), (n, 3)).astype(np.float32)
    view = pt - o.astype(np.float64)
    a = p1[e] - p0[e]
    side = np.cross(view, a)
    bad = np.linalg.norm(side, axis=1) <= 1e-12 * np.linalg.norm(view, axis=1) * (
        np.linalg.norm(a, axis=1) + 1e-300)
    side[bad] = perp(unit(view[bad]))
    side = unit(side)
    tgt = pt + side * (r[e] * rng.uniform(-spread, spread, n))[:, None]
    return o, unit(tgt - o.astype(np.float64)).astype(np.float32)


def random_dirs(rng, n):
    return unit(rng.normal(size=(n, 3))).astype(np.float32)


def finish(p0, p1, r, tau, strand, *, size, rays, cam, lights=DEFAULT_LIGHTS, seed=0,
           e_pad=E_PAD, **extra) -> Geo:
    """Pad the scene, fill up to R rays (aimed at real segments), add the shadow rays."""
    rng = np.random.default_rng(seed + 1000)
    real = p0.shape[0]
    lo = np.minimum(p0, p1).min(0).astype(np.float64)
    hi = np.maximum(p0, p1).max(0).astype(np.float64)
    centre = 0.5 * (lo + hi)
    o = np.zeros((0, 3), np.float32)
    d = np.zeros((0, 3), np.float32)
    if rays:
        o = np.concatenate([np.asarray(x[0], np.float32).reshape(-1, 3) for x in rays])
        d = np.concatenate([np.asarray(x[1], np.float32).reshape(-1, 3) for x in rays])
    if o.shape[0] < R:
        oo, dd = aim(rng, cam[0], p0, p1, r, R - o.shape[0])
        o, d = np.concatenate([o, oo]), np.concatenate([d, dd])
    o, d = o[:R], d[:R]
    r = np.asarray(r, np.float32)
    tau = np.asarray(tau, np.float32)
    p0, p1, r, tau, strand = pad(p0, p1, r, tau, strand, centre, size, e_pad)
    geo = Geo(p0=p0, p1=p1, r=r, tau=tau, strand=strand, size=float(size), o=o, d=d,
              cam=tuple(np.asarray(c, np.float64) for c in cam), lights=tuple(lights), real=real,
              **extra)
    if geo.so is None:
        shadow_rays_from_hits(geo, rng, lo, hi)
    return geo


def light_rays(origins, lights, which):
    """Unit directions and extents from origins [n, 3] (float32) towards lights[which[i]]."""
    o = origins.astype(np.float64)
    d = np.zeros_like(o)
    tmax = np.full(o.shape[0], FAR, np.float32)
    for j, lt in enumerate(lights):
        sel = which == j
        if lt["kind"] == "directional":
            d[sel] = -unit(np.asarray(lt["direction"], np.float64))
        else:
            rel = np.asarray(np.float32(lt["position"]), np.float64) - o[sel]
            dist = np.linalg.norm(rel, axis=1)
            zero = dist == 0
            d[sel] = np.where(zero[:, None], [0.0, 0.0, 1.0],
                              rel / np.where(zero, 1, dist)[:, None])
            tmax[sel] = dist.astype(np.float32)
    return d.astype(np.float32), tmax


def first_hits(geo: Geo):
    """Nearest exact oracle hit (t, prim) of each primary ray (prim -1: none)."""
    t = np.full(R, np.inf)
    prim = np.full(R, -1, np.int64)
    for i, tr in enumerate(oracle_truth(geo.o, geo.d, geo.p0, geo.p1, geo.r, 0.0, FAR, 0.0)):
        if tr.exact:
            prim[i] = min(tr.exact, key=lambda p: (tr.exact[p], p))
            t[i] = tr.exact[prim[i]]
    return t, prim


def shadow_rays_from_hits(geo: Geo, rng, lo, hi):
    """Shadow rays from the primary rays' first hits (exact oracle; the point rounded to
    float32, so it lies on the surface to rounding) towards light i % 2; skip = the hit
    segment, as the transmittance pass does. Rays that hit nothing start inside the scene box."""
    t, prim = first_hits(geo)
    ok = prim >= 0
    pts = geo.o.astype(np.float64) + np.where(ok, t, 0.0)[:, None] * geo.d.astype(np.float64)
    inside = lo + rng.random((R, 3)) * (hi - lo)
    geo.so = np.where(ok[:, None], pts, inside).astype(np.float32)
    geo.sskip = np.where(ok, prim, -1).astype(np.int32)
    geo.sd, geo.stmax = light_rays(geo.so, geo.lights, np.arange(R) % len(geo.lights))

