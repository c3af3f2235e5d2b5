"""The case table: every extreme case with its scene and its stated tolerances."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

from hairjax.bench.extremes.geo import FOV, IMAGE, ROUNDS, Geo
from hairjax.bench.extremes.scenes import (
    scene_axis_rays,
    scene_camera_far,
    scene_camera_inside,
    scene_grazing,
    scene_offset,
    scene_parallel,
    scene_perpendicular,
    scene_radius,
)
from hairjax.bench.extremes.shapes import (
    scene_acne,
    scene_cone,
    scene_cone_wide,
    scene_deep_tree,
    scene_doubling_back,
    scene_light_inside,
    scene_light_on_hair,
    scene_one_point_same,
    scene_one_point_star,
    scene_one_segment,
    scene_one_strand,
    scene_overflow,
    scene_sub_epsilon,
    scene_tiny_box,
    scene_transparency,
    scene_zero_length,
)
from hairjax.bench.extremes.truth import EPS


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
