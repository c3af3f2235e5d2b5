"""The protocol every light-transmittance source follows, and what it reports.

A source is a pytree built once per render (``prepare``: the scene's BVH, a light grid, a
shadow map), with one method::

    source.transmit(prims, lights, points, point_prim, point_sel, opts)
        -> (transmittance [P, NL] float32, counts [4] int32)

for shading points [P, 3] on segments ``point_prim`` [P]; only the ``point_sel`` [P] points
are computed, the others get 0 (shading weighs them by 0). ``counts``: node box tests,
primitive tests, shadow rays cast and lane-pool steps (zeros for the maps, which cast no
rays). ``prepare`` reports a :class:`SourceInfo`: what was built, in how many seconds.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import jax
import jax.numpy as jnp

# The counts [4] ``transmit`` returns, in order.
COUNTS = ("node_tests", "prim_tests", "rays", "pool_steps")


@dataclasses.dataclass(frozen=True)
class TransmitOptions:
    """The static settings of a transmittance pass (hashable: they key its compiled code)."""

    threshold: float = 0.05  # a shadow ray stops below this transmittance
    lanes: int = 2048  # lane-pool size of the shadow rays
    refill_every: int = 4  # pool steps between lane refills
    # points only from fragments that add more than this to their pixel (None: every real point)
    min_weight: float | None = 0.0
    # one point per fragment (its most central selected one), its transmittance shared by the
    # fragment's other points (``renderer.stages.transmit``)
    per_fragment: bool = False

    @classmethod
    def of(cls, render) -> TransmitOptions:
        """The options of a ``RenderConfig``."""
        return cls(threshold=render.shadow_threshold, lanes=render.lanes,
                   refill_every=render.refill_every, min_weight=render.shadow_min_weight,
                   per_fragment=render.shadow_per == "fragment")


class Source(Protocol):
    def transmit(self, prims, lights, points: jax.Array, point_prim: jax.Array,
                 point_sel: jax.Array, opts: TransmitOptions) -> tuple[jax.Array, jax.Array]:
        ...

    def nbytes(self) -> int:
        ...


@dataclasses.dataclass(frozen=True)
class SourceInfo:
    """What a render's transmittance source is and what building it cost (seconds; the build
    counts as transmittance time in a render, the compile as compile time)."""

    kind: str  # "bvh", "grid", "volume" or "avsm" (``hairjax.config.Config.shadow_source``)
    compile: float = 0.0
    build: float = 0.0
    bytes: int = 0  # device memory of what was built (0: the scene's BVH, shared)
    resolution: int = 0  # texels (grid nodes) per light-space axis; 0 for the BVH

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def tree_nbytes(tree) -> int:
    """Device bytes of a source's arrays (all its pytree leaves)."""
    return int(sum(a.size * a.dtype.itemsize for a in jax.tree_util.tree_leaves(tree)))


def looked_up(trans):
    """A shadow map's ``transmit`` result: its lookup's transmittance [P, NL], and zero counts
    (no rays cast, no pool)."""
    return trans, jnp.zeros((len(COUNTS),), jnp.int32)
