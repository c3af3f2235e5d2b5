"""Extreme cases (issue 7): a named, parametrised suite; every case is checked against the float64
numpy oracle (``hairjax.oracle``) with the tolerance stated in its row of ``CASES``.

A case is a small hand-made scene (padded to ``E_PAD`` segments with dummies 1000 scene sizes
away, so that every jitted kernel compiles once for all cases), ``R`` primary rays, ``R`` shadow
rays (from the primary rays' first hits towards the case's two lights, the origin segment
excluded as the transmittance pass does), a camera and the lights. Checks per case:

* closest-k (exact cut-off), AABB and hybrid trees: the kept list is a valid "k nearest" of the
  oracle's hits, each hit distance within ``t_rtol * t + t_atol * size``; AT total = the product
  of the taus where every hit is kept;
* any-hit transmittance vs the oracle's product (and < threshold where the product is);
* cone cases: the rays5 cone walk vs a float64 re-trace of its 5 spiral rays (the paper rule
  applied to the oracle's hit counts), the analytic coverage vs ``coverage_exact_np``;
* an end-to-end ``driver.render``: no NaN/Inf in image, alpha, test counts; alpha in [0, 1].

Rounding makes some hits undecidable in float32 (a ray tangent to a cylinder to within rounding,
a shadow ray starting on a surface, a light on a hair). The oracle therefore answers three times
per ray: exactly, with every cylinder grown by an ambiguity band ("possible" hits) and shrunk by
it ("certain" hits); band = ``band`` x 2^-24 x (ray-to-segment distance + length + radius) +
4e-6 radius: the float32 error of ``ray_cylinder``'s shifted-origin arithmetic, plus its rim
tolerance. A kernel must report every certain hit nearer than its k-th and only possible ones;
t is compared where the exact oracle hits, the tolerance widened by the hit's own conditioning
(how far t moves when the cylinder grows or shrinks by the band: sqrt-large for a grazing ray).
The number of undecidable hits is reported per case, never silently dropped.

Besides the table: fragment-list overflow counted per sample (kernel and render status, item 2;
the walk is stackless, shown on a radix-tree chain deeper than 64), bit-identical cone renders
across runs and tile sizes (item 3), no self-shadowing acne through the transmittance pass, and a
point light exactly at a shading point.

``experiments/extremes_report.py`` runs every case (``--slow`` adds the heavy ones) and prints
the case count and the largest error per case. Kernels compile once per array shape; renders of
the same settings reuse the driver's compiled passes, and the persistent XLA cache is enabled as
the CLI does (``HAIRJAX_XLA_CACHE=off`` for a cold run).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hairjax import oracle
from hairjax.bvh import build as bvh_build
from hairjax.bvh import hybrid, layout
from hairjax.bvh.treelets import sah_cost
from hairjax.camera import camera_from_config
from hairjax.config import LightConfig, config_from_dict
from hairjax.geometry.coverage import spiral_offsets
from hairjax.geometry.obb import obb_frame, segment_length
from hairjax.hair import Segments
from hairjax.render import at as atmod
from hairjax.render import driver
from hairjax.render.passes import Lights
from hairjax.traverse.anyhit import shadow_kernel
from hairjax.traverse.closest import FAR, closest_kernel
from hairjax.traverse.pool import run_pool
from hairjax.traverse.prims import Prims, strand_end_flags

try:  # the cone tracer (issue 5): without it the cone cases report "not covered"
    from hairjax.traverse.cone import cone_kernel

    HAVE_CONE = True
except ImportError:  # pragma: no cover
    HAVE_CONE = False


def _xla_cache():
    """The CLI's persistent XLA cache (``~/.cache/hairjax/xla-lru``, HAIRJAX_XLA_CACHE=off: none)."""
    if jax.config.jax_compilation_cache_dir:
        return
    try:
        from hairjax.cli import _enable_compilation_cache
    except ImportError:  # pragma: no cover
        return
    _enable_compilation_cache()


_xla_cache()

EPS = 2.0**-24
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


# --------------------------------------------------------------------------------------------
# Scenes
# --------------------------------------------------------------------------------------------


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


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perp(w):
    """A unit vector perpendicular to each row of w [n, 3] (float64)."""
    helper = np.where(np.abs(w[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    return _unit(np.cross(w, helper))


def groom_points(rng, strands=16, seg=16, size=1.0, wiggle=0.35):
    """[strands, seg + 1, 3] float64: strands rooted on z = 0 of the box [0, size]^3 going up."""
    roots = np.c_[rng.uniform(0.2, 0.8, (strands, 2)), np.zeros(strands)] * size
    pts = [roots]
    heading = np.tile([0.0, 0.0, 1.0], (strands, 1))
    for _ in range(seg):
        heading = _unit(heading + wiggle * rng.normal(size=(strands, 3)) * [1, 1, 0.3])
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
    side[bad] = _perp(_unit(view[bad]))
    side = _unit(side)
    tgt = pt + side * (r[e] * rng.uniform(-spread, spread, n))[:, None]
    return o, _unit(tgt - o.astype(np.float64)).astype(np.float32)


def random_dirs(rng, n):
    return _unit(rng.normal(size=(n, 3))).astype(np.float32)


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
            d[sel] = -_unit(np.asarray(lt["direction"], np.float64))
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


# --- the case scenes --------------------------------------------------------------------------


def scene_groom(radius=5e-3, size=1.0, offset=0.0, seed=0, cam_dist=2.5, tau=0.5, lights=None,
                **extra):
    """16 strands x 16 segments (E = 256 = E_PAD, no dummies) in [0, size]^3 + offset; camera
    at ``cam_dist`` scene sizes on the -y side."""
    rng = np.random.default_rng(seed)
    p0, p1, strand = segments_of_points(groom_points(rng, size=size), offset)
    r = np.full(p0.shape[0], radius * size, np.float32)
    centre = np.full(3, 0.5 * size) + offset
    cam = (centre + cam_dist * size * _unit([0.0, -1.0, 0.12]), centre)
    if lights is None:
        lights = [dict(lt) for lt in DEFAULT_LIGHTS]
        lights[1]["position"] = [float(c) for c in centre + size * np.array([0.0, -2.0, 1.1])]
    return finish(p0, p1, r, np.full(p0.shape[0], tau, np.float32), strand, size=size,
                  rays=[], cam=cam, lights=lights, seed=seed, **extra)


def scene_radius(frac):
    return lambda: scene_groom(radius=frac)


def scene_offset(off):
    """The groom 20 units wide (a head's size, hair radius 0.04 as the procedural scenes) moved
    by ``off`` on every axis: float32 spacing there is 2^-7 (1e5) or 2^-4 (1e6), so the points
    themselves are snapped to that grid (the oracle sees the same snapped points)."""
    return lambda: scene_groom(radius=0.002, size=20.0, offset=off)


def scene_camera_far():
    return scene_groom(radius=1e-2, cam_dist=1e4)


FOV_FAR = 2.0 * math.degrees(math.atan(0.8 / 1e4))  # frames the groom from 1e4 away


def scene_camera_inside(radius=5e-3):
    """Camera at the groom's centre; rays every way, and 16 rays starting inside a hair."""
    rng = np.random.default_rng(3)
    p0, p1, strand = segments_of_points(groom_points(rng))
    r = np.full(p0.shape[0], radius, np.float32)
    centre = np.array([0.5, 0.5, 0.45])
    o1, d1 = aim(rng, centre, p0, p1, r, 32)
    d2 = random_dirs(rng, 16)
    e = rng.integers(0, p0.shape[0], 16)
    inside = (p0[e].astype(np.float64) + 0.5 * (p1[e] - p0[e])).astype(np.float32)
    d3 = random_dirs(rng, 16)
    rays = [(o1, d1), (np.tile(centre, (16, 1)), d2), (inside, d3)]
    cam = (centre, centre + [0.0, 1.0, 0.0])
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0, rays=rays,
                  cam=cam, seed=3)


def _grid_z(n=16, seg=16, spacing=1.0 / 16, length=1.0):
    """n straight strands along +z on an x grid (y = 0.5), seg segments each: exact floats."""
    x = (np.arange(n) + 0.5) * spacing
    z = np.linspace(0.0, length, seg + 1)
    pts = np.stack([np.broadcast_to(x[:, None], (n, seg + 1)), np.full((n, seg + 1), 0.5),
                    np.broadcast_to(z[None, :], (n, seg + 1))], -1)
    return pts


def scene_parallel():
    """Rays exactly parallel to z-aligned segments (d = +-z): through the axis, at r/2, exactly
    on the rim radius r (undecidable), at 1.5 r (miss); and rays along float32-normalised
    segment directions of tilted strands (parallel to rounding)."""
    rng = np.random.default_rng(5)
    pz = _grid_z(8, 16)
    tilt = groom_points(rng, strands=8, seg=16, wiggle=0.05)
    p0a, p1a, sa = segments_of_points(pz)
    p0b, p1b, sb = segments_of_points(tilt)
    p0, p1 = np.concatenate([p0a, p0b]), np.concatenate([p1a, p1b])
    strand = np.concatenate([sa, sb + 8])
    r = np.full(p0.shape[0], 4e-3, np.float32)
    rays = []
    xs = (np.arange(8) + 0.5) / 16
    for k, f in enumerate((0.0, 0.5, 1.0, 1.5)):
        for s in (1.0, -1.0):
            o = np.stack([xs + f * 4e-3, np.full(8, 0.5), np.full(8, -1.0 if s > 0 else 2.0)], 1)
            d = np.tile([0.0, 0.0, s], (8, 1))
            if k < 2 or s > 0:
                rays.append((o, d))
    e = rng.integers(128, 256, 8)
    dd = (p1[e].astype(np.float64) - p0[e]) / np.linalg.norm(p1[e].astype(np.float64) - p0[e],
                                                            axis=1, keepdims=True)
    rays.append(((p0[e] - 2.0 * dd).astype(np.float32), dd.astype(np.float32)))
    must = [(i, 16 * (i % 8)) for i in range(8)]  # +z through the axis: the strand's first seg
    cam = (np.array([0.5, -2.0, 0.5]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0,
                  rays=rays, cam=cam, seed=5, must_hit=tuple(must))


def scene_perpendicular():
    """Rays exactly perpendicular to the segments: z-aligned strands hit by rays along +-x, +-y
    and (a, a, 0); diagonal strands along (1, 1, 0) hit by rays along (a, -a, 0) (d.w == 0
    exactly: no cap test applies)."""
    rng = np.random.default_rng(6)
    pz = _grid_z(8, 16)
    t = np.linspace(0.0, 0.7, 17)
    starts = np.c_[np.full(8, 0.1), 0.1 + np.arange(8) * 0.05, np.linspace(0.2, 0.8, 8)]
    diag = starts[:, None, :] + t[None, :, None] * np.array([1.0, 1.0, 0.0])
    p0a, p1a, sa = segments_of_points(pz)
    p0b, p1b, sb = segments_of_points(diag)
    p0, p1 = np.concatenate([p0a, p0b]), np.concatenate([p1a, p1b])
    strand = np.concatenate([sa, sb + 8])
    r = np.full(p0.shape[0], 4e-3, np.float32)
    a = np.float32(1.0 / math.sqrt(2.0))
    rays = []
    z = rng.uniform(0.05, 0.95, 40)
    off = rng.uniform(-6e-3, 6e-3, 40)
    xs = (np.arange(8) + 0.5) / 16
    for i in range(16):
        x = xs[i % 8]
        if i < 8:
            rays.append(([-1.0, 0.5 + off[i], z[i]], [1.0, 0.0, 0.0]))
        else:
            rays.append(([x + off[i], 2.0, z[i]], [0.0, -1.0, 0.0]))
    for i in range(16, 24):
        rays.append(([xs[i % 8] - 1.0 + off[i], -0.5, z[i]], [a, a, 0.0]))
    for i in range(24, 40):
        j = i % 8
        c = starts[j] + rng.uniform(0.1, 0.6) * np.array([1.0, 1.0, 0.0])
        n = np.array([a, -a, 0.0], np.float64)
        rays.append((c - 1.0 * n + off[i] * np.array([a, a, 0.0]), n))
    rays = [(np.asarray(o, np.float32), np.asarray(d, np.float32)) for o, d in rays]
    cam = (np.array([0.5, -2.0, 0.5]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0,
                  rays=rays, cam=cam, seed=6)


def scene_axis_rays():
    """Rays along +-x, +-y, +-z (two zero direction components, both signs of zero), some
    starting exactly in a segment box's face plane, through the groom."""
    rng = np.random.default_rng(7)
    p0, p1, strand = segments_of_points(groom_points(rng))
    r = np.full(p0.shape[0], 5e-3, np.float32)
    rays = []
    axes = np.eye(3)
    for i in range(48):
        ax = axes[i % 3] * (1.0 if (i // 3) % 2 == 0 else -1.0)
        e = rng.integers(0, p0.shape[0])
        pt = p0[e] + rng.uniform(0.1, 0.9) * (p1[e] - p0[e])
        start = pt.astype(np.float64) - 3.0 * ax
        if i % 4 == 0:  # in the plane of the segment box's lo face on one zero axis
            k = (i + 1) % 3
            start[k] = min(p0[e][k], p1[e][k]) - r[e]
        d = ax.copy()
        if i % 5 == 0:
            d = np.where(d == 0, -0.0, d)
        rays.append((start.astype(np.float32)[None], d.astype(np.float32)[None]))
    cam = (np.array([0.5, -2.5, 0.5]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0,
                  rays=rays, cam=cam, seed=7)


def scene_grazing():
    """Rays tangent to a cylinder (line-to-axis distance exactly r in float64 before rounding:
    undecidable), and rays at r (1 -+ 1e-3): certainly hitting / missing."""
    rng = np.random.default_rng(8)
    p0, p1, strand = segments_of_points(groom_points(rng))
    r = np.full(p0.shape[0], 5e-3, np.float32)
    rays = []
    e = rng.integers(0, p0.shape[0], R)
    a0, a1 = p0[e].astype(np.float64), p1[e].astype(np.float64)
    w = _unit(a1 - a0)
    n = _perp(w)
    n = _unit(np.cross(w, n) * rng.normal(size=(R, 1)) + n * rng.normal(size=(R, 1)))
    side = _unit(np.cross(w, n))  # perpendicular to both: the ray's direction (a side graze)
    mix = rng.uniform(-0.6, 0.6, (R, 1))
    d = _unit(side + mix * w)  # tilted along the axis too, still perpendicular to n
    u = rng.uniform(0.2, 0.8, (R, 1))
    scale = np.where(np.arange(R) % 3 == 0, 1.0, np.where(np.arange(R) % 3 == 1, 0.999, 1.001))
    touch = a0 + u * (a1 - a0) + n * (r[e, None] * scale[:, None])
    rays.append(((touch - 2.0 * d).astype(np.float32), d.astype(np.float32)))
    cam = (np.array([0.5, -2.5, 0.5]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0,
                  rays=rays, cam=cam, seed=8)


def scene_zero_length():
    """Every 4th segment has p1 == p0 exactly (never hit: an invisible primitive); rays aimed
    at those points hit only the neighbours. The hybrid keeps their AABB (no zero-volume OBB)."""
    rng = np.random.default_rng(9)
    pts = groom_points(rng)
    pts[:, 2::4] = pts[:, 1::4][:, : pts[:, 2::4].shape[1]]  # segment 1, 5, 9, 13: zero length
    p0, p1, strand = segments_of_points(pts)
    zero = np.flatnonzero(np.all(p0 == p1, axis=1))
    assert len(zero) >= 48
    r = np.full(p0.shape[0], 5e-3, np.float32)
    cam = (np.array([0.5, -2.5, 0.5]), np.array([0.5, 0.5, 0.5]))
    o, d = aim(rng, cam[0], p0, p1, r, 32, spread=0.5, pick=zero)
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0,
                  rays=[(o, d)], cam=cam, seed=9)


def scene_sub_epsilon():
    """Segments of 1 ulp and of 1e-7 length (valid short cylinders: discs), isolated from the
    groom, seen end-on through their centre (must hit, through a cap), obliquely and side-on."""
    rng = np.random.default_rng(10)
    p0, p1, strand = segments_of_points(groom_points(rng, strands=12))
    n = 64
    c = np.c_[rng.uniform(0.1, 0.9, n), np.full(n, 1.3), rng.uniform(0.1, 0.9, n)].astype(
        np.float32)
    axis = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.6, 0.8, 0.0]])[
        np.arange(n) % 4]
    q1 = np.empty_like(c)
    for i in range(n):
        if i % 2 == 0:  # one ulp along the axis' largest component
            k = int(np.argmax(np.abs(axis[i])))
            q1[i] = c[i]
            q1[i, k] = np.nextafter(c[i, k], np.float32(np.inf))
        else:
            q1[i] = (c[i] + 1e-7 * axis[i]).astype(np.float32)
    p0 = np.concatenate([p0, c])
    p1 = np.concatenate([p1, q1])
    strand = np.concatenate([strand, strand.max() + 1 + np.arange(n, dtype=np.int32)])
    r = np.full(p0.shape[0], 5e-3, np.float32)
    base = p0.shape[0] - n
    rays, must = [], []
    for j in range(24):
        e = base + j
        w = _unit(p1[e].astype(np.float64) - p0[e])
        if j < 16:  # end-on through the centre, from outside the groom (+y side or above)
            w = w if w[1] >= 0 or w[2] > 0 else -w
            start = p0[e] + 0.3 * w
            rays.append((start.astype(np.float32)[None], (-w).astype(np.float32)[None]))
            must.append((j, e))
        else:  # oblique
            d = _unit(-w + 0.5 * _perp(w[None])[0])
            rays.append(((p0[e] - 0.3 * d).astype(np.float32)[None], d.astype(np.float32)[None]))
    o, d = aim(rng, [0.5, 3.0, 0.5], p0[base:], p1[base:], r[base:], 24, spread=1.2)
    rays.append((o, d))
    cam = (np.array([0.5, 3.5, 0.7]), np.array([0.5, 1.0, 0.5]))
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0,
                  rays=rays, cam=cam, seed=10, must_hit=tuple(must))


def scene_doubling_back():
    """Strands that double back on themselves: hairpins retracing the same points (coincident,
    reversed cylinders: equal-distance ties) and zigzags with 170-degree turns."""
    rng = np.random.default_rng(11)
    strands = []
    for s in range(8):  # hairpin: up 8 segments, back down the same points
        up = groom_points(rng, strands=1, seg=8)[0]
        strands.append(np.concatenate([up, up[-2::-1]]))
    for s in range(8):  # zigzag: 16 segments, alternating direction with a small drift
        start = np.r_[rng.uniform(0.2, 0.8, 2), 0.1]
        w = _unit(rng.normal(size=3))
        pts = [start]
        for j in range(16):
            drift = np.array([0.0, 0.0, 0.05])
            pts.append(pts[-1] + (0.3 * w if j % 2 == 0 else -0.3 * w + 0.01 * rng.normal(
                size=3)) + drift)
        strands.append(np.array(pts))
    p0, p1, strand = segments_of_points(np.array(strands))
    r = np.full(p0.shape[0], 5e-3, np.float32)
    cam = (np.array([0.5, -2.5, 0.5]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0,
                  rays=[], cam=cam, seed=11)


def scene_one_point_star():
    """All 256 segments share one midpoint (0.5, 0.5, 0.5) exactly: identical Morton codes, a
    star of directions. Endpoints are dyadic so the float32 midpoints are exact."""
    rng = np.random.default_rng(12)
    w = np.round(_unit(rng.normal(size=(E_PAD, 3))) * 256) / 1024.0
    c = np.full(3, 0.5)
    p0 = (c - w).astype(np.float32)
    p1 = (c + w).astype(np.float32)
    assert (0.5 * (p0 + p1) == np.float32(0.5)).all()
    r = np.full(E_PAD, 2e-3, np.float32)
    strand = np.arange(E_PAD, dtype=np.int32)
    cam = (np.array([0.5, -2.0, 0.6]), c)
    o, d = aim(rng, cam[0], p0, p1, r, 32, spread=0.3)
    d2 = _unit(c - cam[0] + 0.002 * rng.normal(size=(16, 3))).astype(np.float32)
    rays = [(o, d), (np.tile(cam[0], (16, 1)), d2)]
    return finish(p0, p1, r, rng.uniform(0.3, 0.95, E_PAD).astype(np.float32), strand, size=1.0,
                  rays=rays, cam=cam, seed=12)


def scene_one_point_same():
    """All 256 segments identical (same p0, p1; tau = 0.99): every ray through them hits 256
    segments at the same distance; 0.99^256 = 0.076 stays above the shadow threshold."""
    rng = np.random.default_rng(13)
    p0 = np.tile(np.float32([0.25, 0.5, 0.5]), (E_PAD, 1))
    p1 = np.tile(np.float32([0.75, 0.5, 0.5]), (E_PAD, 1))
    r = np.full(E_PAD, 0.01, np.float32)
    strand = np.arange(E_PAD, dtype=np.int32)
    cam = (np.array([0.5, -2.0, 0.6]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(E_PAD, 0.99, np.float32), strand, size=1.0,
                  rays=[aim(rng, cam[0], p0[:1], p1[:1], r[:1], 48, spread=1.2)], cam=cam,
                  seed=13)


def scene_one_segment():
    """E = 1 (a tree that is one leaf): rays from every side, end-on, parallel, grazing."""
    rng = np.random.default_rng(14)
    p0 = np.float32([[0.3, 0.4, 0.5]])
    p1 = np.float32([[0.7, 0.6, 0.5]])
    r = np.float32([0.02])
    w = _unit(p1[0].astype(np.float64) - p0[0])
    mid = 0.5 * (p0[0].astype(np.float64) + p1[0])
    rays = [aim(rng, mid + 2.0 * _unit(rng.normal(size=(24, 3))), p0, p1, r, 24)]
    rays.append(((mid - 2.0 * w).astype(np.float32)[None], w.astype(np.float32)[None]))
    rays.append(((mid + 2.0 * w).astype(np.float32)[None], (-w).astype(np.float32)[None]))
    o = mid + np.array([0.0, -2.0, 0.0]) + np.array([0.0, 0.0, 1.0]) * r[0] * np.array(
        [[1.0], [-1.0], [0.5], [1.001]])
    rays.append((o.astype(np.float32), np.tile(np.float32([0.0, 1.0, 0.0]), (4, 1))))
    cam = (mid + [0.0, -2.0, 0.3], mid)
    return finish(p0, p1, r, np.float32([0.4]), np.zeros(1, np.int32), size=1.0, rays=rays,
                  cam=cam, seed=14, e_pad=1, must_hit=((24, 0), (25, 0)))


def scene_one_strand():
    """One curly strand of 256 segments (a helix around a slowly bending axis): many
    self-overlaps along one ray, strand-joint wedges everywhere."""
    t = np.linspace(0.0, 1.0, E_PAD + 1)
    pts = np.stack([0.5 + 0.2 * np.cos(40 * t) + 0.1 * t, 0.5 + 0.2 * np.sin(40 * t),
                    0.05 + 0.9 * t], -1)[None]
    p0, p1, strand = segments_of_points(pts)
    r = np.full(E_PAD, 6e-3, np.float32)
    cam = (np.array([0.5, -2.0, 0.5]), np.array([0.55, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(E_PAD, 0.6, np.float32), strand, size=1.0, rays=[],
                  cam=cam, seed=15)


def scene_tiny_box(n):
    """n segments in a 1e-3 box at (0.5, 0.5, 0.5): length 5e-5, radius 2e-6 (6e-7 for n = 1e6),
    ~16 hits per ray through the box (more than k = 8); the camera 5e-3 away."""
    def make():
        rng = np.random.default_rng(16)
        size = 1e-3
        lo = np.full(3, 0.5)
        c = lo + rng.random((n, 3)) * size
        w = _unit(rng.normal(size=(n, 3)))
        p0 = (c - 2.5e-5 * w).astype(np.float32)
        p1 = (c + 2.5e-5 * w).astype(np.float32)
        r = np.full(n, 2e-6 if n <= 200_000 else 6e-7, np.float32)
        centre = lo + 0.5 * size
        cam = (centre + 5.0 * size * _unit([0.1, -1.0, 0.2]), centre)
        rays = [aim(rng, cam[0], p0, p1, r, 48, spread=1.0)]
        return finish(p0, p1, r, np.full(n, 0.8, np.float32), np.arange(n, dtype=np.int32),
                      size=size, rays=rays, cam=cam, seed=16, e_pad=n)
    return make


def scene_transparency(tau):
    return lambda: scene_groom(tau=tau, seed=17)


def scene_light_inside():
    """A point light at the centre of the groom (shadow rays end inside the hair volume)."""
    lights = [{"kind": "point", "position": [0.5, 0.5, 0.45], "intensity": 0.2},
              dict(DEFAULT_LIGHTS[0])]
    return scene_groom(seed=18, lights=lights)


def scene_light_on_hair():
    """Point lights exactly on a hair: one on a segment's surface (float32 point), one on a
    segment's axis (inside the hair). Shadow rays end at t = tmax on that hair: undecidable."""
    rng = np.random.default_rng(19)
    p0, p1, strand = segments_of_points(groom_points(rng))
    r = np.full(p0.shape[0], 5e-3, np.float32)
    e1, e2 = 100, 180
    w = _unit(p1[e1].astype(np.float64) - p0[e1])
    n = _perp(w[None])[0]
    on_surface = (p0[e1] + 0.5 * (p1[e1] - p0[e1]) + r[e1] * n).astype(np.float32)
    on_axis = (p0[e2] + 0.5 * (p1[e2] - p0[e2])).astype(np.float32)
    lights = [{"kind": "point", "position": [float(c) for c in on_surface], "intensity": 0.1},
              {"kind": "point", "position": [float(c) for c in on_axis], "intensity": 0.1}]
    cam = (np.array([0.5, -2.5, 0.5]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0, rays=[],
                  cam=cam, lights=lights, seed=19)


def scene_acne():
    """Shadow rays from the lit side of one straight (convex) strand, starting on the surface
    they leave, towards a light on the camera's side: all must arrive unshadowed (trans == 1);
    a ray that re-hit its own segment would get the hair's transparency (acne)."""
    rng = np.random.default_rng(20)
    x = np.linspace(0.1, 0.9, 17)
    pts = np.stack([x, np.full(17, 0.5), 0.5 + 0.02 * np.sin(3 * x)], -1)[None]  # gently bent
    straight = np.stack([x, np.full(17, 0.5), np.full(17, 0.5)], -1)[None]
    p0a, p1a, sa = segments_of_points(pts)
    p0b, p1b, sb = segments_of_points(straight + [0.0, 0.3, 0.0])
    p0, p1, strand = np.concatenate([p0a, p0b]), np.concatenate([p1a, p1b]), np.r_[sa, sb + 1]
    r = np.full(p0.shape[0], 0.01, np.float32)
    cam = (np.array([0.5, -2.0, 0.55]), np.array([0.5, 0.5, 0.5]))
    lights = [{"kind": "directional", "direction": [0.0, 1.0, -0.2]},
              {"kind": "point", "position": [0.5, -2.0, 0.55]}]
    geo = finish(p0, p1, r, np.full(p0.shape[0], 0.3, np.float32), strand, size=1.0,
                 rays=[aim(rng, cam[0], p0, p1, r, R, spread=0.95)], cam=cam, lights=lights,
                 seed=20)
    # The light is on the camera's side: a point hit first by a camera ray sees the light over
    # empty space (directional: 10 degrees off the view; point: exactly back along the ray).
    _, prim = first_hits(geo)
    geo.lit = prim >= 0
    return geo


def scene_cone(tan, fov=FOV, radius=0.02, cam_dist=2.5):
    """The groom with thicker hair (so that several of a cone's 5 spiral rays hit one hair, the
    paper rule's threshold), cones along the primary rays with half-angle atan(tan)."""
    def make():
        g = scene_groom(radius=radius, seed=21, cam_dist=cam_dist)
        g.tan, g.fov = tan, fov
        return g
    return make


def scene_cone_wide():
    """90-degree cones from inside the groom (thick hair, r = 0.04): near the apex the cone is
    as narrow as a hair, so the 5 spiral rays can meet one segment twice (the paper rule)."""
    g = scene_camera_inside(radius=0.04)
    g.tan, g.fov = 1.0, FOV_90
    return g


def scene_deep_tree():
    """A pathologically deep tree: 63 segments whose Morton codes are 1, 2, 4, ..., 2^62 (one
    bit each), one at the all-ones corner, the rest tied at the origin; TRBVH off, so the radix
    tree is a chain of depth > 64: a traversal stack of 64 entries would overflow."""
    rng = np.random.default_rng(23)
    cent = np.zeros((E_PAD, 3))
    for b in range(63):
        axis, level = {2: 0, 1: 1, 0: 2}[b % 3], b // 3
        cent[b, axis] = 2.0 ** (level - 21)  # quantises to 2^level on that axis, 0 elsewhere
    cent[63] = 1.0
    w = np.round(_unit(rng.normal(size=(E_PAD, 3))) * 64) / 2.0**16  # dyadic: exact midpoints
    p0 = (cent - w).astype(np.float32)
    p1 = (cent + w).astype(np.float32)
    assert (0.5 * (p0 + p1) == cent.astype(np.float32)).all()
    r = np.full(E_PAD, 2e-4, np.float32)
    cam = (np.array([5e-4, -0.01, 5e-4]), np.zeros(3))  # looking at the tied cluster
    rays = [aim(rng, [0.3, -1.5, 0.4], p0[:64], p1[:64], r[:64], 32, spread=1.0)]
    rays.append(aim(rng, cam[0], p0[64:], p1[64:], r[64:], 16, spread=1.0))
    return finish(p0, p1, r, np.full(E_PAD, 0.7, np.float32), np.arange(E_PAD, dtype=np.int32),
                  size=1.0, rays=rays, cam=cam, seed=23)


def scene_overflow(far_first: bool):
    """16 walls of 16 touching hairs (one segment each, along y, tau = 0.9), the walls stacked
    along x: a ray along x through them meets 16 to 32 hairs (> k = 8). ``far_first``: the rays
    travel -x, so Morton order (low x first) visits the far walls first; else +x, near first."""
    r = 0.02
    x = 0.1 + 0.05 * np.arange(16)
    z = 0.5 + (np.arange(16) - 7.5) * 1.8 * r
    xx, zz = np.meshgrid(x, z, indexing="ij")
    p0 = np.stack([xx.ravel(), np.full(256, 0.1), zz.ravel()], 1).astype(np.float32)
    p1 = p0.copy()
    p1[:, 1] = 0.9
    s = -1.0 if far_first else 1.0
    start = 3.0 if far_first else -2.0
    rng = np.random.default_rng(22)
    o = np.c_[np.full(R, start), rng.uniform(0.2, 0.8, R), rng.uniform(0.3, 0.7, R)]
    d = np.tile([s, 0.0, 0.0], (R, 1))
    cam = (np.array([start, 0.5, 0.5]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, np.full(256, r, np.float32), np.full(256, 0.9, np.float32),
                  np.arange(256, dtype=np.int32), size=1.0,
                  rays=[(o.astype(np.float32), d.astype(np.float32))], cam=cam, seed=22)


# --------------------------------------------------------------------------------------------
# The case table
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Case:
    """A named extreme case and its stated tolerances.

    t: |t_kernel - t_oracle| <= t_rtol * t + t_atol * size (+ the hit's conditioning, see the
    module docstring); band: the ambiguity band factor; trans_rtol: any-hit transmittance,
    relative (float32 products of up to 256 factors); f_atol: cone cases, |f_analytic -
    f_exact| of kept fragments (model error; the oracle's integration error, 3e-3, on top).
    render: "ray", "cone" or None (reason in ``note``); render_slow: that render only under the
    slow marker (its own compilation), a fast variant noted. ``note``: the documented status or
    fallback where exact handling is impossible. ``xfail``: {check: reason} for checks failing
    because of a library bug (strict: they fail until it is fixed, then must be unmarked).
    """

    name: str
    make: Callable[[], Geo]
    what: str
    t_rtol: float = 16 * EPS
    t_atol: float = 1e-6
    band: float = 8.0
    trans_rtol: float = 2e-5
    variants: tuple = ("aabb", "hybrid")
    slow_variants: tuple = ()  # variants whose kernels compile for an odd shape: slow only
    render: str | None = "ray"
    render_slow: bool = False
    slow: bool = False
    rounds: int = ROUNDS
    f_atol: float | None = None
    visible: bool = True  # the render must show some hair (else it tests nothing)
    note: str = ""
    xfail: dict = dataclasses.field(default_factory=dict)


CASES = [
    *(Case(f"radius_{f:.0e}", scene_radius(f), f"hair radius {f:g} x scene size",
           visible=f >= 1e-3) for f in (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1)),
    Case("offset_1e5", scene_offset(1e5), "scene 20 units wide, offset by 1e5 on every axis"),
    Case("offset_1e6", scene_offset(1e6), "scene 20 units wide, offset by 1e6 on every axis "
         "(float32 spacing 1/16 > hair radius 0.04)"),
    Case("camera_far_1e4", scene_camera_far, "camera 1e4 scene sizes away", visible=False,
         note="hits within 8 eps x 1e4 of a rim are undecidable; the framed render (fov "
              "0.009 deg, own compilation) is slow, the fast one uses fov 40"),
    Case("camera_inside", scene_camera_inside, "camera inside the groom; 16 rays start inside "
         "a hair", note="a ray starting inside a hair hits its exit (ray_cylinder's rule)"),
    Case("rays_parallel", scene_parallel, "rays exactly parallel to segments (d = +-z): on the "
         "axis, at r/2, on the rim radius, at 1.5 r"),
    Case("rays_perpendicular", scene_perpendicular, "rays exactly perpendicular to segments "
         "(d.w == 0: side test only)"),
    Case("rays_axis_aligned", scene_axis_rays, "rays along +-x, +-y, +-z (zero components, "
         "-0.0, origins in a box's face plane)"),
    Case("grazing_tangent", scene_grazing, "rays tangent to a cylinder, and at r (1 -+ 1e-3)",
         note="exactly tangent rays are undecidable (counted); t of near-tangent hits is "
              "sqrt-conditioned (tolerance widened by the oracle's own sensitivity)"),
    Case("zero_length", scene_zero_length, "every 4th segment zero-length (p1 == p0)",
         note="zero-length segments are never hit (an invisible primitive, ray_cylinder)"),
    Case("sub_epsilon", scene_sub_epsilon, "segments of 1 ulp and 1e-7 length (discs)",
         note="side hits of a sub-epsilon segment are undecidable (band > length); end-on "
              "rays through the centre must hit"),
    Case("doubling_back", scene_doubling_back, "hairpins retracing their points (coincident "
         "reversed cylinders) and 170-degree zigzags"),
    Case("one_point_star", scene_one_point_star, "256 segments with one common midpoint "
         "(identical Morton codes)"),
    Case("one_point_same", scene_one_point_same, "256 identical segments: 256 hits at one "
         "distance per ray", note="ties at the k-th distance: any k of them are a valid list"),
    Case("deep_tree", scene_deep_tree, "a radix-tree chain of depth > 64 (one-bit Morton codes,"
         " TRBVH off), positions from 2^-21 to 1", rounds=0,
         note="the walk is stackless (threaded layout): depth costs nothing"),
    Case("one_segment", scene_one_segment, "a single segment (E = 1, the tree is one leaf)",
         slow_variants=("hybrid",), render_slow=True,
         note="E = 1 compiles its own kernels: AABB fast; hybrid and render slow"),
    Case("one_strand", scene_one_strand, "one curly strand of 256 segments"),
    Case("tiny_box_1e5", scene_tiny_box(100_000), "1e5 segments in a 1e-3 box",
         t_atol=1e-5, slow_variants=("hybrid",), rounds=0, render_slow=True,
         note="fast run: AABB tree, no TRBVH; render, hybrid and 3 rounds in the slow cases"),
    Case("tiny_box_1e6", scene_tiny_box(1_000_000), "1e6 segments in a 1e-3 box",
         t_atol=1e-5, slow=True),
    Case("transparency_0", scene_transparency(0.0), "opaque hair (tau = 0)"),
    Case("transparency_1", scene_transparency(1.0), "invisible hair (tau = 1)", visible=False),
    Case("light_inside_hair", scene_light_inside, "point light at the groom's centre"),
    Case("light_on_hair", scene_light_on_hair, "point lights on a hair's surface and on its "
         "axis", note="the shadow ray ends on that hair: its hit at t = tmax is undecidable"),
    Case("shadow_acne", scene_acne, "shadow rays leaving the lit side of a convex strand",
         note="the origin segment is excluded (anyhit.shadow_kernel); lit-side rays must be 1"),
    Case("cone_spread_0", scene_cone(0.0), "cone half-angle 0 (the axis ray)", render=None,
         f_atol=0.0, note="no camera has a zero spread (fov > 0): kernel checks only"),
    Case("cone_spread_pixel", scene_cone(math.tan(math.radians(FOV / 2)) / IMAGE),
         f"cone of one whole pixel (fov {FOV:g}, {IMAGE} px)", render="cone", f_atol=0.01,
         note="analytic: the rectangle model of the capped cylinder errs at segment ends"),
    Case("cone_spread_90deg", scene_cone_wide,
         "cone of 90 degrees (half-angle 45)", render="cone", render_slow=True, f_atol=0.1,
         note="analytic ignores perspective across the disc (documented error ~ tan_a); rays5 "
              "exact vs its 5 rays; render (fov 172 deg) slow"),
    Case("overflow_far_first", lambda: scene_overflow(True), "16 walls of hairs: 16-32 hits "
         "per ray (> k = 8), the far ones visited first"),
    Case("overflow_near_first", lambda: scene_overflow(False), "16 walls of hairs: 16-32 hits "
         "per ray (> k = 8), the near ones visited first"),
]
CASE = {c.name: c for c in CASES}
KERNEL_CASES = [c for c in CASES if not c.name.startswith("cone_")]
CONE_CASES = [c for c in CASES if c.name.startswith("cone_")]


def _param(case, *extra, check=None, slow=False):
    marks = [pytest.mark.slow] if case.slow or slow else []
    if check and check in case.xfail:
        marks.append(pytest.mark.xfail(strict=True, reason=case.xfail[check]))
    return pytest.param(case.name, *extra, id="-".join([case.name, *map(str, extra)]),
                        marks=marks)


# --------------------------------------------------------------------------------------------
# Oracle with an ambiguity band
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Trees and kernels (compiled once per shape: trees and prims are arguments)
# --------------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("cutoff",))
def run_closest(tree, prims, o, d, cutoff="exact"):
    kern = closest_kernel(tree, prims, o, d, k=K, cutoff=cutoff)
    return run_pool(kern, o.shape[0], o.shape[0], lanes=LANES, refill_every=4)[0]


@jax.jit
def run_shadow(tree, prims, o, d, tmax, skip):
    kern = shadow_kernel(tree, prims, o, d, tmax, skip, threshold=THRESHOLD)
    return run_pool(kern, o.shape[0], o.shape[0], lanes=LANES, refill_every=4)[0]


@functools.partial(jax.jit, static_argnames=("coverage", "cutoff"))
def run_cone(tree, prims, o, d, tan, coverage, cutoff="exact"):
    kern = cone_kernel(tree, prims, o, d, tan, k=K, cutoff=cutoff, coverage=coverage,
                       coverage_rule=True, q=4)
    return run_pool(kern, o.shape[0], o.shape[0], lanes=LANES, refill_every=4)[0]


@jax.jit
def hybrid_leaves_padded(perm, p0, p1, radius, factor):
    """``hybrid.hybrid_leaves`` with its [K, ...] OBB arrays padded to [E, ...] (rows K.. zero):
    the same rule and frames (``hybrid.obb_choice``, ``obb.obb_frame``) in fixed shapes, so that
    one compilation serves every case (the library's version sizes them by the data-dependent
    K, which recompiles its eager ops per case). ``test_hybrid_padding_matches_library``
    checks it against the library's."""
    a, b, r = p0[perm], p1[perm], radius[perm]
    lo = jnp.minimum(a, b) - r[:, None]
    hi = jnp.maximum(a, b) + r[:, None]
    choose = hybrid.obb_choice(lo, hi, a, b, r, factor)
    slot = jnp.cumsum(choose.astype(jnp.int32)) - 1
    frames = jax.vmap(lambda q0, q1: obb_frame(tuple(q0), tuple(q1)))(a, b)
    length = jax.vmap(lambda q0, q1: segment_length(tuple(q0), tuple(q1)))(a, b)
    size = jnp.stack([r, length], 1)
    dst = jnp.where(choose, slot, a.shape[0])
    return hybrid.ObbLeaves(leaf_slot=jnp.where(choose, slot, -1).astype(jnp.int32),
                            matrix=jnp.zeros_like(frames).at[dst].set(frames, mode="drop"),
                            size=jnp.zeros_like(size).at[dst].set(size, mode="drop"))


def np_tree(res):
    return jax.tree_util.tree_map(np.asarray, res)


@functools.cache
def geo_of(name) -> Geo:
    return CASE[name].make()


def segments_of_geo(g: Geo) -> Segments:
    return Segments(p0=g.p0, p1=g.p1, radius=g.r, transparency=g.tau, colors=None,
                    default_transparency=0.0, default_color=(1.0, 1.0, 1.0), strand=g.strand)


def tree_depth(parent):
    """Depth (edges from the root) of the deepest node of a parent array."""
    parent = np.asarray(parent)
    depth = np.zeros(parent.shape[0], np.int64)
    node = np.arange(parent.shape[0])
    while (parent[node] >= 0).any():
        up = parent[node] >= 0
        depth += up
        node = np.where(up, parent[node], node)
    return int(depth.max())


@functools.cache
def bvh_of(name):
    g = geo_of(name)
    seg = segments_of_geo(g)
    lo, hi = seg.bounds()
    bvh = bvh_build.build(lo, hi, seg.centroids(), rounds=CASE[name].rounds)
    return bvh, {"sah": float(sah_cost(bvh.children, bvh.lo, bvh.hi)),
                 "depth": tree_depth(bvh.parent)}


@functools.cache
def tree_of(name, variant):
    """The case's threaded tree (Morton order, no camera): AABB, or hybrid with padded OBBs."""
    g = geo_of(name)
    bvh, _ = bvh_of(name)
    obb = None
    if variant == "hybrid":
        obb = hybrid_leaves_padded(bvh.perm, jnp.asarray(g.p0), jnp.asarray(g.p1),
                                   jnp.asarray(g.r), jnp.float32(15.0))
    return layout.thread(bvh, obb)


_EYE = "eye" in inspect.signature(driver.build_tree).parameters


@functools.cache
def render_tree(name):
    """The tree as the renderer builds it (driver.build_tree, AABB, near-first for the eye)."""
    g = geo_of(name)
    kw = {"eye": g.cam[0]} if _EYE else {}
    return driver.build_tree(segments_of_geo(g), "aabb", CASE[name].rounds, 15.0, **kw)


@functools.cache
def prims_of(name):
    return Prims.from_segments(segments_of_geo(geo_of(name)))


@functools.cache
def truth_primary(name):
    g = geo_of(name)
    return oracle_truth(g.o, g.d, g.p0, g.p1, g.r, 0.0, FAR, CASE[name].band)


@functools.cache
def truth_shadow(name):
    g = geo_of(name)
    return oracle_truth(g.so, g.sd, g.p0, g.p1, g.r, 0.0, g.stmax, CASE[name].band)


def _tol(case, size):
    return lambda t: case.t_rtol * abs(t) + case.t_atol * size


def _at_finite(at):
    depth, trans, count = (np.asarray(a) for a in at)
    used = np.arange(depth.shape[-1])[None, :] < np.asarray(count).reshape(-1, 1)
    return np.isfinite(trans).all() and np.isfinite(depth[used]).all()


# --------------------------------------------------------------------------------------------
# Measurements (shared by the tests and experiments/extremes_report.py)
# --------------------------------------------------------------------------------------------


def measure_closest(name, variant):
    case, g = CASE[name], geo_of(name)
    res = np_tree(run_closest(tree_of(name, variant), prims_of(name), jnp.asarray(g.o),
                              jnp.asarray(g.d)))
    truth = truth_primary(name)
    tol = _tol(case, g.size)
    opaque = np.flatnonzero(g.tau <= 0).tolist()
    probs, errs, rels, amb, at_errs, trel = [], [0.0], [0.0], 0, [0.0], [0.0]
    must = {}
    for i, p in g.must_hit:
        must.setdefault(i, []).append(p)
    for i in range(R):
        pr, er, rl, am = check_k_nearest(res["frag_prim"][i], res["frag_t"][i], truth[i], tol,
                                         must.get(i, ()), opaque)
        probs += [f"ray {i}: {p}" for p in pr]
        errs += er
        rels += rl
        amb += am
        tr = truth[i]
        trel += [abs(float(t) - tr.exact[int(p)]) / tr.exact[int(p)] for p, t in
                 zip(res["frag_prim"][i], res["frag_t"][i]) if p >= 0 and int(p) in tr.exact
                 and tr.exact[int(p)] > 0]
        if 0 < len(tr.exact) <= K and set(tr.possible) == set(tr.certain) == set(tr.exact):
            want = float(np.prod(g.tau[list(tr.exact)].astype(np.float64)))
            got = float(atmod.at_total(atmod.ATState(*(a[i] for a in res["at"]))))
            at_errs.append(abs(got - want))
            if abs(got - want) > 1e-5 * want + 1e-7:
                probs.append(f"ray {i}: AT total {got:.7g}, product of taus {want:.7g}")
    if not _at_finite(res["at"]):
        probs.append("non-finite AT state")
    _, stats = bvh_of(name)
    if not np.isfinite(stats["sah"]):
        probs.append(f"SAH cost not finite: {stats['sah']}")
    return {"problems": probs, "t_abs": max(errs), "t_rel": max(trel), "t_ratio": max(rels),
            "undecidable": amb, "at_err": max(at_errs), "overflow": res["overflow"],
            "culled": res["culled_full"],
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


# --- cones ------------------------------------------------------------------------------------


def _onb64(d):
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
    e1, e2 = _onb64(d64)
    v = off[None, :, :1] * e1[:, None, :] + off[None, :, 1:] * e2[:, None, :]  # [C, 5, 3]
    dd = d64[:, None, :] + float(np.float32(tan)) * v
    nrm = np.linalg.norm(dd, axis=-1)
    org = np.broadcast_to(np.asarray(o, np.float64)[:, None, :], dd.shape)
    return org.reshape(-1, 3), (dd / nrm[..., None]).reshape(-1, 3), nrm.reshape(-1)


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
        if not np.isfinite(res[key]).all():
            probs.append(f"non-finite {key}")
    if not _at_finite(res["at"]):
        probs.append("non-finite AT state")
    f = res["frag_f"]
    if ((f < 0) | (f > 1)).any():
        probs.append(f"coverage outside [0, 1]: {f[(f < 0) | (f > 1)]}")
    frags = int((res["frag_prim"] >= 0).sum())
    tol = _tol(case, g.size)
    if coverage == "rays5":
        truth = truth_cone_rays5(name)
        for c in range(R):
            tr, counts = truth[c]
            pr, er, rl, am = check_k_nearest(res["frag_prim"][c], res["frag_t"][c], tr, tol)
            probs += [f"cone {c}: {p}" for p in pr]
            errs += er
            rels += rl
            amb += am
            for p, fk in zip(res["frag_prim"][c], f[c]):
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
            for p, fk, tk in zip(res["frag_prim"][c], f[c], res["frag_t"][c]):
                if p < 0:
                    continue
                cone = (g.o[c], g.d[c], float(np.float32(g.tan)), 0.0)
                fe = oracle.coverage_exact_np(cone, g.p0[p], g.p1[p], g.r[p], n=1 << 13)
                lo_f, hi_f = fe, fe
                if g.tan > 0:
                    # At an interior joint the model drops the cap's half-ellipse (it lies in
                    # the neighbour's rectangle); the capped cylinder has it: allow its area.
                    w = _unit(g.p1[p].astype(np.float64) - g.p0[p])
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


# --- end-to-end renders -----------------------------------------------------------------------


def render_config(name, method="ray", tile_pixels=0, fov=None, cutoff="exact"):
    g = geo_of(name)
    pos, tgt = g.cam
    view = _unit(tgt - pos)
    up = [0.0, 0.0, 1.0] if abs(view[2]) < 0.9 else [0.0, 1.0, 0.0]
    raw = {
        "name": name,
        "image": {"width": IMAGE, "height": IMAGE, "background": list(BACKGROUND)},
        "camera": {"position": [float(c) for c in pos], "target": [float(c) for c in tgt],
                   "up": up, "fov": fov or g.fov},
        "render": {"method": method, "rate": RATE if method == "ray" else 1, "cutoff": cutoff,
                   "lanes": LANES, "bvh": "aabb", "trbvh_rounds": ROUNDS,  # unused: own tree
                   "tile_pixels": tile_pixels, "fragments": K},
        "lights": [json.loads(json.dumps(lt)) for lt in g.lights],
    }
    return config_from_dict(raw)


def render_case(name, method="ray", tile_pixels=0, fov=None, cutoff="exact"):
    g = geo_of(name)
    cfg = render_config(name, method, tile_pixels, fov, cutoff)
    tree, stats = render_tree(name)
    lo, hi = segments_of_geo(g).bounds()
    cam = camera_from_config(cfg.camera, cfg.image.width, cfg.image.height, lo.min(0), hi.max(0))
    scene = driver.Scene(prims=prims_of(name), tree=tree, camera=cam,
                         lights=Lights.from_config(cfg.lights),
                         num_strands=int(np.unique(g.strand).size), bvh=stats)
    return driver.render(cfg, scene)


def measure_render(name, method=None, fov=None):
    method = method or CASE[name].render
    out = render_case(name, method, fov=fov)
    probs = []
    for key in ("image", "alpha", "tests"):
        bad = np.size(out[key]) - int(np.isfinite(out[key]).sum())
        if bad:
            probs.append(f"{key} has {bad} non-finite values")
    img, alpha = out["image"], out["alpha"]
    if (img < 0).any():
        probs.append("negative image values")
    if ((alpha < 0) | (alpha > 1)).any():
        probs.append(f"alpha outside [0, 1]: {alpha.min()} .. {alpha.max()}")
    if "fragment_overflow_samples" not in out["status"]:
        probs.append("no fragment_overflow_samples in status")
    return {"problems": probs, "alpha_mean": float(np.mean(alpha)),
            "hair_pixels": int((alpha > 0).sum()), "out": out,
            "overflow_samples": out["status"].get("fragment_overflow_samples")}


# --------------------------------------------------------------------------------------------
# Tests: the case table
# --------------------------------------------------------------------------------------------


def _fail(probs, limit=12):
    if probs:
        pytest.fail(f"{len(probs)} problem(s):\n" + "\n".join(probs[:limit]))


@pytest.mark.parametrize("name, variant", [
    _param(c, v, check=f"closest-{v}", slow=v in c.slow_variants)
    for c in KERNEL_CASES for v in c.variants])
def test_closest_k_matches_oracle(name, variant):
    m = measure_closest(name, variant)
    _fail(m["problems"])
    assert m["hits"] > 0


@pytest.mark.parametrize("name, variant", [
    _param(c, v, check=f"anyhit-{v}", slow=v in c.slow_variants)
    for c in KERNEL_CASES for v in c.variants])
def test_anyhit_transmittance_matches_oracle(name, variant):
    m = measure_shadow(name, variant)
    _fail(m["problems"])


@pytest.mark.parametrize("name", [
    _param(c, check="render", slow=c.render_slow) for c in CASES if c.render])
def test_render_is_finite(name):
    m = measure_render(name)
    _fail(m["problems"])
    if CASE[name].visible:
        assert m["hair_pixels"] > 0, "the render shows no hair: the case tests nothing"


@pytest.mark.slow
def test_render_is_finite_camera_far_framed():
    """The far camera with a field of view that frames the groom (its own compilation)."""
    m = measure_render("camera_far_1e4", fov=FOV_FAR)
    _fail(m["problems"])
    assert m["hair_pixels"] > 0


@pytest.mark.skipif(not HAVE_CONE, reason="cone tracer absent: cone cases not covered")
@pytest.mark.parametrize("name, coverage", [
    _param(c, cov, check=f"cone-{cov}") for c in CONE_CASES for cov in ("rays5", "analytic")])
def test_cone_walk_matches_oracle(name, coverage):
    m = measure_cone(name, "aabb", coverage)
    _fail(m["problems"])
    assert m["fragments"] > 0


# --------------------------------------------------------------------------------------------
# Tests: properties of single cases
# --------------------------------------------------------------------------------------------


def _padded_and_bvh(name):
    g = geo_of(name)
    bvh, _ = bvh_of(name)
    ours = hybrid_leaves_padded(bvh.perm, jnp.asarray(g.p0), jnp.asarray(g.p1),
                                jnp.asarray(g.r), jnp.float32(15.0))
    return g, bvh, jax.tree_util.tree_map(np.asarray, ours)


def test_hybrid_padding_follows_the_rule():
    """The suite's padded OBB leaves: the paper's rule (AABB volume > 15 x OBB volume, never a
    zero-length segment) and the host frame builder's frames (``obb_frames_np``)."""
    from hairjax.geometry.obb import obb_frames_np

    g, bvh, ours = _padded_and_bvh("zero_length")
    perm = np.asarray(bvh.perm)
    a, b, r = g.p0[perm].astype(np.float64), g.p1[perm].astype(np.float64), g.r[perm]
    ext = np.maximum(a, b) - np.minimum(a, b) + 2 * r[:, None]
    length = np.linalg.norm(b - a, axis=1)
    choose = (length > 0) & (ext.prod(1) > 15.0 * (2 * r) ** 2 * length)
    np.testing.assert_array_equal(ours.leaf_slot >= 0, choose)
    k = int(choose.sum())
    assert 0 < k < len(perm)
    np.testing.assert_array_equal(ours.leaf_slot[choose], np.arange(k))
    np.testing.assert_allclose(ours.matrix[:k], obb_frames_np(a[choose], b[choose]), atol=1e-6)
    np.testing.assert_allclose(ours.size[:k], np.c_[r[choose], length[choose]], rtol=1e-6)
    assert not ours.matrix[k:].any()


@pytest.mark.slow
def test_hybrid_padding_matches_library():
    """... and equals ``hybrid.hybrid_leaves`` (rows 0..K-1); slow: the library's eager ops
    compile for the data-dependent K."""
    g, bvh, ours = _padded_and_bvh("zero_length")
    lib = hybrid.hybrid_leaves(bvh.perm, g.p0, g.p1, g.r, factor=15.0, storage="matrix")
    np.testing.assert_array_equal(ours.leaf_slot, np.asarray(lib.leaf_slot))
    k = lib.count
    np.testing.assert_allclose(ours.matrix[:k], np.asarray(lib.matrix), atol=1e-6)
    np.testing.assert_array_equal(ours.size[:k], np.asarray(lib.size))


def test_deep_tree_needs_no_stack():
    """The deep_tree case's radix tree is a chain deeper than a 64-entry stack would allow;
    the threaded walk's results (test_closest_k_matches_oracle[deep_tree-*]) are exact."""
    _, stats = bvh_of("deep_tree")
    assert stats["depth"] > 64, stats
    m = measure_closest("deep_tree", "aabb")
    _fail(m["problems"])


def test_transparency_extremes_render():
    """tau = 1: every hair is invisible, the image is exactly the background and alpha 0;
    tau = 0: a sample is fully covered or not, alpha is a multiple of 1 / RATE^2."""
    clear = render_case("transparency_1")
    np.testing.assert_array_equal(clear["alpha"], 0.0)
    np.testing.assert_array_equal(clear["image"], np.broadcast_to(
        np.float32(BACKGROUND), clear["image"].shape))
    opaque = render_case("transparency_0")
    steps = opaque["alpha"] * RATE * RATE
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-5)
    assert opaque["alpha"].max() > 0


def test_one_point_same_ties_are_counted_as_overflow():
    """256 hits at one distance: the list keeps k of them (any k is exact) and every ray with
    more than k hits reports its overflow (the ties are tested, then fall off the list)."""
    m = measure_closest("one_point_same", "aabb")
    _fail(m["problems"])
    many = np.array([len(t.exact) > K for t in truth_primary("one_point_same")])
    assert many.sum() > 10
    assert (m["overflow"][many] > 0).all()


# --- item 2: fragment-list overflow ------------------------------------------------------------


def _overflow_run(name, kernel):
    g = geo_of(name)
    if kernel == "ray":
        return measure_closest(name, "aabb")
    res = np_tree(run_cone(tree_of(name, "aabb"), prims_of(name), jnp.asarray(g.o),
                           jnp.asarray(g.d), jnp.zeros((R,), jnp.float32), "rays5"))
    probs = []
    for i, tr in enumerate(truth_primary(name)):  # zero spread: the fragments are the ray hits
        pr, _, _, _ = check_k_nearest(res["frag_prim"][i], res["frag_t"][i], tr,
                                      _tol(CASE[name], 1.0))
        probs += [f"cone {i}: {p}" for p in pr]
    return {"problems": probs, "overflow": res["overflow"], "culled": res["culled_full"],
            "res": res}


_OVERFLOW_PARAMS = [(k, n) for k in ("ray", "cone")
                    for n in ("overflow_far_first", "overflow_near_first")]


def test_overflow_scenes_keep_the_k_nearest():
    """More than k hits along every ray: the kept list is still exactly the k nearest."""
    for name in ("overflow_far_first", "overflow_near_first"):
        assert min(len(t.exact) for t in truth_primary(name)) > K
        for kernel in ("ray", "cone"):
            _fail(_overflow_run(name, kernel)["problems"])


@pytest.mark.parametrize("kernel, name", _OVERFLOW_PARAMS)
def test_fragment_overflow_is_counted_per_sample(kernel, name):
    """Every ray meets 16+ hairs, k = 8: each must report it (never a silent drop): a hit that
    found the list full (overflow) or, under the exact cut-off, a node culled beyond the k-th."""
    m = _overflow_run(name, kernel)
    assert ((m["overflow"] > 0) | (m["culled"] > 0)).all(), (m["overflow"], m["culled"])


@pytest.mark.parametrize("kernel, name", _OVERFLOW_PARAMS)
def test_fragments_beyond_k_reach_adaptive_transparency(kernel, name):
    """Every hit the walk finds reaches AT, kept in the list or not: AT's total transmittance is
    the product over all hits, except on a ray that reports nodes culled beyond its full list
    (the exact cut-off's price), whose total can only be higher."""
    m = _overflow_run(name, kernel)
    total = np.asarray(m["res"]["at"][1])[:, -1].astype(np.float64)
    want = np.array([np.prod(geo_of(name).tau[list(t.exact)].astype(np.float64))
                     for t in truth_primary(name)])
    culled = m["culled"] > 0
    np.testing.assert_allclose(total[~culled], want[~culled], rtol=1e-4)
    assert (total[culled] >= want[culled] * (1 - 1e-4)).all()
    if name == "overflow_far_first":  # far hits come first: nothing left to cull
        assert not culled.any()


def samples_over_k(name, cutoff="exact"):
    """How many of the render's sample rays (its camera, jitter and seed) have more than K
    exact oracle hits: the samples whose fragment list must overflow."""
    from hairjax.camera import tile_rays

    g = geo_of(name)
    cfg = render_config(name, cutoff=cutoff)
    lo, hi = segments_of_geo(g).bounds()
    cam = camera_from_config(cfg.camera, IMAGE, IMAGE, lo.min(0), hi.max(0))
    ids = np.arange(IMAGE * IMAGE)
    origin, dirs = tile_rays(cam, jnp.asarray(ids % IMAGE, jnp.int32),
                             jnp.asarray(ids // IMAGE, jnp.int32), cfg.render.rate,
                             seed=cfg.render.seed)
    dirs = np.asarray(dirs).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(origin), dirs.shape)
    truth = oracle_truth(o, dirs, g.p0, g.p1, g.r, 0.0, FAR, 0.0)
    return sum(len(t.exact) > K for t in truth)


@pytest.mark.parametrize("name", ["overflow_far_first", "overflow_near_first"])
def test_fragment_overflow_reported_in_render_status(name):
    """The render's status counts every sample with more than k hits (exact cut-off; the
    renderer orders the tree near-first for its camera, so both scenes are near-first): as a
    list overflow or as nodes culled beyond the k-th hit."""
    m = measure_render(name)
    _fail(m["problems"])
    want = samples_over_k(name)
    assert want > 50
    st = m["out"]["status"]
    flagged = st["fragment_overflow_samples"] + st["culled_beyond_k_samples"]
    assert flagged >= want, (st, want)
    assert flagged <= 2 * st["samples"]


@functools.cache
def _paper_walls():
    """The walls seen from 20 away with the paper's cut-off (1.13): every hit lies within 1.13 x
    the nearest, so all are found; (result, [(hits within 1.13 x, nearest first)] per ray)."""
    name = "overflow_near_first"
    g = geo_of(name)
    o = g.o.copy()
    o[:, 0] = -20.0
    res = np_tree(run_closest(tree_of(name, "aabb"), prims_of(name), jnp.asarray(o),
                              jnp.asarray(g.d), cutoff="paper"))
    within = []
    for tr in oracle_truth(o, g.d, g.p0, g.p1, g.r, 0.0, FAR, 0.0):
        near = sorted(tr.exact, key=lambda p: (tr.exact[p], p))
        within.append([p for p in near if tr.exact[p] <= 1.13 * tr.exact[near[0]] * (1 - 1e-6)])
    return res, within


def test_paper_cutoff_reports_the_overflow():
    res, within = _paper_walls()
    for i, w in enumerate(within):
        assert len(w) > K
        np.testing.assert_array_equal(res["frag_prim"][i], w[:K])
        assert res["overflow"][i] > 0


def test_paper_cutoff_overflow_count_is_exact():
    """Every hit found beyond the list is counted once: overflow = hits found - k (the walls'
    two hairs per wall are met in either order, so some nearer hits displace kept ones)."""
    res, within = _paper_walls()
    np.testing.assert_array_equal(res["overflow"], [len(w) - K for w in within])


# --- item 3: determinism -----------------------------------------------------------------------


@pytest.mark.skipif(not HAVE_CONE, reason="cone tracer absent")
def test_cone_render_deterministic_across_runs_and_tile_sizes():
    a = render_case("cone_spread_pixel", "cone")
    b = render_case("cone_spread_pixel", "cone")
    c = render_case("cone_spread_pixel", "cone", tile_pixels=64)
    assert a["tiles"] == 1 and c["tiles"] == 4
    assert (a["alpha"] > 0).any()
    for key in ("image", "alpha", "tests"):
        np.testing.assert_array_equal(a[key], b[key])
        np.testing.assert_array_equal(a[key], c[key])


# --- shadows through the renderer's passes -------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("shading",))
def _passes(tree, prims, lights, points, prim, t, view, shading):
    """transmittance_pass + shading_pass on one fragment per sample [S] at ``points``."""
    from hairjax.render.passes import shading_pass, transmittance_pass

    s = points.shape[0]
    pts = points[:, None, None, :]
    ok = jnp.ones((s, 1, 1), bool)
    trans, _ = transmittance_pass(tree, prims, lights, pts, prim[:, None], ok,
                                  threshold=THRESHOLD, lanes=LANES, refill_every=4)
    tau = jax.vmap(prims.tau)(prim)
    at = jax.vmap(lambda z, tt: atmod.at_insert(atmod.at_init(K), z, tt))(t, tau)
    rgb, alpha = shading_pass(prims, lights, shading, view, prim[:, None], (1.0 - tau)[:, None],
                              t[:, None], at, pts, ok, trans, jnp.asarray(BACKGROUND))
    return trans[:, 0, 0, :], rgb, alpha


def _run_passes(name, lights):
    g = geo_of(name)
    t, prim = first_hits(g)
    hit = prim >= 0
    pts = (g.o.astype(np.float64) + np.where(hit, t, 0)[:, None] * g.d).astype(np.float32)
    cfg = render_config(name)
    lt = Lights.from_config([LightConfig(**x) for x in lights])
    trans, rgb, alpha = _passes(tree_of(name, "aabb"), prims_of(name), lt, jnp.asarray(pts),
                                jnp.asarray(np.maximum(prim, 0), jnp.int32),
                                jnp.asarray(np.where(hit, t, 0), jnp.float32), jnp.asarray(g.d),
                                cfg.shading)
    return hit, np.asarray(trans), np.asarray(rgb), np.asarray(alpha), pts


def _light_tables(lights):
    return [{k: (tuple(v) if isinstance(v, list) else v) for k, v in x.items()} for x in lights]


def test_no_self_shadowing_acne_through_the_transmittance_pass():
    """The renderer's transmittance pass on points exactly on the lit side of a convex strand
    (the camera rays' first hits), lights on the camera's side: every point is fully lit."""
    g = geo_of("shadow_acne")
    hit, trans, rgb, _, _ = _run_passes("shadow_acne", _light_tables(g.lights))
    assert hit.sum() > R // 2
    np.testing.assert_array_equal(trans[hit], 1.0)
    assert np.isfinite(rgb).all()


def test_light_exactly_at_a_shading_point():
    """A point light placed exactly at a shading point: zero-length shadow ray (lit), the
    inverse-square irradiance clamped (MIN_LIGHT_DIST): finite colour, no NaN."""
    hit, _, _, _, pts = _run_passes("light_on_hair", _light_tables(geo_of("light_on_hair").lights))
    i = int(np.flatnonzero(hit)[0])
    at_point = [{"kind": "point", "position": tuple(float(c) for c in pts[i]),
                 "intensity": 1e-6}, {"kind": "directional", "direction": (0.0, 0.0, -1.0)}]
    hit, trans, rgb, alpha, _ = _run_passes("light_on_hair", at_point)
    assert trans[i, 0] == 1.0
    assert np.isfinite(rgb).all() and np.isfinite(alpha).all() and (rgb >= 0).all()
