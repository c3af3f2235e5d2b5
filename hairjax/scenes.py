"""Procedural grooms standing in for the paper's six scenes (Table 1).

The paper's models are not redistributable, so each scene is regrown here with the same strand
count and (within 1%) the same segment count: those two numbers set the BVH size and the
traversal cost that the paper measures, while the exact shape of the groom does not.

World: z up, the head an ellipsoid of semi-axes ``HEAD`` centred at the origin, the face toward
-y. A strand is rooted on a tilted cap of the ellipsoid (the scalp), grows along the surface
normal, turns outward and then falls (a stiffness length sets how soon gravity wins), and carries
a style offset (helix, wave, or waves plus a random walk) in a frame that follows the strand.
Points that end up inside the head are projected back onto it along the ray from the centre,
so hair lies on the scalp where it crosses it. Everything is vectorised over [strands, points].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hairjax.errors import ConfigError
from hairjax.hair import Hair

__all__ = ["HEAD", "SCENES", "SceneSpec", "generate", "make_scene", "scene_names"]

HEAD = (8.0, 9.0, 10.0)  # head ellipsoid semi-axes (x: width, y: depth, z: height)
STYLES = ("straight", "wavy", "curly", "natural")
_SCALP_TILT = 0.35  # cap axis leans toward the back (+y), so the forehead stays bare
_SCALP_COS = 0.1  # cos of the cap's half-angle about that axis (about 84 degrees)
_RAMP = 2.0  # scene units over which the style offset grows in from the root


@dataclass(frozen=True)
class SceneSpec:
    """One procedural scene. Lengths are in scene units (the head is about 18 units across).

    ``amplitude`` is the curl radius (curly) or the wave amplitude (wavy, natural) and ``period``
    the centreline length of one curl turn or wave; ``noise`` scales the random walk of natural
    hair. ``taper`` > 0 stores per-point thickness shrinking to ``(1 - taper)`` at the tip;
    ``taper`` == 0 stores none (``default_thickness`` applies). Likewise ``color_jitter`` > 0
    stores a per-strand colour array, and 0 stores none.
    """

    name: str
    strands: int  # Table 1
    segments: int  # Table 1 (the target, to check the generated count against)
    segments_per_strand: int
    style: str
    length: float  # mean centreline length
    thickness: float
    color: tuple[float, float, float]
    transparency: float = 0.3
    length_jitter: float = 0.15  # relative, uniform +-
    stiffness: float = 3.5  # length scale of the turn from the scalp normal to gravity
    flare: float = 0.05  # outward lean of the hanging part, keeps it off the shoulders' line
    amplitude: float = 0.0
    period: float = 1.0
    noise: float = 0.0
    taper: float = 0.0
    color_jitter: float = 0.0

    @property
    def total_segments(self) -> int:
        return self.strands * self.segments_per_strand


_BLOND = (0.92, 0.80, 0.52)
SCENES: dict[str, SceneSpec] = {
    s.name: s
    for s in (
        SceneSpec("curly", 50_000, 3_390_000, 68, "curly", length=22.0, thickness=0.1,
                  color=(0.42, 0.26, 0.14), stiffness=3.0, amplitude=0.9, period=3.0, taper=0.3),
        SceneSpec("dark_straight", 50_000, 1_200_000, 24, "straight", length=32.0, thickness=0.1,
                  color=(0.05, 0.035, 0.025), transparency=0.2),
        SceneSpec("natural", 10_000, 1_500_000, 150, "natural", length=45.0, thickness=0.1,
                  color=(0.55, 0.37, 0.22), amplitude=0.5, period=9.0, noise=0.12, taper=0.3),
        SceneSpec("straight", 10_000, 150_000, 15, "straight", length=35.0, thickness=0.1,
                  color=_BLOND),
        SceneSpec("wavy", 50_000, 2_400_000, 48, "wavy", length=35.0, thickness=0.1,
                  color=(0.85, 0.66, 0.40), amplitude=0.8, period=7.0, taper=0.2),
        SceneSpec("wavy_thin", 10_000, 863_000, 86, "wavy", length=38.0, thickness=0.06,
                  color=_BLOND, transparency=0.4, amplitude=0.6, period=5.0, taper=0.2),
    )
}  # fmt: skip


def scene_names() -> list[str]:
    return sorted(SCENES)


def make_scene(name: str, scale: float = 1.0, seed: int = 0) -> Hair:
    """The paper scene ``name`` with ``max(1, round(strands * scale))`` strands."""
    if not isinstance(name, str) or name not in SCENES:
        raise ConfigError(f"unknown scene {name!r}; valid scenes: {', '.join(scene_names())}")
    return generate(SCENES[name], scale=scale, seed=seed)


def _check(spec: SceneSpec, scale, seed) -> None:
    ok = isinstance(scale, (int, float, np.floating, np.integer)) and not isinstance(scale, bool)
    if not ok or not math.isfinite(scale) or not 0.0 < scale <= 1.0:
        raise ConfigError(f"scene scale must be a finite number in (0, 1], got {scale!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"scene seed must be a non-negative integer, got {seed!r}")
    if spec.style not in STYLES:
        raise ConfigError(f"scene {spec.name!r}: unknown style {spec.style!r}; valid: "
                          f"{', '.join(STYLES)}")  # fmt: skip
    # A .hair file stores a strand's segment count as uint16.
    if not 1 <= spec.segments_per_strand <= 65535 or not spec.length > 0 or not spec.thickness > 0:
        raise ConfigError(f"scene {spec.name!r}: need 1 <= segments_per_strand <= 65535, "
                          f"length > 0, thickness > 0, got {spec.segments_per_strand}, "
                          f"{spec.length}, {spec.thickness}")  # fmt: skip
    if not 0 <= spec.taper < 1 or not 0 <= spec.transparency <= 1:
        raise ConfigError(f"scene {spec.name!r}: need 0 <= taper < 1 and 0 <= transparency <= 1, "
                          f"got {spec.taper}, {spec.transparency}")  # fmt: skip


def _unit(v: np.ndarray, axis: int = -1) -> np.ndarray:
    return v / np.sqrt(np.sum(v * v, axis=axis, keepdims=True))


def _scalp(u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roots uniform in solid angle over the tilted cap, and the ellipsoid normals there."""
    axis = np.array([0.0, _SCALP_TILT, 1.0]) / math.hypot(_SCALP_TILT, 1.0)
    side = np.array([1.0, 0.0, 0.0])
    up = np.cross(axis, side)
    cos_t = 1.0 - u0 * (1.0 - _SCALP_COS)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
    phi = 2.0 * np.pi * u1
    d = (cos_t[:, None] * axis + (sin_t * np.cos(phi))[:, None] * side
         + (sin_t * np.sin(phi))[:, None] * up)  # fmt: skip
    a = np.asarray(HEAD)
    return d * a, _unit(d / a)


def _fall_heading(normal: np.ndarray) -> np.ndarray:
    """Horizontal unit direction a strand turns toward: outward, swept back off the face."""
    h = normal[:, :2].copy()
    n = np.linalg.norm(h, axis=1)
    h[n < 1e-6] = (0.0, 1.0)  # the crown: comb back
    h = _unit(h)
    h[:, 1] += 1.5 * np.maximum(0.0, -h[:, 1])
    return np.concatenate([_unit(h), np.zeros((len(h), 1))], axis=1)


def _direction(n, h, g, w) -> np.ndarray:
    # Quadratic Bezier weights on (normal, heading, gravity): never cancel, even for a root on
    # the crown whose normal is exactly opposite to gravity. Vectors are component-major,
    # [3, S, N], so numpy's inner loops run along strands rather than over 3 components.
    a, b, c = (1 - w) ** 2, 2 * w * (1 - w), w**2
    return _unit(n[:, :, None] * a + h[:, :, None] * b + g[:, :, None] * c, axis=0)


def generate(spec: SceneSpec, scale: float = 1.0, seed: int = 0) -> Hair:
    """Grow ``spec`` with its strand count scaled by ``scale``; bit-identical for a given seed."""
    _check(spec, scale, seed)
    S = max(1, round(spec.strands * float(scale)))
    K = spec.segments_per_strand
    N = K + 1
    f = np.float32
    rng = np.random.default_rng(int(seed))
    # One fixed-order draw for every per-strand number, so adding a style never shifts the rest.
    u = rng.random((S, 12))
    root, normal = _scalp(u[:, 0], u[:, 1])
    heading = _fall_heading(normal)
    length = spec.length * (1.0 + spec.length_jitter * (2 * u[:, 2] - 1))
    stiff = spec.stiffness * (1.0 + 0.2 * (2 * u[:, 3] - 1))
    sway = 0.08 * np.stack([2 * u[:, 4] - 1, 2 * u[:, 5] - 1, np.zeros(S)], axis=1)
    gravity = _unit(np.array([0.0, 0.0, -1.0]) + spec.flare * heading + sway)
    n_, h_, g_ = (np.ascontiguousarray(x.T, f) for x in (normal, heading, gravity))  # [3, S]

    t = np.linspace(0.0, 1.0, N, dtype=f)
    s = length.astype(f)[:, None] * t  # [S, N] arc length of the centreline
    ds = (length / K).astype(f)
    inv = (1.0 / stiff).astype(f)[:, None]
    tangent = _direction(n_, h_, g_, -np.expm1(-s * inv))  # gravity's weight grows from 0 to ~1
    pts = np.empty((3, S, N), f)
    pts[:, :, 0] = root.T
    # Trapezoid rule: segments get the mean of their end tangents, which also frames the offsets.
    np.cumsum((tangent[:, :, :-1] + tangent[:, :, 1:]) * (0.5 * ds[:, None]), axis=2,
              out=pts[:, :, 1:])  # fmt: skip
    pts[:, :, 1:] += root.T.astype(f)[:, :, None]
    if spec.style != "straight":
        pts += _style_offset(spec, s, tangent, h_, u, rng)
    pts = _outside_head(pts.reshape(3, -1))

    info = f"hairjax procedural {spec.name} scale={float(scale):g} seed={int(seed)}"
    thickness = colors = None
    if spec.taper > 0:
        taper = (spec.thickness * (1 - spec.taper * t)).astype(f)
        thickness = np.ascontiguousarray(np.broadcast_to(taper, (S, N)).reshape(-1))
    if spec.color_jitter > 0:
        tint = 1.0 + spec.color_jitter * (2 * u[:, 11:12] - 1)
        c = np.clip(tint * np.asarray(spec.color), 0.0, 1.0).astype(f)
        colors = np.ascontiguousarray(np.repeat(c, N, axis=0))
    return Hair(
        points=pts,
        strand_offsets=np.arange(S + 1, dtype=np.int64) * N,
        thickness=thickness,
        colors=colors,
        default_thickness=float(spec.thickness),
        default_transparency=float(spec.transparency),
        default_color=tuple(float(c) for c in spec.color),
        info=info,
        store_segment_counts=False,
        default_segments=K,
    )


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _style_offset(spec, s, tangent, heading, u, rng) -> np.ndarray:
    """[3, S, N] offset of the points from the centreline, zero at the root."""
    f = np.float32
    side = np.stack([heading[1], -heading[0], np.zeros_like(heading[0])])[:, :, None]
    # Frame across the strand: the horizontal side vector made orthogonal to the tangent, or the
    # heading where the tangent happens to run along the side vector.
    e1 = side - _dot(side, tangent) * tangent
    alt = heading[:, :, None] - _dot(heading[:, :, None], tangent) * tangent
    e1 = _unit(np.where(_dot(e1, e1) < 1e-6, alt, e1), axis=0)
    e2 = np.cross(tangent, e1, axis=0)

    x = np.clip(s / f(_RAMP), 0, 1)
    amp = (spec.amplitude * (1.0 + 0.25 * (2 * u[:, 6:7] - 1))).astype(f) * (x * x * (3 - 2 * x))
    period = (spec.period * (1.0 + 0.15 * (2 * u[:, 7:8] - 1))).astype(f)
    theta = f(2 * np.pi) * (s / period + u[:, 8:9].astype(f))
    if spec.style == "curly":
        hand = np.where(u[:, 9:10] < 0.5, f(-1), f(1))
        a, b = amp * np.cos(theta), amp * hand * np.sin(theta)
    elif spec.style == "wavy":
        tilt = (0.3 * (2 * u[:, 10:11] - 1)).astype(f)
        wave = amp * np.sin(theta)
        a, b = wave * np.cos(tilt), wave * np.sin(tilt)
    else:  # natural: a wave, a slower cross wave, and a random walk that grows toward the tip
        a = amp * np.sin(theta)
        b = 0.5 * amp * np.sin(f(0.6) * theta + f(2 * np.pi) * u[:, 10:11].astype(f))
        walk = rng.standard_normal((2,) + s.shape, dtype=f)
        walk[:, :, 0] = 0
        walk = np.cumsum(walk, axis=2) * (f(spec.noise) * np.sqrt(s[:, 1:2]))
        a, b = a + walk[0], b + walk[1]
    return a * e1 + b * e2


def _outside_head(p: np.ndarray) -> np.ndarray:
    """[3, P] -> [P, 3]: points inside the head ellipsoid projected onto it along the ray from
    its centre (a convex head: the projection can only move a point outward)."""
    a = HEAD
    r2 = (p[0] / a[0]) ** 2 + (p[1] / a[1]) ** 2 + (p[2] / a[2]) ** 2
    scale = np.where(r2 < 1.0, 1.0 / np.sqrt(np.maximum(r2, 1e-12)), 1.0).astype(np.float32)
    return np.ascontiguousarray((p * scale).T)
