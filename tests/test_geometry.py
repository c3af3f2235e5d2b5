"""hairjax.geometry (ray/cylinder, slabs, OBB frames, cone boxes) against the float64 oracle.

Every jitted function below is compiled once per module and vmapped over a batch of random
cases. Tolerances are stated in units of scale = |o - p0| + L + r (the size of the numbers the
float32 code subtracts): float32 rounding of the ray origin alone is ~6e-8 scale.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hairjax.geometry import (
    cone_aabb,
    cone_obb,
    obb_frame,
    obb_frames_np,
    point_to_local,
    ray_aabb,
    ray_cylinder,
    ray_obb,
    ray_obb_cylinder,
    safe_inv,
    safe_inv3,
)
from hairjax.oracle import cone_contains_np, ray_aabb_np, ray_cylinder_np

N = 4096
TBIG = 1e30


def T(a):
    return tuple(a[..., k] for k in range(3))


@jax.jit
@jax.vmap
def cyl(o, d, p0, p1, r, tmin, tmax):
    return ray_cylinder(T(o), T(d), T(p0), T(p1), r, tmin, tmax)


@jax.jit
@jax.vmap
def aabb(o, d, lo, hi, tmin, tmax):
    return ray_aabb(T(o), safe_inv3(T(d)), T(lo), T(hi), tmin, tmax)


@jax.jit
@jax.vmap
def cone_box(o, d, tan_a, r0, lo, hi, tmin, tmax):
    return cone_aabb(T(o), safe_inv3(T(d)), T(d), tan_a, T(lo), T(hi), tmin, tmax, r0)


@jax.jit
@jax.vmap
def frames(p0, p1):
    return obb_frame(T(p0), T(p1))


@jax.jit
@jax.vmap
def obb_tests(m, r, length, o, d, tan_a, tmin, tmax):
    ray = ray_obb(m, r, length, T(o), T(d), tmin, tmax)
    cone = cone_obb(m, r, length, T(o), T(d), tan_a, tmin, tmax)
    return ray, cone, ray_obb_cylinder(m, r, length, T(o), T(d), tmin, tmax)


@jax.jit
@jax.vmap
def to_local(m, p):
    return point_to_local(m, T(p))


def f32(*xs):
    return [np.asarray(x, np.float32) for x in xs]


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def scene(rng, dist, offset=0.0, n=N):
    """Random segments (r ~ 1, L in [0.5, 8]) and unit rays from ``dist`` away aimed near them."""
    p0 = rng.normal(size=(n, 3)) + offset
    ax = unit(rng.normal(size=(n, 3)))
    length = rng.uniform(0.5, 8.0, n)
    r = rng.uniform(0.3, 1.5, n)
    p1 = p0 + ax * length[:, None]
    tgt = (
        p0
        + ax * (rng.uniform(-0.2, 1.2, n) * length)[:, None]
        + rng.normal(size=(n, 3)) * r[:, None]
    )
    d = unit(rng.normal(size=(n, 3)))
    o = tgt - d * dist
    return f32(o, d, p0, p1, r)


def run_cyl(o, d, p0, p1, r, tmin=0.0, tmax=TBIG):
    n = o.shape[0]
    tm = np.full(n, tmin, np.float32)
    tx = np.full(n, tmax, np.float32)
    h, t, u, nx, ny, nz = (np.asarray(x) for x in cyl(o, d, p0, p1, r, tm, tx))
    return h, t, u, np.stack([nx, ny, nz], axis=1)


def robust_mask(o, d, p0, p1, r, delta, tmin=0.0, tmax=TBIG):
    """Cases whose oracle answer does not change when the solid grows/shrinks by delta."""
    p0, p1 = p0.astype(np.float64), p1.astype(np.float64)
    w = unit(p1 - p0)
    dl = delta[:, None] * w
    hg = ray_cylinder_np(o, d, p0 - dl, p1 + dl, r + delta, tmin, tmax)[0]
    hs = ray_cylinder_np(o, d, p0 + dl, p1 - dl, r - delta, tmin, tmax)[0]
    return hg == hs


def scale_of(o, p0, p1, r):
    o, p0, p1 = (x.astype(np.float64) for x in (o, p0, p1))
    return np.linalg.norm(o - p0, axis=1) + np.linalg.norm(p1 - p0, axis=1) + r


def check_vs_oracle(o, d, p0, p1, r, t_tol, n_tol, tmin=0.0, tmax=TBIG):
    """Hit agreement outside the grazing band delta = 1e-7 scale; t, u, n within tolerance on
    cases at least 1e-3 r + 1e-6 scale from grazing. Returns the hit fraction."""
    h, t, u, n = run_cyl(o, d, p0, p1, r, tmin, tmax)
    for a in (t, u, n):
        assert np.isfinite(a).all()
    ho, to, uo, no = ray_cylinder_np(o, d, p0, p1, r, tmin, tmax)
    scale = scale_of(o, p0, p1, r)
    band = robust_mask(o, d, p0, p1, r, 1e-7 * scale, tmin, tmax)
    assert np.all((h == ho) | ~band), np.flatnonzero((h != ho) & band)[:5]
    safe = robust_mask(o, d, p0, p1, r, 1e-3 * r + 1e-6 * scale, tmin, tmax) & h & ho
    length = np.linalg.norm(p1.astype(np.float64) - p0, axis=1)
    assert np.all(np.abs(t - to)[safe] <= t_tol * scale[safe])
    assert np.all((np.abs(u - uo) * length)[safe] <= t_tol * scale[safe])
    assert np.all(np.abs(n - no)[safe] <= n_tol)
    assert np.all(np.abs(np.linalg.norm(n[h], axis=1) - 1) < 1e-5)
    return h.mean()


@pytest.mark.parametrize(
    "dist,offset,n_tol",
    [
        (5.0, 0.0, 1e-4),
        (50.0, 0.0, 1e-3),
        (1e3, 0.0, 3e-3),
        (1e4, 0.0, 3e-2),
        (1e3, 1e5, 3e-3),
        (1e3, 1e6, 3e-3),
    ],
)
def test_ray_cylinder_matches_oracle(dist, offset, n_tol):
    rng = np.random.default_rng(int(dist) + int(offset))
    frac = check_vs_oracle(*scene(rng, dist, offset), t_tol=5e-6, n_tol=n_tol)
    assert 0.3 < frac < 0.7  # the cases exercise both hits and misses


def test_ray_cylinder_origins_inside_and_tmin():
    """Origins inside the solid return the exit (n . d > 0); tmin/tmax windows agree."""
    rng = np.random.default_rng(3)
    o, d, p0, p1, r = scene(rng, 5.0)
    w = unit(p1 - p0.astype(np.float64))
    length = np.linalg.norm(p1 - p0.astype(np.float64), axis=1)
    radial = unit(np.cross(w, rng.normal(size=(N, 3))))
    inside = p0 + w * (rng.uniform(0.05, 0.95, N) * length)[:, None]
    inside = inside + radial * (rng.uniform(0, 0.95, N) * r)[:, None]
    o_in = inside.astype(np.float32)
    assert check_vs_oracle(o_in, d, p0, p1, r, t_tol=5e-6, n_tol=1e-4) == 1.0
    h, _, _, n = run_cyl(o_in, d, p0, p1, r)
    assert np.all(np.sum(n * d, axis=1)[h] > 0)
    check_vs_oracle(o, d, p0, p1, r, t_tol=5e-6, n_tol=1e-4, tmin=4.5, tmax=6.0)


def test_reintersection_from_outside_misses():
    """A ray leaving the hit point, offset outwards along n, never hits the convex segment."""
    rng = np.random.default_rng(4)
    for dist in (5.0, 1e3):
        o, d, p0, p1, r = scene(rng, dist)
        h, t, _, n = run_cyl(o, d, p0, p1, r)
        scale = scale_of(o, p0, p1, r)
        p = o + t[:, None] * d.astype(np.float64)
        eps = (1e-4 * r + 1e-6 * scale)[:, None]
        new_o = p + eps * n
        nd = unit(rng.normal(size=(N, 3)))
        nd = np.where(np.sum(nd * n, axis=1, keepdims=True) < 0, -nd, nd)
        h2, _, _, _ = run_cyl(*f32(new_o, nd, p0, p1, r))
        assert not np.any(h2 & h)


def axis_dirs(rng, n):
    """Directions along +-x, +-y, +-z with signed zeros in the other components."""
    k = rng.integers(0, 3, n)
    s = rng.choice([-1.0, 1.0], n)
    zs = rng.choice([-0.0, 0.0], (n, 3))
    d = zs.copy()
    d[np.arange(n), k] = s
    return d.astype(np.float32)


def test_zero_direction_components_and_axis_aligned_segments():
    rng = np.random.default_rng(5)
    o, d, p0, p1, r = scene(rng, 20.0)
    d = axis_dirs(rng, N)
    tgt = p0 + rng.uniform(0, 1, (N, 1)) * (p1 - p0) + rng.normal(size=(N, 3)) * r[:, None]
    o = (tgt - 20.0 * d).astype(np.float32)
    check_vs_oracle(o, d, p0, p1, r, t_tol=5e-6, n_tol=1e-3)
    # Segments along the axes too: rays exactly parallel (cap hits only) and perpendicular.
    ax = axis_dirs(rng, N)
    p1a = (p0 + ax * 3.0).astype(np.float32)
    check_vs_oracle(o, d, p0, p1a, r, t_tol=5e-6, n_tol=1e-3)


def test_parallel_and_perpendicular_rays_exact():
    z, one = np.zeros(4, np.float32), np.ones(4, np.float32)
    p0 = np.stack([z, z, z], 1)
    p1 = np.stack([z, z, 4 * one], 1)
    r = one * 0.5
    # parallel to the axis: at radius 0.3 (hits the p0 cap at t=10), at 0.5 (rim), 0.7 (miss),
    # and from inside going up (exit through the far cap)
    o = np.array([[0.3, 0, -10], [0.5, 0, -10], [0.7, 0, -10], [0, 0.2, 1]], np.float32)
    d = np.array([[0, 0, 1]] * 4, np.float32)
    h, t, u, n = run_cyl(o, d, p0, p1, r)
    assert h.tolist() == [True, True, False, True]
    np.testing.assert_allclose(t[[0, 1, 3]], [10, 10, 3], rtol=1e-6)
    np.testing.assert_allclose(n[[0, 1, 3]], [[0, 0, -1], [0, 0, -1], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(u[[0, 3]], [0, 1])
    # perpendicular: through the axis, tangent (|y| = r), beyond the far cap, at the rim z = 4
    o = np.array([[-10, 0, 2], [-10, 0.5, 2], [-10, 0, 4.5], [-10, 0, 4]], np.float32)
    d = np.array([[1, 0, 0]] * 4, np.float32)
    h, t, u, n = run_cyl(o, d, p0, p1, r)
    assert h.tolist() == [True, True, False, True]
    np.testing.assert_allclose(t[[0, 1, 3]], [9.5, 10, 9.5], rtol=1e-6)
    np.testing.assert_allclose(n[0], [-1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(u[0], 0.5)


def test_degenerate_inputs_never_nan():
    rng = np.random.default_rng(6)
    o, d, p0, p1, r = scene(rng, 10.0, n=N)
    q = N // 8
    p1[:q] = p0[:q]  # zero-length segments: never hit
    r[q : 2 * q] = 0.0  # zero radius: never hit
    d[2 * q : 3 * q] = 0.0  # zero direction
    p1[3 * q : 4 * q] = p0[3 * q : 4 * q] + np.float32(1e-30)  # sub-epsilon segments
    o[4 * q : 5 * q] *= np.float32(1e18)  # absurdly far origins
    p0[5 * q : 6 * q] += np.float32(1e6)  # far from the origin, rays from far too
    p1[5 * q : 6 * q] += np.float32(1e6)
    # grazing: tangent rays perpendicular to the axis at exactly distance r
    g = slice(6 * q, 7 * q)
    w = unit(p1[g] - p0[g].astype(np.float64))
    side = unit(np.cross(w, rng.normal(size=(q, 3))))
    dd = unit(np.cross(w, side))
    d[g] = dd
    o[g] = (p0[g] + 0.5 * (p1[g] - p0[g]) + side * r[g][:, None] - 10 * dd).astype(np.float32)
    # origins exactly on the surface (shadow rays), leaving and entering
    s = slice(7 * q, N)
    o[s] = (p0[s] + 0.5 * (p1[s] - p0[s])).astype(np.float32)
    h, t, u, n = run_cyl(o, d, p0, p1, r)
    for a in (t, u, n):
        assert np.isfinite(a).all()
    assert not h[: 3 * q].any()
    assert np.all((t >= 0) & (t <= TBIG))
    assert np.all((u >= 0) & (u <= 1))


def box_scene(rng, n=N):
    c = rng.normal(size=(n, 3)) * 3
    half = rng.uniform(0.05, 2.0, (n, 3))
    lo, hi = c - half, c + half
    d = unit(rng.normal(size=(n, 3)))
    ax = rng.random(n) < 0.4
    d[ax] = axis_dirs(rng, int(ax.sum()))
    tgt = c + rng.uniform(-1.5, 1.5, (n, 3)) * half
    o = tgt - d * rng.uniform(0.5, 30, (n, 1))
    on_face = rng.random(n) < 0.2  # origins exactly on a face plane
    k = rng.integers(0, 3, n)
    face = np.where(rng.random((n, 1)) < 0.5, lo, hi)
    o[on_face, k[on_face]] = face[on_face, k[on_face]]
    return f32(o, d, lo, hi)


def test_ray_aabb_matches_oracle():
    rng = np.random.default_rng(7)
    o, d, lo, hi = box_scene(rng)
    tmin = np.zeros(N, np.float32)
    tmax = np.full(N, TBIG, np.float32)
    h, te = (np.asarray(x) for x in aabb(o, d, lo, hi, tmin, tmax))
    assert np.isfinite(te).all()
    ho, to = ray_aabb_np(o, d, lo, hi, 0.0, TBIG)
    eps = 1e-6 * (np.abs(o).max(axis=1) + np.abs(hi - lo).max(axis=1))[:, None]
    hg, _ = ray_aabb_np(o, d, lo - eps, hi + eps, 0.0, TBIG)
    hs, _ = ray_aabb_np(o, d, lo + eps, hi - eps, 0.0, TBIG)
    # conservative: never misses an oracle hit, except rays moving exactly within the plane of
    # a hi face (documented in safe_inv: they can only touch the box's contents)
    in_hi_plane = np.any((d == 0) & (o == hi), axis=1)
    assert np.all(h | ~ho | in_hi_plane)
    assert np.all((h == ho) | (hg != hs))  # extra hits only within 1e-6 scale of the box
    both = h & ho
    assert np.all(np.abs(te - to)[both] <= 1e-5 * (1 + to[both]))
    # rays sliding in a face plane (either sign of zero): in the lo plane inside, in the hi
    # plane outside; origins on a face pointing in (t_enter = 0) or out (touch at t = 0)
    lo1, hi1 = np.zeros((6, 3), np.float32), np.ones((6, 3), np.float32)
    o1 = np.array(
        [[-1, 0, 0.5], [-1, 0, 0.5], [-1, 1, 0.5], [-1, 1, 0.5], [0, 0.5, 0.5], [0, 0.5, 0.5]],
        np.float32,
    )
    d1 = np.array(
        [[1, 0, 0], [1, -0.0, 0], [1, 0, 0], [1, -0.0, 0], [1, 0, 0], [-1, 0, 0]], np.float32
    )
    h1, t1 = aabb(o1, d1, lo1, hi1, np.zeros(6, np.float32), np.full(6, 10, np.float32))
    assert np.asarray(h1).tolist() == [True, True, False, False, True, True]
    np.testing.assert_array_equal(np.asarray(t1), [1, 1, 10, 10, 0, 0])
    inv = [np.float32(safe_inv(jnp.float32(x))) for x in (0.0, -0.0, -1e-30, 2.0)]
    assert inv == [np.float32(1e20), np.float32(1e20), np.float32(-1e20), np.float32(0.5)]


def test_obb_frames():
    rng = np.random.default_rng(8)
    p0 = rng.normal(size=(N, 3)) * 10
    ax = unit(rng.normal(size=(N, 3)))
    ax[:12] = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]] * 2)
    length = rng.uniform(0.5, 8, N)
    p1 = p0 + ax * length[:, None]
    p0, p1 = f32(p0, p1)
    m_np = obb_frames_np(p0, p1)
    m = np.asarray(frames(p0, p1))
    assert m.dtype == np.float32 and m.shape == (N, 3, 4)
    np.testing.assert_allclose(m, m_np, atol=2e-6 * 10)
    for mm in (m, m_np):
        rot = mm[:, :, :3].astype(np.float64)
        eye = np.einsum("eij,ekj->eik", rot, rot)
        np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-6)
        np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.stack(to_local(m, p0), 1), 0.0, atol=1e-6)
    lp1 = np.stack(to_local(m, p1), 1)
    np.testing.assert_allclose(lp1, np.stack([0 * length, 0 * length, length], 1), atol=2e-6 * 8)
    # zero-length segment: identity rotation
    z = obb_frames_np(np.zeros((1, 3)), np.zeros((1, 3)))
    np.testing.assert_array_equal(z[0, :, :3], np.eye(3))
    # surface points (side and caps) of the cylinder lie inside the local box (-r,-r,0)-(r,r,L)
    r = rng.uniform(0.3, 1.5, N)
    w = unit(p1 - p0.astype(np.float64))
    radial = unit(np.cross(w, rng.normal(size=(N, 3))))
    s = rng.uniform(0, 1, N)
    rad = np.where(rng.random(N) < 0.5, 1.0, rng.uniform(0, 1, N))
    s = np.where(rad < 1, np.round(s), s)  # cap points where rad < 1
    surf = p0 + (s * length)[:, None] * w + (rad * r)[:, None] * radial
    ls = np.stack(to_local(m, surf.astype(np.float32)), 1)
    tol = 1e-5 * (10 + length)
    assert np.all(np.abs(ls[:, :2]) <= (r + tol)[:, None])
    assert np.all((ls[:, 2] >= -tol) & (ls[:, 2] <= length + tol))


def test_ray_obb_is_conservative_and_local_cylinder_matches():
    rng = np.random.default_rng(9)
    for dist, offset in ((10.0, 0.0), (1e3, 1e5)):
        o, d, p0, p1, r = scene(rng, dist, offset)
        m = obb_frames_np(p0, p1)
        length = np.linalg.norm(p1 - p0.astype(np.float64), axis=1).astype(np.float32)
        zeros, big = np.zeros(N, np.float32), np.full(N, TBIG, np.float32)
        (hb, tb), (hc, tc), loc = obb_tests(m, r, length, o, d, zeros, zeros, big)
        h, t, _, _ = run_cyl(o, d, p0, p1, r)
        hb, tb = np.asarray(hb), np.asarray(tb)
        assert np.all(hb | ~h) and np.all(np.asarray(hc) | ~h)
        assert np.all(tb[h] <= t[h] + 1e-6 * scale_of(o, p0, p1, r)[h])
        np.testing.assert_array_equal(np.asarray(hc), hb)  # zero spread == ray
        np.testing.assert_array_equal(np.asarray(tc), tb)
        # the leaf-frame cylinder (the OBB fast path) against the oracle, same tolerances
        hl, tl, ul = (np.asarray(x) for x in loc[:3])
        nl = np.stack([np.asarray(x) for x in loc[3:]], 1)
        ho, to, _, no = ray_cylinder_np(o, d, p0, p1, r)
        scale = scale_of(o, p0, p1, r)
        band = robust_mask(o, d, p0, p1, r, 1e-6 * scale)
        assert np.all((hl == ho) | ~band)
        safe = robust_mask(o, d, p0, p1, r, 1e-3 * r + 1e-5 * scale) & hl & ho
        assert np.all(np.abs(tl - to)[safe] <= 1e-5 * scale[safe])
        assert np.all(np.abs(nl - no)[safe] <= 1e-2)
        assert np.isfinite(ul).all() and np.isfinite(nl).all()


def cone_scene(rng, n=2048):
    c = rng.normal(size=(n, 3)) * 3
    half = rng.uniform(0.05, 1.5, (n, 3))
    lo, hi = c - half, c + half
    d = unit(rng.normal(size=(n, 3)))
    ax = rng.random(n) < 0.3
    d[ax] = axis_dirs(rng, int(ax.sum()))
    dist = rng.uniform(1, 20, (n, 1))
    o = c + rng.uniform(-2, 2, (n, 3)) * half - d * dist
    tan_a = np.where(rng.random(n) < 0.1, 0.0, rng.uniform(0, 0.6, n) ** 2)
    r0 = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(0, 0.3, n))
    tmin = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(0, 15, n))
    tmax = np.where(rng.random(n) < 0.5, TBIG, tmin + rng.uniform(0, 15, n))
    return f32(o, d, tan_a, r0, lo, hi, tmin, tmax)


def test_cone_aabb_never_culls_a_touched_box():
    rng = np.random.default_rng(10)
    o, d, tan_a, r0, lo, hi, tmin, tmax = args = cone_scene(rng)
    n = o.shape[0]
    h, te = (np.asarray(x) for x in cone_box(*args))
    assert np.isfinite(te).all()
    cone = (o[:, None], d[:, None], tan_a[:, None], r0[:, None])
    lo64, hi64 = lo.astype(np.float64)[:, None], hi.astype(np.float64)[:, None]
    # (1) points sampled in each box: a miss may contain none, and t_enter bounds their depth
    x = lo64 + rng.random((n, 512, 3)) * (hi64 - lo64)
    inside = cone_contains_np(cone, x, tmin[:, None], tmax[:, None])
    assert not np.any(inside.any(axis=1) & ~h)
    depth = np.sum((x - o[:, None]) * d[:, None], axis=-1)
    first = np.where(inside, depth, np.inf).min(axis=1)
    assert np.all(te[h] <= first[h] + 1e-5 * (1 + np.abs(first[h])))
    # (2) points sampled in each cone, and a small random box around each: all must be hit
    t = tmin + rng.random(n) * (np.minimum(tmax, tmin + 40) - tmin)
    e1 = unit(np.cross(d, rng.normal(size=(n, 3))))
    rad = (r0 + t * tan_a) * np.sqrt(rng.random(n)) * 0.999
    pt = o + t[:, None] * d + rad[:, None] * e1
    half = rng.uniform(0, 0.5, (n, 3)) * rng.random((n, 1))
    lo2, hi2 = f32(pt - half * rng.random((n, 3)), pt + half * rng.random((n, 3)))
    h2, _ = cone_box(o, d, tan_a, r0, lo2, hi2, tmin, tmax)
    contained = cone_contains_np(cone, pt[:, None], tmin[:, None], tmax[:, None])[:, 0]
    assert contained.mean() > 0.95
    assert np.asarray(h2)[contained].all()


def test_zero_spread_cone_equals_ray():
    rng = np.random.default_rng(11)
    o, d, _, _, lo, hi, tmin, tmax = cone_scene(rng)
    zero = np.zeros_like(tmin)
    hc, tc = cone_box(o, d, zero, zero, lo, hi, tmin, tmax)
    hr, tr = aabb(o, d, lo, hi, tmin, tmax)
    np.testing.assert_array_equal(np.asarray(hc), np.asarray(hr))
    np.testing.assert_array_equal(np.asarray(tc), np.asarray(tr))


def test_cone_obb_is_conservative():
    """Points of the cone on the segment's cylinder surface: the cone's OBB test must hit."""
    rng = np.random.default_rng(12)
    o, _, p0, p1, r = scene(rng, 10.0, n=2048)
    n = o.shape[0]
    m = obb_frames_np(p0, p1)
    length = np.linalg.norm(p1 - p0.astype(np.float64), axis=1).astype(np.float32)
    w = unit(p1 - p0.astype(np.float64))
    radial = unit(np.cross(w, rng.normal(size=(n, 3))))
    surf = p0 + (rng.random(n) * length)[:, None] * w + r[:, None] * radial
    # aim each cone off the surface point by up to its own radius there
    tan_a = rng.uniform(0, 0.3, n)
    dist = rng.uniform(2, 20, n)
    ax = unit(rng.normal(size=(n, 3)))
    side = unit(np.cross(ax, rng.normal(size=(n, 3))))
    apex = surf - ax * dist[:, None] + side * (0.99 * dist * tan_a)[:, None]
    apex, ax, tan_a = f32(apex, ax, tan_a)
    zeros, big = np.zeros(n, np.float32), np.full(n, TBIG, np.float32)
    (_, _), (hc, _), _ = obb_tests(m, r, length, apex, ax, tan_a, zeros, big)
    cone = (apex[:, None], ax[:, None], tan_a[:, None], 0.0)
    contained = cone_contains_np(cone, surf[:, None])[:, 0]
    assert contained.mean() > 0.95
    assert np.asarray(hc)[contained].all()
