"""Cone/segment coverage: the paper's 5 rays and the analytic area, against the float64 oracle.

The oracle's ``coverage_exact_np`` traces 2^17 rays of the cone (a sunflower lattice over its
cross-section) against the real capped cylinder; its own error is < 2e-4 (checked below).
"""

import math

import jax
import numpy as np
import pytest
from cone_cases import (
    ANALYTIC,
    AXIS_RAY,
    RAYS5,
    TBIG,
    cases,
    check_points,
    finite,
    padded,
    unit,
)

from hairjax.geometry import disc_rect_fraction, spiral_offsets
from hairjax.oracle import band_fraction_np, coverage_exact_np, coverage_mc_np

N_EXACT = 1 << 17
RECT = padded(jax.jit(jax.vmap(disc_rect_fraction)))


def exact(args, i):
    o, d, tan_a, r0, p0, p1, r = (a[i] for a in args[:7])
    return coverage_exact_np((o, d, tan_a, r0), p0, p1, r, n=N_EXACT)


def test_spiral_offsets_are_the_papers():
    off = spiral_offsets().astype(np.float64)
    i = np.arange(1, 6)
    np.testing.assert_allclose(np.hypot(off[:, 0], off[:, 1]), np.sqrt((i - 0.5) / 4.5), 1e-6)
    phi = (1 + math.sqrt(5)) / 2
    ang = np.angle(off[:, 0] + 1j * off[:, 1])
    np.testing.assert_allclose(np.exp(1j * ang), np.exp(2j * np.pi * i / phi**2), atol=1e-6)


def test_oracle_integration_error():
    """The sunflower lattice reproduces the closed-form band area to < 2e-4; MC within 4 sigma."""
    rng = np.random.default_rng(0)
    args = cases(rng, 8, rng.uniform(-1.2, 1.2, 8), rng.uniform(0.02, 0.6, 8), s0=-50, s1=50)
    for i in range(4):
        ex = exact(args, i)
        off = np.dot(args[4][i] - args[0][i], np.cross(args[1][i], unit(args[5][i] - args[4][i])))
        assert abs(ex - band_fraction_np(1.0, off, args[6][i])) < 2e-4
        mc = coverage_mc_np(
            (args[0][i], args[1][i], 0.01, 0.0),
            args[4][i],
            args[5][i],
            args[6][i],
            n_samples=20000,
            seed=i,
        )
        assert abs(mc - ex) <= 4 * math.sqrt(max(ex * (1 - ex), 1e-4) / 20000)


def test_disc_rect_fraction_closed_form():
    rng = np.random.default_rng(1)
    n = 512
    off, hw = rng.uniform(-1.5, 1.5, n), rng.uniform(0.001, 1.0, n)
    big = np.full(n, 1e6)
    f = np.asarray(
        RECT(*(x.astype(np.float32) for x in (-big, big, off - hw, off + hw, np.ones(n))))
    )
    np.testing.assert_allclose(f, band_fraction_np(1.0, off, hw), atol=2e-6)
    # rectangles: against a 2D sunflower integration (error < 1e-4)
    u0, v0 = rng.uniform(-1.3, 1.0, (2, n))
    u1, v1 = u0 + rng.uniform(0, 1.5, n), v0 + rng.uniform(0, 1.5, n)
    rad = rng.uniform(0.5, 2.0, n)
    f = np.asarray(
        RECT(*(x.astype(np.float32) for x in (u0 * rad, u1 * rad, v0 * rad, v1 * rad, rad)))
    )
    k = np.arange(1 << 17) + 0.5
    rr, th = np.sqrt(k / k.size), k * np.pi * (3 - math.sqrt(5))
    x, y = rr * np.cos(th), rr * np.sin(th)
    for i in range(0, n, 8):
        num = np.mean((x >= u0[i]) & (x <= u1[i]) & (y >= v0[i]) & (y <= v1[i]))
        assert abs(f[i] - num) < 2e-4
    # radius -> 0 is a point test; huge or zero inputs stay finite
    z = np.zeros(4, np.float32)
    f = RECT(z - 1, z + 1, z + np.array([-1, 0.5, -2, 0], np.float32), z + 1, z)
    np.testing.assert_array_equal(np.asarray(f), [1, 0, 1, 1])
    f = RECT(z - 3e38, z + 3e38, z, z + 1e-30, z + np.float32(1e-30))
    assert np.isfinite(np.asarray(f)).all()


def test_analytic_matches_exact_area():
    rng = np.random.default_rng(2)
    groups = [
        # long segments crossing the disc: perpendicular and tilted in depth
        cases(rng, 4, rng.uniform(-1.2, 1.2, 4), rng.uniform(0.01, 0.8, 4)),
        cases(
            rng,
            4,
            rng.uniform(-1.2, 1.2, 4),
            rng.uniform(0.01, 0.8, 4),
            beta=rng.uniform(-0.8, 0.8, 4),
        ),
        # far cones: the apex 1e3 and 1e4 disc radii away
        cases(rng, 2, rng.uniform(-1, 1, 2), rng.uniform(0.05, 0.6, 2), tau=1e3, tan_a=1e-3),
        cases(rng, 2, rng.uniform(-1, 1, 2), rng.uniform(0.05, 0.6, 2), tau=1e4, tan_a=1e-4),
        # a lens-like cone (r0 > 0)
        cases(rng, 2, rng.uniform(-1, 1, 2), rng.uniform(0.05, 0.5, 2), tan_a=0.005, r0=0.5),
        # one end (or both) inside the disc
        cases(
            rng,
            4,
            rng.uniform(-0.9, 0.9, 4),
            rng.uniform(0.02, 0.4, 4),
            s0=rng.uniform(-0.9, 0.3, 4),
            s1=rng.uniform(0.4, 4, 4),
        ),
        # end-on: along the cone axis, the cap disc inside the cone's disc (pi r^2 / pi R^2)
        cases(rng, 2, np.zeros(2), np.array([0.3, 0.5]), beta=np.pi / 2, s0=0.0, s1=2.0),
    ]
    for args in groups:
        res = ANALYTIC(*args)
        finite(res)
        for i in range(args[0].shape[0]):
            ex = exact(args, i)
            assert abs(float(res.coverage[i]) - ex) < 1e-3, (i, float(res.coverage[i]), ex)
            assert bool(res.hit[i]) or ex < 2e-3


def test_rays5_known_parts_within_one_fifth():
    rng = np.random.default_rng(3)
    n = 6  # each case has its own random orientation of the band in the disc
    groups = [
        cases(rng, 2, 0.0, 5.0, s0=-50, s1=50, tau=1000, tan_a=1e-3),  # full cover
        cases(rng, 2, 3.0, 0.5),  # none
        # half-plane: a thick cylinder whose silhouette edge passes through the cone axis
        cases(rng, n, 50.0, 50.0, s0=-500, s1=500, tau=1000, tan_a=1e-3),
        cases(rng, n, 0.0, 0.4),  # centred bands of half-width 0.4 R and 0.9 R
        cases(rng, n, 0.0, 0.9),
    ]
    for args in groups:
        res = RAYS5[(4, False)](*args)
        finite(res)
        for i in range(args[0].shape[0]):
            ex = exact(args, i)
            assert abs(int(res.hits[i]) / 5 - ex) <= 0.2 + 1e-3, (i, int(res.hits[i]), ex)


def test_rays5_statistics_and_paper_rule():
    """Over random bands the 5-ray estimate is nearly unbiased (its worst case, a thin hair
    missed by every ray, is what the analytic mode fixes); the paper rule is applied exactly."""
    rng = np.random.default_rng(4)
    n = 1024
    off, r = rng.uniform(-1.3, 1.3, n), rng.uniform(0.02, 0.8, n)
    args = cases(rng, n, off, r)
    truth = band_fraction_np(1.0, off, r)
    raw = {k: RAYS5[(k, False)](*args) for k in (3, 4)}
    rule = {k: RAYS5[(k, True)](*args) for k in (3, 4)}
    hits = np.asarray(raw[4].hits)
    err = hits / 5 - truth
    assert abs(err.mean()) < 0.02 and np.abs(err).mean() < 0.12
    assert set(np.unique(hits)) == set(range(6))
    for k in (3, 4):
        a, b = raw[k], rule[k]
        finite(a)
        finite(b)
        np.testing.assert_array_equal(np.asarray(a.hits), hits)
        np.testing.assert_array_equal(np.asarray(a.hit), hits >= 1)
        np.testing.assert_allclose(np.asarray(a.coverage), hits / 5, atol=1e-7)
        np.testing.assert_array_equal(np.asarray(b.hit), hits >= 2)
        want = np.where(hits >= 2, np.minimum((hits + 0.2) / 5, 1.0), 0.0)
        np.testing.assert_allclose(np.asarray(b.coverage), want, atol=1e-6)
        for res in (a, b):
            valid = np.asarray(res.valid)
            kept = np.asarray(res.hit)
            np.testing.assert_array_equal(valid.sum(1), np.where(kept, np.minimum(hits, k), 0))
            check_points(res, args, valid)
            t = np.asarray(res.t)
            depth = np.asarray(res.depth)
            assert np.all(depth[kept] <= t[kept].min(1, where=valid[kept], initial=TBIG) + 1e-5)


def test_analytic_fallback_shading_point_for_thin_hair():
    rng = np.random.default_rng(5)
    n = 512
    args = cases(rng, n, rng.uniform(-0.9, 0.9, n), 0.02)
    res = ANALYTIC(*args)
    finite(res)
    between = (np.asarray(res.hits) == 0) & np.asarray(res.hit)
    assert between.sum() > 50  # thin hairs the 5 rays miss, yet ~4% of the disc is covered
    valid = np.asarray(res.valid)
    assert valid[between, 0].all() and not valid[between, 1:].any()
    assert np.all(np.asarray(res.coverage)[between] > 1e-3)
    check_points(res, args, valid & between[:, None])
    # the axis ray's hit when it has one, else the point nearest the axis, normal towards it
    o, d = args[0].astype(np.float64), args[1].astype(np.float64)
    p = np.stack([np.asarray(x)[:, 0] for x in (res.px, res.py, res.pz)], -1)
    nrm = np.stack([np.asarray(x)[:, 0] for x in (res.nx, res.ny, res.nz)], -1)
    axis_pt = o + np.sum((p - o) * d, -1, keepdims=True) * d
    on_axis = np.linalg.norm(axis_pt - p, axis=-1) < 1e-3  # the axis ray's own hit
    assert np.all(np.sum(nrm * d, -1)[between & on_axis] < 1e-6)  # front surface (or tangent)
    assert np.all(np.sum((axis_pt - p) * nrm, -1)[between & ~on_axis] > 0)
    assert (between & on_axis).sum() > 10 and (between & ~on_axis).sum() > 10


@pytest.mark.parametrize("beta", [0.0, 0.6])
def test_joints_tile_without_double_count(beta):
    """A strand cut into 3 collinear segments, joints inside the disc: the pieces' analytic
    coverages (interior ends unflagged) add up to the whole segment's; each ray hits one piece."""
    rng = np.random.default_rng(6)
    n = 64
    off, r = rng.uniform(-0.8, 0.8, n), rng.uniform(0.05, 0.5, n)
    cut = np.sort(rng.uniform(-0.7, 0.7, (2, n)), axis=0)
    seed = int(beta * 10)
    whole = cases(np.random.default_rng(seed), n, off, r, beta=beta, s0=-3, s1=3)
    parts = [
        cases(np.random.default_rng(seed), n, off, r, beta=beta, s0=a, s1=b, end0=e0, end1=e1)
        for a, b, e0, e1 in (
            (-3, cut[0], True, False),
            (cut[0], cut[1], False, False),
            (cut[1], 3, False, True),
        )
    ]
    # Tilted pieces sit at different depths, so each is measured on its own disc radius (a
    # perspective difference ~ tan_a x depth spread / depth ~ 1e-4 here); a double count at a
    # joint would be a band-width share, >= 1e-2.
    total = sum(np.asarray(ANALYTIC(*a).coverage) for a in parts)
    tol = 2e-5 if beta == 0 else 1e-3
    np.testing.assert_allclose(total, np.asarray(ANALYTIC(*whole).coverage), atol=tol)
    # a ray that hits the strand hits some piece; near a joint it may cross two (3D overlap)
    hits = sum(np.asarray(RAYS5[(4, False)](*a).hits) for a in parts)
    assert np.all(hits >= np.asarray(RAYS5[(4, False)](*whole).hits))


def test_zero_spread_is_the_ray_and_degenerate_cases_are_finite():
    rng = np.random.default_rng(7)
    n = 256
    args = cases(rng, n, rng.uniform(-1, 1, n), 0.5, tan_a=0.0, s0=rng.uniform(-1, 0.5, n))
    ray = AXIS_RAY(*args)
    h_ray = np.asarray(ray[0])
    ana, r5 = ANALYTIC(*args), RAYS5[(4, False)](*args)
    finite(ana)
    finite(r5)
    np.testing.assert_array_equal(np.asarray(ana.coverage), h_ray.astype(np.float32))
    np.testing.assert_array_equal(np.asarray(r5.hits), 5 * h_ray)
    np.testing.assert_allclose(np.asarray(r5.t)[:, 0][h_ray], np.asarray(ray[1])[h_ray], rtol=1e-5)
    # degenerate inputs: zero length, zero radius, behind the apex, a 90-degree cone, exactly
    # end-on, far away, huge coordinates
    q = n // 8
    o, d, tan_a, r0, p0, p1, r = (np.array(a) for a in args[:7])
    p1[:q] = p0[:q]
    r[q : 2 * q] = 0
    p0[2 * q : 3 * q] -= 200 * d[2 * q : 3 * q]
    p1[2 * q : 3 * q] -= 200 * d[2 * q : 3 * q]
    tan_a[3 * q : 4 * q] = 1.0
    p1[4 * q : 5 * q] = p0[4 * q : 5 * q] + d[4 * q : 5 * q]
    o[5 * q : 6 * q] += 1e6 * d[5 * q : 6 * q]
    for a in (o, p0, p1):
        a[6 * q : 7 * q] += np.float32(1e7)
    bad = [o, d, tan_a, r0, p0, p1, r, *args[7:]]
    for fn in (ANALYTIC, RAYS5[(3, True)], RAYS5[(4, False)]):
        res = fn(*bad)
        finite(res)
        assert not np.asarray(res.hit)[: 3 * q].any()
        cov = np.asarray(res.coverage)
        assert np.all((cov >= 0) & (cov <= 1))
