"""The extreme cases' scenes, part 2: degenerate shapes (zero-length and sub-epsilon
segments, ties, one segment, dense boxes, deep trees, walls of hair), lights in the hair, cones."""

from __future__ import annotations

import numpy as np

from hairjax.bench.extremes.geo import (
    DEFAULT_LIGHTS,
    E_PAD,
    FOV,
    FOV_90,
    R,
    aim,
    finish,
    first_hits,
    groom_points,
    perp,
    segments_of_points,
    unit,
)
from hairjax.bench.extremes.scenes import scene_camera_inside, scene_groom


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
        w = unit(p1[e].astype(np.float64) - p0[e])
        if j < 16:  # end-on through the centre, from outside the groom (+y side or above)
            w = w if w[1] >= 0 or w[2] > 0 else -w
            start = p0[e] + 0.3 * w
            rays.append((start.astype(np.float32)[None], (-w).astype(np.float32)[None]))
            must.append((j, e))
        else:  # oblique
            d = unit(-w + 0.5 * perp(w[None])[0])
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
        w = unit(rng.normal(size=3))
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
    w = np.round(unit(rng.normal(size=(E_PAD, 3))) * 256) / 1024.0
    c = np.full(3, 0.5)
    p0 = (c - w).astype(np.float32)
    p1 = (c + w).astype(np.float32)
    assert (0.5 * (p0 + p1) == np.float32(0.5)).all()
    r = np.full(E_PAD, 2e-3, np.float32)
    strand = np.arange(E_PAD, dtype=np.int32)
    cam = (np.array([0.5, -2.0, 0.6]), c)
    o, d = aim(rng, cam[0], p0, p1, r, 32, spread=0.3)
    d2 = unit(c - cam[0] + 0.002 * rng.normal(size=(16, 3))).astype(np.float32)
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
    w = unit(p1[0].astype(np.float64) - p0[0])
    mid = 0.5 * (p0[0].astype(np.float64) + p1[0])
    rays = [aim(rng, mid + 2.0 * unit(rng.normal(size=(24, 3))), p0, p1, r, 24)]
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
        w = unit(rng.normal(size=(n, 3)))
        p0 = (c - 2.5e-5 * w).astype(np.float32)
        p1 = (c + 2.5e-5 * w).astype(np.float32)
        r = np.full(n, 2e-6 if n <= 200_000 else 6e-7, np.float32)
        centre = lo + 0.5 * size
        cam = (centre + 5.0 * size * unit([0.1, -1.0, 0.2]), centre)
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
    w = unit(p1[e1].astype(np.float64) - p0[e1])
    n = perp(w[None])[0]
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
    w = np.round(unit(rng.normal(size=(E_PAD, 3))) * 64) / 2.0**16  # dyadic: exact midpoints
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

