"""Orthonormal frames of a light: the light-space axes every shadow grid is laid out on."""

from __future__ import annotations

import jax.numpy as jnp


def light_basis(travel):
    """[3, 3] rows u, v, w: w = unit travel direction, u, v across it (a right-handed frame)."""
    w = travel / jnp.linalg.norm(travel)
    # helper: the coordinate axis least aligned with w, so the cross product is well conditioned
    helper = jnp.eye(3, dtype=jnp.float32)[jnp.argmin(jnp.abs(w))]
    u = jnp.cross(helper, w)
    u = u / jnp.linalg.norm(u)
    return jnp.stack([u, jnp.cross(w, u), w])
