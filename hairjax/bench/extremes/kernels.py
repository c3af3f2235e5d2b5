"""The cases' trees, primitives and oracle answers (cached per case), and the kernels run on
them, jitted once per array shape: trees and prims are arguments."""

from __future__ import annotations

import functools
import inspect

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.bench.extremes.cases import CASE
from hairjax.bench.extremes.geo import LANES, THRESHOLD, Geo, K
from hairjax.bench.extremes.truth import oracle_truth
from hairjax.bvh import build as bvh_build
from hairjax.bvh import hybrid, layout
from hairjax.bvh.treelets import sah_cost
from hairjax.geometry.obb import obb_frame, segment_length
from hairjax.hair import Segments
from hairjax.renderer import prepare
from hairjax.traverse.anyhit import shadow_kernel
from hairjax.traverse.closest import FAR, closest_kernel
from hairjax.traverse.cone import cone_kernel
from hairjax.traverse.pool import run_pool
from hairjax.traverse.prims import Prims


@functools.partial(jax.jit, static_argnames=("cutoff",))
def run_closest(tree, prims, o, d, cutoff="exact"):
    kern = closest_kernel(tree, prims, o, d, k=K, cutoff=cutoff)
    return run_pool(kern, o.shape[0], o.shape[0], lanes=LANES, refill_every=4)[0]


@jax.jit
def run_shadow(tree, prims, o, d, tmax, skip):
    kern = shadow_kernel(tree, prims, o, d, tmax, skip, threshold=THRESHOLD)
    return run_pool(kern, o.shape[0], o.shape[0], lanes=LANES, refill_every=4)[0]


@functools.partial(jax.jit, static_argnames=("coverage", "cutoff"))
def run_cone(tree, prims, o, d, tan, coverage, cutoff="exact"):
    kern = cone_kernel(tree, prims, o, d, tan, k=K, cutoff=cutoff, coverage=coverage,
                       coverage_rule=True, q=4)
    return run_pool(kern, o.shape[0], o.shape[0], lanes=LANES, refill_every=4)[0]


@jax.jit
def hybrid_leaves_padded(perm, p0, p1, radius, factor):
    """``hybrid.hybrid_leaves`` with its [K, ...] OBB arrays padded to [E, ...] (rows K.. zero):
    the same rule and frames (``hybrid.obb_choice``, ``obb.obb_frame``) in fixed shapes, so that
    one compilation serves every case (the library's version sizes them by the data-dependent
    K, which recompiles its eager ops per case). ``test_hybrid_padding_matches_library``
    checks it against the library's."""
    a, b, r = p0[perm], p1[perm], radius[perm]
    lo = jnp.minimum(a, b) - r[:, None]
    hi = jnp.maximum(a, b) + r[:, None]
    choose = hybrid.obb_choice(lo, hi, a, b, r, factor)
    slot = jnp.cumsum(choose.astype(jnp.int32)) - 1
    frames = jax.vmap(lambda q0, q1: obb_frame(tuple(q0), tuple(q1)))(a, b)
    length = jax.vmap(lambda q0, q1: segment_length(tuple(q0), tuple(q1)))(a, b)
    size = jnp.stack([r, length], 1)
    dst = jnp.where(choose, slot, a.shape[0])
    return hybrid.ObbLeaves(leaf_slot=jnp.where(choose, slot, -1).astype(jnp.int32),
                            matrix=jnp.zeros_like(frames).at[dst].set(frames, mode="drop"),
                            size=jnp.zeros_like(size).at[dst].set(size, mode="drop"))


def np_tree(res):
    return jax.tree_util.tree_map(np.asarray, res)


@functools.cache
def geo_of(name) -> Geo:
    return CASE[name].make()


def segments_of_geo(g: Geo) -> Segments:
    return Segments(p0=g.p0, p1=g.p1, radius=g.r, transparency=g.tau, colors=None,
                    default_transparency=0.0, default_color=(1.0, 1.0, 1.0), strand=g.strand)


def tree_depth(parent):
    """Depth (edges from the root) of the deepest node of a parent array."""
    parent = np.asarray(parent)
    depth = np.zeros(parent.shape[0], np.int64)
    node = np.arange(parent.shape[0])
    while (parent[node] >= 0).any():
        up = parent[node] >= 0
        depth += up
        node = np.where(up, parent[node], node)
    return int(depth.max())


@functools.cache
def bvh_of(name):
    g = geo_of(name)
    seg = segments_of_geo(g)
    lo, hi = seg.bounds()
    bvh = bvh_build.build(lo, hi, seg.centroids(), rounds=CASE[name].rounds)
    return bvh, {"sah": float(sah_cost(bvh.children, bvh.lo, bvh.hi)),
                 "depth": tree_depth(bvh.parent)}


@functools.cache
def tree_of(name, variant):
    """The case's threaded tree (Morton order, no camera): AABB, or hybrid with padded OBBs."""
    g = geo_of(name)
    bvh, _ = bvh_of(name)
    obb = None
    if variant == "hybrid":
        obb = hybrid_leaves_padded(bvh.perm, jnp.asarray(g.p0), jnp.asarray(g.p1),
                                   jnp.asarray(g.r), jnp.float32(15.0))
    return layout.thread(bvh, obb)


_EYE = "eye" in inspect.signature(prepare.build_tree).parameters


@functools.cache
def render_tree(name):
    """The tree as the renderer builds it (prepare.build_tree, AABB, near-first for the eye)."""
    g = geo_of(name)
    kw = {"eye": g.cam[0]} if _EYE else {}
    return prepare.build_tree(segments_of_geo(g), "aabb", CASE[name].rounds, 15.0, **kw)


@functools.cache
def prims_of(name):
    return Prims.from_segments(segments_of_geo(geo_of(name)))


@functools.cache
def truth_primary(name):
    g = geo_of(name)
    return oracle_truth(g.o, g.d, g.p0, g.p1, g.r, 0.0, FAR, CASE[name].band)


@functools.cache
def truth_shadow(name):
    g = geo_of(name)
    return oracle_truth(g.so, g.sd, g.p0, g.p1, g.r, 0.0, g.stmax, CASE[name].band)


def tolerance(case, size):
    return lambda t: case.t_rtol * abs(t) + case.t_atol * size


def at_finite(at):
    depth, trans, count = (np.asarray(a) for a in at)
    used = np.arange(depth.shape[-1])[None, :] < np.asarray(count).reshape(-1, 1)
    return np.isfinite(trans).all() and np.isfinite(depth[used]).all()
