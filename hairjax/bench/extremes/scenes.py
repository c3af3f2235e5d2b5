"""The extreme cases' scenes, part 1: the groom at extreme radii, offsets and camera
distances, and rays parallel, perpendicular, axis-aligned or tangent to the hair."""

from __future__ import annotations

import math

import numpy as np

from hairjax.bench.extremes.geo import (
    DEFAULT_LIGHTS,
    R,
    aim,
    finish,
    groom_points,
    perp,
    random_dirs,
    segments_of_points,
    unit,
)


def scene_groom(radius=5e-3, size=1.0, offset=0.0, seed=0, cam_dist=2.5, tau=0.5, lights=None,
                **extra):
    """16 strands x 16 segments (E = 256 = E_PAD, no dummies) in [0, size]^3 + offset; camera
    at ``cam_dist`` scene sizes on the -y side."""
    rng = np.random.default_rng(seed)
    p0, p1, strand = segments_of_points(groom_points(rng, size=size), offset)
    r = np.full(p0.shape[0], radius * size, np.float32)
    centre = np.full(3, 0.5 * size) + offset
    cam = (centre + cam_dist * size * unit([0.0, -1.0, 0.12]), centre)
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


def grid_z(n=16, seg=16, spacing=1.0 / 16, length=1.0):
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
    pz = grid_z(8, 16)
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
    pz = grid_z(8, 16)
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
    w = unit(a1 - a0)
    n = perp(w)
    n = unit(np.cross(w, n) * rng.normal(size=(R, 1)) + n * rng.normal(size=(R, 1)))
    side = unit(np.cross(w, n))  # perpendicular to both: the ray's direction (a side graze)
    mix = rng.uniform(-0.6, 0.6, (R, 1))
    d = unit(side + mix * w)  # tilted along the axis too, still perpendicular to n
    u = rng.uniform(0.2, 0.8, (R, 1))
    scale = np.where(np.arange(R) % 3 == 0, 1.0, np.where(np.arange(R) % 3 == 1, 0.999, 1.001))
    touch = a0 + u * (a1 - a0) + n * (r[e, None] * scale[:, None])
    rays.append(((touch - 2.0 * d).astype(np.float32), d.astype(np.float32)))
    cam = (np.array([0.5, -2.5, 0.5]), np.array([0.5, 0.5, 0.5]))
    return finish(p0, p1, r, np.full(p0.shape[0], 0.5, np.float32), strand, size=1.0,
                  rays=rays, cam=cam, seed=8)

