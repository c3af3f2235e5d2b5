"""Pure per-primitive maths, unbatched (one ray or cone vs one primitive), float32, jnp.

3-vectors are tuples of three jnp scalars; callers ``vmap`` these functions over batches.
"""

from hairjax.geometry.aabb import ray_aabb, safe_inv, safe_inv3
from hairjax.geometry.cone import Cone, cone_aabb, cone_obb, cone_radius_at
from hairjax.geometry.coverage import (
    ConeHit,
    cone_coverage_analytic,
    cone_coverage_rays5,
    disc_rect_fraction,
    spiral_offsets,
)
from hairjax.geometry.cylinder import ray_cylinder, ray_cylinder_local
from hairjax.geometry.obb import (
    normal_to_world,
    obb_frame,
    obb_frames_np,
    onb,
    point_to_local,
    ray_obb,
    ray_obb_cylinder,
    ray_to_local,
)

__all__ = [
    "Cone",
    "ConeHit",
    "cone_aabb",
    "cone_coverage_analytic",
    "cone_coverage_rays5",
    "cone_obb",
    "cone_radius_at",
    "disc_rect_fraction",
    "normal_to_world",
    "obb_frame",
    "obb_frames_np",
    "onb",
    "point_to_local",
    "ray_aabb",
    "ray_cylinder",
    "ray_cylinder_local",
    "ray_obb",
    "ray_obb_cylinder",
    "ray_to_local",
    "safe_inv",
    "safe_inv3",
    "spiral_offsets",
]
