"""The parameters a cone-traced image is differentiated with respect to, and the scene data
held constant beside them.

``Params`` is one pytree (a NamedTuple of arrays), so ``jax.grad`` of a loss of the image returns
a ``Params`` of gradients, optax updates it as a whole, and any field can be frozen by zeroing
its gradient. ``Constants`` holds what the parameters are applied to.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from hairjax.diff.groups import GROUPS
from hairjax.traverse.cone import END0, END1

__all__ = ["GROUPS", "Constants", "Params", "constants_of", "initial_params"]

class Params(NamedTuple):
    """Everything the image is a differentiable function of. NS strands, NL lights, P points."""

    color: jnp.ndarray  # [3] hair colour (shading.hair_color; (1, 1, 1) x the hair's own)
    strand_color: jnp.ndarray  # [NS, 3] per-strand factor on the colour, 1 initially
    ambient: jnp.ndarray  # [] Kajiya-Kay weights (shading.*)
    diffuse: jnp.ndarray  # []
    specular: jnp.ndarray  # []
    shininess: jnp.ndarray  # []
    light_vec: jnp.ndarray  # [NL, 3] directional: the direction it travels; point: position
    light_intensity: jnp.ndarray  # [NL]
    radius_factor: jnp.ndarray  # [] radius = factor x thickness (scene.radius_factor)
    strand_radius: jnp.ndarray  # [NS] per-strand factor on the radius, 1 initially
    points: jnp.ndarray  # [P, 3] the strands' control points (hair points)


class Constants(NamedTuple):
    """Per-segment and per-light data the parameters act on. E segments."""

    i0: jnp.ndarray  # [E] int32 point index of each segment's p0 (p1 is i1)
    i1: jnp.ndarray  # [E] int32
    strand: jnp.ndarray  # [E] int32 strand of each segment
    thickness: jnp.ndarray  # [E] the segment's thickness: radius / radius_factor
    seg_color: jnp.ndarray  # [E, 3] the hair's own colour (1 where shading.hair_color rules)
    transparency: jnp.ndarray  # [E]
    end0: jnp.ndarray  # [E] bool: p0 is a strand end (the forward's flags)
    end1: jnp.ndarray  # [E] bool
    light_is_point: jnp.ndarray  # [NL] bool
    light_color: jnp.ndarray  # [NL, 3]
    background: jnp.ndarray  # [3]
    eye: jnp.ndarray  # [3] the camera position: every cone's apex


def initial_params(cfg, hair, dtype) -> Params:
    """The config's own values as ``Params`` of ``dtype``."""
    sh = cfg.shading
    ns = hair.num_strands
    as_ = lambda x: jnp.asarray(np.asarray(x, np.float64), dtype)
    vec = [lc.position if lc.kind == "point" else lc.direction for lc in cfg.lights]
    return Params(
        color=as_(sh.hair_color if sh.hair_color is not None else (1.0, 1.0, 1.0)),
        strand_color=as_(np.ones((ns, 3))),
        ambient=as_(sh.ambient), diffuse=as_(sh.diffuse), specular=as_(sh.specular),
        shininess=as_(sh.shininess),
        light_vec=as_(vec), light_intensity=as_([lc.intensity for lc in cfg.lights]),
        radius_factor=as_(cfg.scene.radius_factor),
        strand_radius=as_(np.ones((ns,))),
        # the float32 points the forward's segments hold, widened exactly
        points=as_(np.asarray(hair.points, np.float32)),
    )


def constants_of(cfg, hair, segments, ends, dtype) -> Constants:
    """``Constants`` of a config's hair; ``ends`` [E] int8 the walk's strand-end flags
    (``traverse.cone.strand_ends``)."""
    idx = hair.segment_indices()
    as_ = lambda x: jnp.asarray(np.asarray(x, np.float64), dtype)
    e = segments.count
    if cfg.shading.hair_color is not None:
        seg_color = np.ones((e, 3))
    elif segments.colors is not None:
        seg_color = segments.colors
    else:
        seg_color = np.broadcast_to(np.asarray(segments.default_color), (e, 3))
    transp = (segments.transparency if segments.transparency is not None
              else np.full((e,), segments.default_transparency))
    ends = np.asarray(ends)
    return Constants(
        i0=jnp.asarray(idx[:, 0], jnp.int32), i1=jnp.asarray(idx[:, 1], jnp.int32),
        strand=jnp.asarray(segments.strand, jnp.int32),
        thickness=as_(np.asarray(segments.radius, np.float64) / cfg.scene.radius_factor),
        seg_color=as_(seg_color), transparency=as_(transp),
        end0=jnp.asarray((ends & END0) != 0), end1=jnp.asarray((ends & END1) != 0),
        light_is_point=jnp.asarray([lc.kind == "point" for lc in cfg.lights]),
        light_color=as_([lc.color for lc in cfg.lights]),
        background=as_(cfg.image.background),
        eye=as_(np.zeros(3)),  # set by the recorder from the camera
    )
