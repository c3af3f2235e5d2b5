"""Gradients of the analytic coverage and the chord points on the gradient path, float64:
finite everywhere (``jax_debug_nans``), equal to central finite differences, and the 5-ray
estimate's gradient zero.

Each check first shows the failure it guards against where one exists (the plain autodiff of
the corner area is NaN on most rectangles), so the test can fail.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hairjax.diff.coverage import chord_coverage
from hairjax.geometry import Cone, cone_coverage_analytic, cone_coverage_rays5
from hairjax.geometry import coverage as cov


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def _rect_grad(corner):
    """grad of disc_rect_fraction in (u0, u1, v0, v1, radius), the corner area ``corner``."""
    def frac(u0, u1, v0, v1, rad):
        rs = rad
        a0, a1, b0, b1 = (jnp.clip(x / rs, -1.0, 1.0) for x in (u0, u1, v0, v1))
        area = corner(a0, b0) - corner(a1, b0) - corner(a0, b1) + corner(a1, b1)
        return area / math.pi
    return jax.jit(jax.vmap(jax.grad(frac, argnums=(0, 1, 2, 3, 4))))


def _random_rects(n, seed=0):
    rng = np.random.default_rng(seed)
    u = np.sort(rng.uniform(-2.0, 2.0, (n, 2)), axis=1)
    v = np.sort(rng.uniform(-2.0, 2.0, (n, 2)), axis=1)
    return u[:, 0], u[:, 1], v[:, 0], v[:, 1], rng.uniform(0.5, 1.5, n)


# tangent and degenerate cases: (u0, u1, v0, v1, radius)
DEGENERATE = [
    (-5.0, 5.0, 1.0, 2.0, 1.0),  # band tangent to the disc from outside
    (-5.0, 5.0, -1.0, 1.0, 1.0),  # band tangent from inside (both edges)
    (-5.0, 5.0, -2.0, -1.0, 1.0),  # tangent from below
    (-5.0, 5.0, -0.1, 0.1, 1.0),  # band through the centre
    (0.0, 5.0, -5.0, 5.0, 1.0),  # an edge through the centre
    (math.sqrt(0.5), 5.0, math.sqrt(0.5), 5.0, 1.0),  # a corner on the circle
    (-5.0, 5.0, -5.0, 5.0, 1.0),  # the whole disc
    (-1.0, 1.0, -1.0, 1.0, 1.0),  # edges on the disc's bounding box
    (-5.0, 5.0, -0.5, 0.5, 1e-20),  # a tiny disc
    (-5.0, 5.0, 0.3, 0.3, 1.0),  # a zero-width band
    (-5.0, 5.0, 0.999999, 1.000001, 1.0),  # a hair-thin band at the rim
]


def test_plain_autodiff_of_the_corner_area_is_nan():
    # the blocker: without the custom JVP, 0 x inf reaches most gradients
    grads = _rect_grad(cov._corner_area.fun)(*_random_rects(399))
    nan = np.any(~np.isfinite(np.stack(grads)), axis=0)
    assert nan.sum() > 300


def test_rect_fraction_gradient_is_finite_and_exact():
    args = _random_rects(399)
    grads = np.stack(_rect_grad(cov._corner_area)(*args))  # [5, n]
    assert np.all(np.isfinite(grads))
    # central differences, float64, on each input
    frac = jax.jit(jax.vmap(cov.disc_rect_fraction))
    h = 1e-6
    for j in range(5):
        up = [np.array(a) for a in args]
        dn = [np.array(a) for a in args]
        up[j] = up[j] + h
        dn[j] = dn[j] - h
        fd = (np.asarray(frac(*up)) - np.asarray(frac(*dn))) / (2 * h)
        np.testing.assert_allclose(grads[j], fd, atol=1e-7, rtol=1e-6)


def test_rect_fraction_degenerate_cases_finite_under_debug_nans():
    cols = [np.array(c, np.float64) for c in zip(*DEGENERATE)]
    with jax.debug_nans(True):
        grads = np.stack(_rect_grad(cov._corner_area)(*cols))
    assert np.all(np.isfinite(grads))
    assert not np.all(np.isfinite(np.stack(_rect_grad(cov._corner_area.fun)(*cols))))


def _cone_at(px, py, tan_a=0.01):
    """A cone from the origin along +z through the point (px, py) tan_a-units off-axis."""
    d = np.array([px * tan_a * 2, py * tan_a * 2, 1.0])
    d = d / np.linalg.norm(d)
    return Cone((0.0, 0.0, 0.0), tuple(d), tan_a, 0.0)


def _coverage_fn(k=4):
    """f(cone, seg[7]) -> (coverage, points [3 x k]) of the gradient path."""
    def fn(d, tan_a, seg):
        cone = Cone((0.0, 0.0, 0.0), (d[0], d[1], d[2]), tan_a, 0.0)
        f, pts = chord_coverage(cone, tuple(seg[0:3]), tuple(seg[3:6]), seg[6], True, True, k)
        return f, jnp.stack(pts)
    return fn


def _pixel_grid(n, tan_a):
    """Axes of an n x n grid of touching cones (pixel pitch 2 tan_a at unit depth)."""
    i = np.arange(n) - (n - 1) / 2
    x, y = np.meshgrid(i * 2 * tan_a, i * 2 * tan_a)
    d = np.stack([x.ravel(), y.ravel(), np.ones(n * n)], 1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _crossing_hairs(rng, n, widths_px, depth=100.0, tan_a=0.01, pix=8):
    """n random straight segments crossing an pix x pix pixel window at ``depth``, as [n, 7]
    (p0, p1, r); width in pixels ``widths_px`` [n]."""
    pitch = 2 * tan_a * depth  # one pixel at that depth
    c = rng.uniform(-pix / 4, pix / 4, (n, 2)) * pitch
    ang = rng.uniform(0, np.pi, n)
    tilt = rng.uniform(-0.5, 0.5, n)  # along the view, so depths vary
    w = np.stack([np.cos(ang), np.sin(ang), tilt], 1)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    half = rng.uniform(0.3, 1.0, n) * pix * pitch
    mid = np.concatenate([c, np.full((n, 1), depth)], 1)
    p0, p1 = mid - half[:, None] * w, mid + half[:, None] * w
    return np.concatenate([p0, p1, (0.5 * widths_px * pitch)[:, None]], 1)


def _grid_cover(fn, dirs, tan_a):
    """[n_pix] coverage of one segment by every cone of the grid, and its jacobian [n_pix, 7]."""
    one = lambda seg, d: fn(d, tan_a, seg)[0]
    cover = jax.vmap(one, in_axes=(None, 0))
    return jax.jit(cover), jax.jit(jax.jacrev(cover))


def test_chord_coverage_matches_the_forward():
    rng = np.random.default_rng(1)
    tan_a, dirs = 0.01, _pixel_grid(8, 0.01)
    segs = _crossing_hairs(rng, 12, rng.uniform(0.05, 4.0, 12))
    cover, _ = _grid_cover(_coverage_fn(), dirs, tan_a)

    def forward(seg, d):
        cone = Cone((0.0, 0.0, 0.0), (d[0], d[1], d[2]), tan_a, 0.0)
        ch = cone_coverage_analytic(cone, tuple(seg[:3]), tuple(seg[3:6]), seg[6], 0.0, 1e30,
                                    k=4, end0=True, end1=True, points="chord")
        return ch.coverage, jnp.stack([ch.px, ch.py, ch.pz])

    fwd = jax.jit(jax.vmap(forward, in_axes=(None, 0)))
    pts_fn = jax.jit(jax.vmap(lambda s, d: _coverage_fn()(d, tan_a, s), in_axes=(None, 0)))
    for seg in segs:
        f_ref, p_ref = fwd(seg, dirs)
        _, p = pts_fn(seg, dirs)
        np.testing.assert_allclose(np.asarray(cover(seg, dirs)), f_ref, atol=1e-12)
        hit = np.asarray(f_ref) > cov.COVERAGE_MIN
        np.testing.assert_allclose(np.asarray(p)[hit], np.asarray(p_ref)[hit], atol=1e-9)


def test_subpixel_strands_gradients_agree_with_fd():
    """Strands 0.05-0.5 px wide over an 8 x 8 pixel window: on >= 99% of the covered pixels the
    coverage's gradient (endpoints and radius) is within 1% of central differences."""
    rng = np.random.default_rng(2)
    tan_a, dirs = 0.01, _pixel_grid(8, 0.01)
    segs = _crossing_hairs(rng, 40, rng.uniform(0.05, 0.5, 40))
    cover, jac = _grid_cover(_coverage_fn(), dirs, tan_a)
    good = total = 0
    for seg in segs:
        f = np.asarray(cover(seg, dirs))
        g = np.asarray(jac(seg, dirs))  # [n_pix, 7]
        fd = np.zeros_like(g)
        for j in range(7):
            h = 1e-6 * (2 * tan_a * 100.0 if j < 6 else seg[6])  # of a pixel, of the radius
            e = np.zeros(7)
            e[j] = h
            fd[:, j] = (np.asarray(cover(seg + e, dirs)) - np.asarray(cover(seg - e, dirs))) / (
                2 * h)
        covered = f > 1e-6
        err = np.linalg.norm(g - fd, axis=1) / np.maximum(np.linalg.norm(fd, axis=1), 1e-300)
        good += int(np.sum(err[covered] <= 0.01))
        total += int(np.sum(covered))
    assert total > 100
    assert good >= 0.99 * total, f"{good} of {total} covered pixels within 1%"


def test_rays5_coverage_gradient_is_zero():
    """The 5-ray estimate counts hits: piecewise constant, so its gradient is exactly 0 (the
    gradient path uses the analytic coverage)."""
    rng = np.random.default_rng(3)
    tan_a, dirs = 0.01, _pixel_grid(4, 0.01)
    segs = _crossing_hairs(rng, 8, rng.uniform(1.0, 4.0, 8), pix=4)

    def rays5(seg, d):
        cone = Cone((0.0, 0.0, 0.0), (d[0], d[1], d[2]), tan_a, 0.0)
        return cone_coverage_rays5(cone, tuple(seg[:3]), tuple(seg[3:6]), seg[6], 0.0, 1e30,
                                   paper_rule=False).coverage

    cover = jax.jit(jax.vmap(rays5, in_axes=(None, 0)))
    jac = jax.jit(jax.jacrev(jax.vmap(rays5, in_axes=(None, 0))))
    assert sum(float(np.sum(cover(s, dirs))) for s in segs) > 1.0  # it does see the hairs
    for seg in segs:
        assert np.all(np.asarray(jac(seg, dirs)) == 0.0)


def _extreme_segments():
    """[n, 7] segments of the edge cases, for a cone along +z from the origin, tan_a 0.01."""
    z = 100.0
    return np.array([
        [-5, 0, z, 5, 0, z, 1.0],  # tangent: the band's edge on the rim (R = 1 at z = 100)
        [-5, 2, z, 5, 2, z, 1.0],  # tangent from outside
        [-5, 0, z, 5, 0, z, 0.5],  # through the centre
        [0, 0, z, 0, 0, z + 3, 0.3],  # end-on (parallel to the axis)
        [0.5, 0, z, 0.5, 0, z + 3, 0.3],  # end-on, off-axis
        [0.2, 0.1, z, 0.2, 0.1, z, 0.3],  # zero length
        [-5, 0.1, z, 5, 0.1, z, 0.0],  # zero radius
        [-5, 0, z, 0, 0, z, 0.2],  # ending at the axis
        [0.3, 0.2, z, 3, 2, z + 1, 0.2],  # ending inside the disc
        [-5, 0, 1e6, 5, 0, 1e6, 1e4],  # far from the origin (R = 1e4)
        [-1e-7, 0, z, 1e-7, 0, z, 1e-6],  # tiny
        [-5, 0, 0.0, 5, 0, 0.0, 0.01],  # at the apex (R = 0)
        [-5, 1.0, z, 5, 1.0, z, 1e-9],  # a hair-thin band at the rim
    ], np.float64)


def test_chord_coverage_gradients_finite_on_extreme_cases():
    fn = _coverage_fn()
    d = np.array([0.0, 0.0, 1.0])

    def scalar(seg):
        f, pts = fn(d, 0.01, seg)
        return f + 1e-3 * jnp.sum(pts)

    grad = jax.jit(jax.vmap(jax.grad(scalar)))
    segs = _extreme_segments()
    with jax.debug_nans(True):
        g = np.asarray(grad(segs))
    assert np.all(np.isfinite(g))
    assert np.any(g[:3, :6] != 0.0)  # the tangent and crossing cases do move


def test_random_crossing_hairs_finite_under_debug_nans():
    """Random hairs 0.05-4 px wide crossing a pixel grid: coverage and point gradients finite."""
    rng = np.random.default_rng(4)
    tan_a, dirs = 0.01, _pixel_grid(6, 0.01)
    segs = _crossing_hairs(rng, 64, rng.uniform(0.05, 4.0, 64), pix=6)
    fn = _coverage_fn()

    def scalar(seg):
        f, pts = jax.vmap(lambda d: fn(d, tan_a, seg))(dirs)
        return jnp.sum(f) + 1e-3 * jnp.sum(pts)

    grad = jax.jit(jax.vmap(jax.grad(scalar)))
    with jax.debug_nans(True):
        g = np.asarray(grad(segs))
    assert np.all(np.isfinite(g)) and np.any(g != 0)
