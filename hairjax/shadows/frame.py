"""The light frame every light-space source lays its grid on: one orthonormal basis per
directional light, the grid's corner and its cell size.

The light grid, the volumetric shadow map and the adaptive shadow map all bin hair by where it
lies across a light and how deep along it; they differ only in how far the grid reaches past
the hair and how many cells it has (``light_frames``' arguments), so one builder serves all
three and a point's light-space coordinates (``to_light``) mean the same thing in each.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp


def light_basis(travel):
    """[3, 3] rows u, v, w: w = unit travel direction, u, v across it (a right-handed frame)."""
    w = travel / jnp.linalg.norm(travel)
    # helper: the coordinate axis least aligned with w, so the cross product is well conditioned
    helper = jnp.eye(3, dtype=jnp.float32)[jnp.argmin(jnp.abs(w))]
    u = jnp.cross(helper, w)
    u = u / jnp.linalg.norm(u)
    return jnp.stack([u, jnp.cross(w, u), w])


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["axes", "origin", "cell"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class LightFrame:
    """One frame per directional light, all of one shape (one function maps over the lights)."""

    axes: jax.Array  # [NL, 3, 3] float32 rows u, v, w (w = the light's travel direction)
    origin: jax.Array  # [NL, 3] light-space (u, v, w) of the grid's corner and front plane
    cell: jax.Array  # [NL, 3] the cell's size along u, v and w

    def light(self, j):
        """(axes [3, 3], origin [3], cell [3]) of light ``j``."""
        return self.axes[j], self.origin[j], self.cell[j]


def frame_of(prims, travel, divisions, pad: float, min_cell: float = 0.0):
    """(axes [3, 3], origin [3], cell [3]) of one light: the segments' light-space bounds grown
    by ``pad`` x the largest radius on every side, cut into ``divisions`` (3 numbers) cells
    along u, v, w; across the light a cell is at least ``min_cell`` x the largest radius.

    A scene flat along an axis (all hair in one plane, zero radius) still gets a positive
    extent, 1e-6 of its coordinates' scale, so no cell size is 0."""
    axes = light_basis(travel)
    ends = jnp.concatenate([prims.p0, prims.p1]) @ axes.T  # [2E, 3]
    rmax = jnp.max(prims.radius)
    lo = jnp.min(ends, axis=0) - pad * rmax
    hi = jnp.max(ends, axis=0) + pad * rmax
    ext = jnp.maximum(hi - lo, 1e-6 * (1.0 + jnp.max(jnp.abs(ends))))
    cell = ext / jnp.asarray(divisions, jnp.float32)
    if min_cell:
        cell = jnp.concatenate([jnp.maximum(cell[:2], min_cell * rmax), cell[2:]])
    return axes, lo, cell


def light_frames(prims, lights, divisions, pad: float, min_cell: float = 0.0) -> LightFrame:
    """``frame_of`` for every light of ``lights`` (``lights.vec`` = travel directions)."""
    axes, origin, cell = jax.vmap(
        lambda v: frame_of(prims, v, divisions, pad, min_cell))(lights.vec)
    return LightFrame(axes=axes, origin=origin, cell=cell)


def to_light(p, axes, origin):
    """Light-space (u, v, w) of a point given as a 3-tuple, relative to the grid's corner."""
    return tuple(p[0] * axes[i, 0] + p[1] * axes[i, 1] + p[2] * axes[i, 2] - origin[i]
                 for i in range(3))
