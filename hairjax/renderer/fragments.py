"""``Fragments``: what a trace pass hands the transmittance and shading passes, per sample.

Both tracers return one: the stochastic reference (``raytrace.ray_trace_pass``, Q = 1 point per
fragment, at its hit) and the cone tracer (``conetrace.cone_trace_pass``, Q =
``render.shading_points`` stored points). S is the tile's sample capacity, K
``render.fragments``, N ``render.at_nodes``. A field a method does not produce is None, which
is part of the pytree's structure (static under jit), not a dummy array.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax

from hairjax.fragments.at import ATState

__all__ = ["Capacities", "Fragments"]


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["dirs", "frag_t", "frag_prim", "frag_weight", "at", "points", "point_ok",
                 "tests", "overflow", "culled_full", "frag_coverage", "frag_vis"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class Fragments:
    dirs: jax.Array  # [S, 3] float32 ray directions (ray) or cone axes (cone), unit length
    frag_t: jax.Array  # [S, K] float32 depth of each kept fragment, nearest first; FAR empty
    frag_prim: jax.Array  # [S, K] int32 segment of each fragment; -1 empty
    frag_weight: jax.Array  # [S, K] float32 coverage x (1 - transparency); 0 empty
    at: ATState  # adaptive transparency: depth, trans [S, N] float32, count [S] int32
    points: jax.Array  # [S, K, Q, 3] float32 shading points (empty: the camera position)
    point_ok: jax.Array  # [S, K, Q] bool: the point is real
    tests: jax.Array  # [S, 2] int32 node box tests, primitive tests of the walk
    overflow: jax.Array  # [S] int32 hits that found the k-list full (they reached AT only)
    culled_full: jax.Array  # [S] int32 nodes culled beyond the k-th hit (cutoff "exact")
    frag_coverage: jax.Array | None = None  # [S, K] float32 cone coverage f (cone only)
    frag_vis: jax.Array | None = None  # [S, K] float32 mask visibility (composite "mask" only)


class Capacities(NamedTuple):
    """The static sizes a render's passes are compiled for, read from the config in one place.

    Each is a Python int (a static argument under jit): a different value is a different
    compiled program, while the rate, seed and tile contents are runtime inputs.
    """

    fragments: int  # K: closest fragments kept per sample (``render.fragments``)
    at_nodes: int  # N: adaptive-transparency nodes per sample (``render.at_nodes``)
    lanes: int  # lane-pool width of the trace and shadow walks (``render.lanes``)
    refill_every: int  # steps between lane refills (``render.refill_every``)

    @classmethod
    def of(cls, cfg) -> Capacities:
        r = cfg.render
        return cls(r.fragments, r.at_nodes, r.lanes, r.refill_every)
