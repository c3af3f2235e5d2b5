"""Camera: rays through pixel grids, cone footprints, jitter keys and automatic framing."""

import itertools
import math

import jax
import numpy as np
import pytest

from hairjax import ConfigError
from hairjax.camera import (
    auto_frame,
    camera_from_config,
    jitter_offsets,
    make_camera,
    pixel_coords,
    pixel_footprint_angle,
    primary_ray,
    subpixel_cone,
    tile_cones,
    tile_rays,
)
from hairjax.config import config_from_dict

rays = jax.jit(tile_rays, static_argnums=3)  # eager vmapped threefry is slow, and jit is the use


def cam(width=8, height=6, fov=40.0):
    return make_camera((3.0, -20.0, 5.0), (1.0, 0.0, 2.0), (0.0, 0.0, 1.0), fov, width, height)


def plane(c, d):
    """Image-plane (x, y) at unit distance where direction d crosses it."""
    d = np.asarray(d, np.float64)
    z = d @ c.forward
    return d @ c.right / z, d @ c.up / z


def angle(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return math.atan2(np.linalg.norm(np.cross(a, b)), a @ b)


def test_centre_ray_hits_the_target():
    odd = make_camera((3.0, -20.0, 5.0), (1.0, 0.0, 2.0), (0.0, 0.0, 1.0), 40.0, 5, 7)
    o, d = primary_ray(odd, 2, 3, 0, 0, 1)
    to_target = (odd.target - odd.position) / np.linalg.norm(odd.target - odd.position)
    np.testing.assert_allclose(o, odd.position)
    np.testing.assert_allclose(d, to_target, atol=1e-6)
    even = cam()  # the centre is the corner between pixels: jitter (0, 0) of pixel (4, 3)
    _, d = primary_ray(even, 4, 3, 0, 0, 1, jitter=(0.0, 0.0))
    np.testing.assert_allclose(d, to_target, atol=1e-6)


def test_row_zero_is_the_top_and_column_zero_the_left():
    c = cam()
    _, d = primary_ray(c, 0, 0, 0, 0, 1)
    x, y = plane(c, d)
    assert x < 0 < y


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_subpixel_rays_lie_inside_the_pixel_and_are_symmetric(n):
    c = cam()
    for px, py in [(0, 0), (5, 2), (7, 5)]:
        _, dirs = tile_rays(c, np.array([px]), np.array([py]), n)
        xy = np.array([plane(c, d) for d in np.asarray(dirs[0])])
        x0 = (2 * px / c.width - 1) * c.tan_half_x
        x1 = (2 * (px + 1) / c.width - 1) * c.tan_half_x
        y0 = (1 - 2 * py / c.height) * c.tan_half_y
        y1 = (1 - 2 * (py + 1) / c.height) * c.tan_half_y
        eps = 1e-6
        assert np.all((xy[:, 0] > x0 + eps) & (xy[:, 0] < x1 - eps))
        assert np.all((xy[:, 1] < y0 - eps) & (xy[:, 1] > y1 + eps))
        np.testing.assert_allclose(np.linalg.norm(dirs[0], axis=-1), 1.0, atol=1e-6)
        grid = xy.reshape(n, n, 2)  # [sy, sx]
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        np.testing.assert_allclose(xy.mean(0), centre, atol=1e-6)
        np.testing.assert_allclose(grid + grid[::-1, ::-1] - 2 * centre, 0.0, atol=1e-6)
        # one sub-pixel step apart, evenly
        if n > 1:
            np.testing.assert_allclose(np.diff(grid[..., 0], axis=1), (x1 - x0) / n, rtol=1e-4)


def test_tile_functions_agree_with_the_scalar_ones_and_jit():
    c = cam()
    px, py = pixel_coords(c.width, 10, 5)
    _, dirs = rays(c, px, py, 3)
    _, axes, tans = jax.jit(tile_cones, static_argnums=3)(c, px, py, 3)
    for i, s in itertools.product(range(5), range(9)):
        _, d = primary_ray(c, int(px[i]), int(py[i]), s % 3, s // 3, 3)
        _, a, t = subpixel_cone(c, int(px[i]), int(py[i]), s % 3, s // 3, 3)
        np.testing.assert_allclose(dirs[i, s], d, atol=1e-6)
        np.testing.assert_allclose(axes[i, s], a, atol=1e-6)
        np.testing.assert_allclose(tans[i, s], t, rtol=1e-5)
    assert [(int(a), int(b)) for a, b in zip(px, py)] == [(2, 1), (3, 1), (4, 1), (5, 1), (6, 1)]


def test_footprint_angle_is_the_centre_pixels_angle():
    c = cam(64, 48, 30.0)
    exact = 2 * math.atan(math.tan(math.radians(15.0)) / 48)
    assert pixel_footprint_angle(c) == pytest.approx(exact, rel=1e-9)
    # centre pixels subtend a little more than the average fov / height (tan x / x at fov / 2)
    assert pixel_footprint_angle(c) == pytest.approx(math.radians(30.0) / 48, rel=0.03)
    _, _, t = subpixel_cone(c, 32, 24, 0, 0, 1)
    assert 2 * math.atan(float(t)) == pytest.approx(pixel_footprint_angle(c), rel=1e-3)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_cones_of_the_grid_tile_the_pixel(n):
    c = cam(32, 32, 50.0)

    def cone(px, py, sx, sy):
        return [np.asarray(v, np.float64) for v in subpixel_cone(c, px, py, sx, sy, n)]

    def check(a, b, exact):
        (_, da, ta), (_, db, tb) = cone(*a), cone(*b)
        spacing, reach = angle(da, db), math.atan(ta) + math.atan(tb)
        if exact:
            assert reach == pytest.approx(spacing, rel=2e-3)  # touching, no gap, no overlap
        else:
            assert reach >= spacing * (1 - 1e-4)  # may overlap, never a gap

    last = (15, n - 1) if n > 1 else (15, 0)
    first = (16, 0)
    # across the image centre, horizontally and vertically
    check((last[0], 16, last[1], 0), (first[0], 16, first[1], 0), exact=True)
    check((16, last[0], 0, last[1]), (16, first[0], 0, first[1]), exact=True)
    # off-axis, neighbours across the radial line (tangential): touching
    check((last[0], 2, last[1], 0), (first[0], 2, first[1], 0), exact=True)
    # off-axis, neighbours along the radial line (foreshortened): overlapping
    check((29, 16, n - 1, 0), (30, 16, 0, 0), exact=False)
    # diagonal neighbours: a disc inscribed in a square cell cannot reach the corner


def test_jitter_is_deterministic_in_range_and_tile_independent():
    jo = jax.jit(jitter_offsets)
    a = np.asarray(jo(3, 17, 5))
    np.testing.assert_array_equal(a, np.asarray(jitter_offsets(3, 17, 5)))  # jit == eager
    assert not np.array_equal(a, np.asarray(jo(4, 17, 5)))
    assert not np.array_equal(a, np.asarray(jo(3, 18, 5)))
    c = cam()
    px, py = pixel_coords(c.width, 0, 12)
    _, whole = rays(c, px, py, 4, 3)
    _, part = rays(c, px[7:10], py[7:10], 4, 3)
    np.testing.assert_array_equal(whole[7:10], part)
    _, centred = rays(c, px, py, 4)
    assert not np.allclose(whole, centred)
    keys = jax.jit(jax.vmap(lambda s: jitter_offsets(0, 0, s)))(np.arange(4096))
    assert float(keys.min()) >= 0.0 and float(keys.max()) < 1.0
    assert abs(float(keys.mean()) - 0.5) < 0.02


def test_jittered_rays_stay_in_their_subpixel_cell():
    c = cam()
    n = 2
    _, dirs = rays(c, np.array([5]), np.array([2]), n, 11)
    for s, d in enumerate(np.asarray(dirs[0])):
        x, y = plane(c, d)
        u = ((x / c.tan_half_x) + 1) / 2 * c.width - 5  # in [0, 1) across the pixel
        v = (1 - y / c.tan_half_y) / 2 * c.height - 2
        assert (s % n) / n - 1e-5 <= u < (s % n + 1) / n + 1e-5
        assert (s // n) / n - 1e-5 <= v < (s // n + 1) / n + 1e-5


def corners(lo, hi):
    return np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])


@pytest.mark.parametrize("view,aspect,fov", [("back", 1.0, 40.0), ("front", 1.5, 30.0),
                                             ("side", 0.5, 60.0), ("top", 1.0, 40.0),
                                             ((1.0, 2.0, -0.5), 2.0, 20.0)])
def test_auto_frame_keeps_all_corners_in_view_and_fills_it(view, aspect, fov):
    rng = np.random.default_rng(0)
    lo = rng.uniform(-30, 0, 3)
    hi = lo + rng.uniform(1, 60, 3)
    pos, target, up = auto_frame(lo, hi, fov, aspect, view, (0.0, 0.0, 1.0))
    h = 300
    c = make_camera(pos, target, up, fov, round(h * aspect), h)
    rel = corners(lo, hi) - c.position
    z = rel @ c.forward
    assert np.all(z > 0)
    fx = np.abs(rel @ c.right / z) / c.tan_half_x
    fy = np.abs(rel @ c.up / z) / c.tan_half_y
    assert np.all(fx <= 1.0 + 1e-6) and np.all(fy <= 1.0 + 1e-6)
    # filled: the tightest corner sits at the margin (1/1.05 of the half-width), not far inside
    assert max(fx.max(), fy.max()) == pytest.approx(1 / 1.05, rel=0.02)


def test_auto_frame_of_a_point_stays_finite():
    pos, target, _ = auto_frame((1, 1, 1), (1, 1, 1), 40.0, 1.0, "back")
    assert np.all(np.isfinite(pos)) and np.linalg.norm(pos - target) > 0


def test_camera_from_config_manual_and_auto():
    lo, hi = np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0])
    cc = config_from_dict({"camera": {"position": [0, 10, 0], "up": [0, 0, 1]}}).camera
    c = camera_from_config(cc, 40, 20, lo, hi)
    np.testing.assert_allclose(c.target, [0, 0, 0])  # no target: the box centre
    np.testing.assert_allclose(c.forward, [0, -1, 0], atol=1e-7)
    assert (c.width, c.height, c.fov) == (40, 20, 40.0)
    auto = camera_from_config(config_from_dict({}).camera, 40, 20, lo, hi)
    assert auto.position[1] > hi[1]  # "back" = the +y side


def test_degenerate_cameras_raise_config_errors():
    with pytest.raises(ConfigError, match="camera.up"):
        make_camera((0, 0, 5), (0, 0, 0), (0, 0, 1), 40.0, 4, 4)
    with pytest.raises(ConfigError, match="camera.target"):
        make_camera((1, 1, 1), (1, 1, 1), (0, 0, 1), 40.0, 4, 4)
