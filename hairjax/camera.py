"""Pinhole camera: rays and cones through pixels and sub-pixels.

Image convention: ``px`` is the column (0 at the left), ``py`` the row (0 at the top), pixel
centres at +0.5, square pixels; ``fov`` is the vertical field of view. The image plane lies at
unit distance along ``forward``; a point (x, y) on it is the direction forward + x right + y up.

The ray and cone functions are written for ONE pixel index and ONE sub-pixel index (scalars, jnp,
jittable) and ``vmap``-ped at the edge (``tile_rays``, ``tile_cones`` do it for a list of pixels).
Jitter is keyed by (seed, pixel, sample) with ``jax.random.fold_in``, so a pixel's samples never
depend on the tile it was rendered in. The library never calls ``jax.jit`` itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.config import VIEWS
from hairjax.errors import ConfigError

__all__ = [
    "Camera", "auto_frame", "camera_from_config", "jitter_offsets", "make_camera",
    "pixel_coords", "pixel_footprint_angle", "pixel_samples", "primary_ray", "sample_cones",
    "sample_rays", "subpixel_cone", "tile_cones", "tile_rays", "view_direction",
]


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera with an orthonormal basis (build it with :func:`make_camera`).

    A pytree whose every field is a leaf, the field of view and the image size included: a
    pass compiled for one camera serves any other, whatever its size or fov (the shapes it
    compiles for are the tile's, never the image's). The derived scalars are computed once on
    the host and enter the passes as float32 values, rounded as XLA folded them when the size
    and fov were compile-time constants: ``tan_half_*`` from float64, and ``ndc_*`` = 2 x the
    float32 reciprocal of the size (XLA turned ``2 (p / width)`` into ``p x (2 / width)``), so
    that every image is bit-identical to those of the static camera. On the host the fields
    are plain Python numbers.
    """

    position: np.ndarray  # [3] float32 eye
    target: np.ndarray  # [3] float32 look-at point
    forward: np.ndarray  # [3] float32 unit, eye -> target
    right: np.ndarray  # [3] float32 unit, image +x (columns grow to the right)
    up: np.ndarray  # [3] float32 unit, image +y (rows grow downward, so row 0 is the top)
    fov: float  # vertical field of view, degrees
    width: int
    height: int
    tan_half_y: float  # tan(fov / 2): the image plane's half height at unit distance
    tan_half_x: float  # tan_half_y x width / height
    ndc_x: float  # 2 / width (float32): a pixel column's step on [-1, 1]
    ndc_y: float  # 2 / height (float32)


def _camera_leaves(c: Camera):
    # the scalars as 0-d numpy arrays, so that every leaf has a shape and a dtype (the compiled
    # passes key on them); float32 is the passes' precision, the rounding the constants had
    def f32(v):
        return v if hasattr(v, "shape") else np.asarray(v, np.float32)

    def i32(v):
        return v if hasattr(v, "shape") else np.asarray(v, np.int32)

    return ((c.position, c.target, c.forward, c.right, c.up, f32(c.fov), i32(c.width),
             i32(c.height), f32(c.tan_half_y), f32(c.tan_half_x), f32(c.ndc_x),
             f32(c.ndc_y)), None)


jax.tree_util.register_pytree_node(Camera, _camera_leaves, lambda _, ch: Camera(*ch))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def make_camera(position, target, up, fov: float, width: int, height: int) -> Camera:
    """A camera at ``position`` looking at ``target``; ``up`` need not be orthogonal to the view."""
    p, t, u = (np.asarray(v, np.float64) for v in (position, target, up))
    f = t - p
    if not np.linalg.norm(f) > 0:
        raise ConfigError(f"camera.target = {t.tolist()}: equals camera.position")
    f = _unit(f)
    r = np.cross(f, u)
    if not np.linalg.norm(r) > 1e-9 * np.linalg.norm(u):
        raise ConfigError(f"camera.up = {u.tolist()}: parallel to the view direction")
    if not (0.0 < fov < 180.0 and width >= 1 and height >= 1):
        raise ConfigError(f"camera: fov {fov} / size {width}x{height} out of range")
    r = _unit(r)
    p, t, f, r, u = (np.asarray(v, np.float32) for v in (p, t, f, r, np.cross(r, f)))
    tan_y = math.tan(math.radians(fov) / 2.0)
    ndc_x, ndc_y = (float(np.float32(2.0) * (np.float32(1.0) / np.float32(n)))
                    for n in (width, height))
    return Camera(p, t, f, r, u, float(fov), int(width), int(height), tan_y,
                  tan_y * int(width) / int(height), ndc_x, ndc_y)


def view_direction(view) -> np.ndarray:
    """[3] unit direction from the target toward the camera, for a view name or a 3-vector."""
    v = VIEWS[view] if isinstance(view, str) else view
    return _unit(np.asarray(v, np.float64))


def auto_frame(lo, hi, fov: float, aspect: float, view_dir, up=(0.0, 0.0, 1.0), target=None,
               margin: float = 1.05):
    """Place the camera on the ``view_dir`` side of ``target`` (default: the box centre) so that
    all 8 corners of the box [lo, hi] are in view, the tightest one ``margin`` inside the edge.

    Returns ``(position, target, up)`` as float64 [3] arrays; ``up`` is replaced by another axis
    when it is parallel to the view. With the camera at target + d * view_dir, a corner at
    (cx, cy, cz) in the camera basis (right, up, back) is in view iff |cx| <= (d - cz) tan_x and
    |cy| <= (d - cz) tan_y; the smallest such d over the corners is exact, no iteration.
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    t = 0.5 * (lo + hi) if target is None else np.asarray(target, np.float64)
    back = view_direction(view_dir)
    for cand in (up, (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)):
        r = np.cross(-back, np.asarray(cand, np.float64))
        if np.linalg.norm(r) > 1e-6 * np.linalg.norm(cand):
            up_used = np.asarray(cand, np.float64)
            break
    r = _unit(r)
    u = np.cross(r, -back)
    corners = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)]) - t
    cx, cy, cz = corners @ r, corners @ u, corners @ back
    tan_y = math.tan(math.radians(fov) / 2.0) / margin
    tan_x = tan_y * aspect
    need = cz + np.maximum(np.abs(cx) / tan_x, np.abs(cy) / tan_y)
    diag = float(np.linalg.norm(hi - lo))
    # a flat or point-like box would put the eye on it: keep it a little in front
    d = max(float(need.max()), float(cz.max()) + 0.01 * diag, 1e-3 * max(diag, 1.0))
    return t + d * back, t, up_used


def camera_from_config(cc, width: int, height: int, lo, hi) -> Camera:
    """The camera a resolved ``CameraConfig`` describes for a scene with bounds [lo, hi]."""
    centre = 0.5 * (np.asarray(lo, np.float64) + np.asarray(hi, np.float64))
    target = centre if cc.target is None else cc.target
    if cc.auto:
        pos, target, up = auto_frame(lo, hi, cc.fov, width / height, cc.view, cc.up, target)
        return make_camera(pos, target, up, cc.fov, width, height)
    return make_camera(cc.position, target, cc.up, cc.fov, width, height)


def pixel_coords(width: int, start: int, count: int):
    """(px, py) int32 [count] of the row-major pixel indices start .. start + count - 1."""
    i = jnp.arange(count, dtype=jnp.int32) + jnp.int32(start)
    return i % width, i // width


def jitter_offsets(seed, pixel_index, sample_index):
    """[2] float32 in [0, 1)^2, a pure function of (seed, pixel, sample): tile-independent."""
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), pixel_index), sample_index)
    return jax.random.uniform(key, (2,), jnp.float32)


def _plane_point(cam: Camera, px, py, sx, sy, n: int, jitter=None):
    """(a, b) in [-1, 1]^2 of sub-pixel (sx, sy) of pixel (px, py), NxN grid: the image-plane
    point at unit distance is (a tan_half_x, b tan_half_y)."""
    ox, oy = (0.5, 0.5) if jitter is None else (jitter[0], jitter[1])
    u2 = (px + (sx + ox) / n) * cam.ndc_x  # 2 u, u = column / width in [0, 1]
    v2 = (py + (sy + oy) / n) * cam.ndc_y
    return u2 - 1.0, 1.0 - v2


def _direction(cam: Camera, a, b):
    """Unit direction through the plane point (a, b) of ``_plane_point``."""
    f, r, u = (jnp.asarray(v, jnp.float32) for v in (cam.forward, cam.right, cam.up))
    # component-wise: a jnp.dot on 3-vectors under vmap becomes many tiny library calls. The
    # products are grouped a (r_i tan_x): the order XLA chose when tan was a constant, kept so
    # that the rays are bit-identical to those of the static camera
    dx, dy, dz = (f[i] + a * (r[i] * cam.tan_half_x) + b * (u[i] * cam.tan_half_y)
                  for i in range(3))
    inv = jax.lax.rsqrt(dx * dx + dy * dy + dz * dz)
    return jnp.stack([dx * inv, dy * inv, dz * inv])


def primary_ray(cam: Camera, px, py, sx, sy, n: int, jitter=None):
    """(origin [3], unit dir [3]) of the ray through sub-pixel (sx, sy) of pixel (px, py).

    ``jitter`` in [0, 1)^2 moves the sample inside its sub-pixel cell (None: the cell centre).
    """
    a, b = _plane_point(cam, px, py, sx, sy, n, jitter)
    return jnp.asarray(cam.position, jnp.float32), _direction(cam, a, b)


def pixel_footprint_angle(cam: Camera) -> float:
    """Angle (radians) subtended by one pixel at the image centre: 2 atan(tan(fov/2) / height).

    That is a little more than the mean fov / height (by tan(fov/2) / (fov/2): 2.3% at 30
    degrees), because pixels nearer the edge of a flat image plane subtend less.
    """
    return 2.0 * math.atan(cam.tan_half_y / cam.height)


def subpixel_cone(cam: Camera, px, py, sx, sy, n: int):
    """(origin [3], unit axis [3], tan_half_angle) of the cone of sub-pixel (sx, sy), NxN grid.

    The half-angle is half the sub-pixel's footprint seen along its own axis: the cell's half
    width w/2 = tan(fov/2) / (height n) on the image plane, at distance L = |(x, y, 1)| from the
    eye, so tan_half = w / (2 L). Across the axis's tangential direction neighbouring cones then
    touch exactly; in the radial direction the plane is foreshortened (spacing w / L^2), so
    neighbours overlap a little off-centre and never leave a gap. Like any disc inscribed in a
    square cell, the cones leave the small gaps where four cells meet; the paper accepts that.
    """
    a, b = _plane_point(cam, px, py, sx, sy, n)
    x, y = a * cam.tan_half_x, b * cam.tan_half_y
    half_w = cam.tan_half_y / (cam.height * n)
    tan_half = half_w * jax.lax.rsqrt(1.0 + x * x + y * y)
    return jnp.asarray(cam.position, jnp.float32), _direction(cam, a, b), tan_half


def pixel_samples(px, py, n: int):
    """The n x n samples of pixels px, py [T], pixel-major: (px, py, sub) int32 [T * n * n],
    ``sub`` = sy * n + sx the sub-pixel's index (``sample_rays``, ``sample_cones``)."""
    px, py = jnp.asarray(px, jnp.int32), jnp.asarray(py, jnp.int32)
    spp = n * n
    sub = jnp.tile(jnp.arange(spp, dtype=jnp.int32), px.shape[0])
    return jnp.repeat(px, spp), jnp.repeat(py, spp), sub


def sample_rays(cam: Camera, px, py, sub, n, seed=None):
    """Primary rays of single samples: px, py, sub int [S] -> (origin [3], dirs [S, 3]).

    Sample ``sub`` of pixel (px, py) is sub-pixel (sub % n, sub // n) of its n x n grid. ``n``
    may be a traced scalar, so one compiled pass serves every rate. With ``seed`` each sample is
    jittered by ``jitter_offsets(seed, py * width + px, sub)`` (the stochastic reference);
    without, centred.
    """

    def one(px1, py1, s1):
        jit = None if seed is None else jitter_offsets(seed, py1 * cam.width + px1, s1)
        return primary_ray(cam, px1, py1, s1 % n, s1 // n, n, jit)[1]

    return jnp.asarray(cam.position, jnp.float32), jax.vmap(one)(px, py, sub)


def sample_cones(cam: Camera, px, py, sub, n):
    """Sub-pixel cones of single samples: px, py, sub int [S] -> (origin [3], axes [S, 3],
    tan_half [S]); ``sub`` and ``n`` (possibly traced) as in ``sample_rays``."""

    def one(px1, py1, s1):
        return subpixel_cone(cam, px1, py1, s1 % n, s1 // n, n)[1:]

    axes, tan_half = jax.vmap(one)(px, py, sub)
    return jnp.asarray(cam.position, jnp.float32), axes, tan_half


def tile_rays(cam: Camera, px, py, n: int, seed=None):
    """Batched primary rays: px, py int [T] -> (origin [3], dirs [T, n*n, 3]), the n x n
    samples of each pixel (``sample_rays`` of ``pixel_samples``)."""
    origin, dirs = sample_rays(cam, *pixel_samples(px, py, n), n, seed=seed)
    return origin, dirs.reshape(-1, n * n, 3)


def tile_cones(cam: Camera, px, py, n: int):
    """Batched sub-pixel cones: px, py int [T] -> (origin [3], axes [T, n*n, 3], tan_half
    [T, n*n]); sample s is sub-pixel (s % n, s // n)."""
    origin, axes, tan_half = sample_cones(cam, *pixel_samples(px, py, n), n)
    return origin, axes.reshape(-1, n * n, 3), tan_half.reshape(-1, n * n)
