"""Where a shadow ray's node visits go: the any-hit walk with a counting sink.

``shadow_visit_kernel`` walks the same shadow rays as ``anyhit.shadow_kernel_of``, through the
same engine (``walk.walk_kernel``), query and transmittance sink, with two counters added:

* a tally [4, D] per ray (``Sink.tally``): visits by tree depth, rows internal node entered,
  internal node missed, leaf whose AABB the ray enters, leaf whose AABB it misses. The walk
  here tests every reached leaf's cylinder too (``shadow_query(leaf_box=False)``), so that it
  also counts the boxes entered without a cylinder hit.
* per ray, from the leaf test: leaves reached, leaves whose box is entered but whose cylinder
  is not hit (the own segment, skipped, counts as not hit), and cylinder hits.

The walk, its ``tests`` counters and its transmittance are those of
``shadow_kernel_of(leaf_box=False)``; the renderer's walk, which tests a leaf's cylinder only
inside its box, makes the same node visits with the same transmittance, and as many cylinder
tests as leaf boxes entered (tests/test_shadow_visits.py). ``node_depths`` and ``volume_ratios`` give, on the host, each
node's depth and its AABB volume over the cylinder volume of the segments below it.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from hairjax.geometry.aabb import safe_inv3
from hairjax.traverse import sinks
from hairjax.traverse.anyhit import NODES_PER_STEP, shadow_query
from hairjax.traverse.prims import node_aabb_hit
from hairjax.traverse.walk import Probe, Sink, walk_kernel

ROWS = ("internal entered", "internal missed", "leaf box entered", "leaf box missed")


def node_depths(tree) -> np.ndarray:
    """[N] int32 depth of each node of a threaded tree (root 0): node i's children are i + 1
    and skip[i + 1]."""
    prim, skip = np.asarray(tree.prim), np.asarray(tree.skip)
    depth = np.zeros(prim.shape[0], np.int32)
    for i in np.nonzero(prim < 0)[0]:  # preorder: a parent's depth is set before its children
        depth[i + 1] = depth[skip[i + 1]] = depth[i] + 1
    return depth


def volume_ratios(tree, p0, p1, radius) -> np.ndarray:
    """[N] float64 AABB volume / the summed cylinder volume (pi r^2 L) of the node's segments."""
    prim, skip = np.asarray(tree.prim), np.asarray(tree.skip)
    ext = np.maximum(np.asarray(tree.hi, np.float64) - np.asarray(tree.lo, np.float64), 0.0)
    box = ext.prod(axis=1)
    length = np.linalg.norm(np.asarray(p1, np.float64) - np.asarray(p0, np.float64), axis=1)
    cyl = np.pi * np.asarray(radius, np.float64) ** 2 * length
    per_node = np.where(prim >= 0, cyl[np.maximum(prim, 0)], 0.0)
    # a subtree is the node range [i, skip[i]): prefix sums give its cylinders' total
    csum = np.concatenate([[0.0], np.cumsum(per_node)])
    below = csum[skip] - csum[np.arange(prim.shape[0])]
    return box / np.maximum(below, 1e-300)


def shadow_visit_kernel(tree, prims, ray_of, depth, max_depth, *, threshold=0.05,
                        nodes_per_step=NODES_PER_STEP):
    """``anyhit.shadow_kernel_of(leaf_box=False)`` with the counters of the module docstring. ``depth`` [N]
    int32 node depths (``node_depths``), ``max_depth`` (static) > their maximum. emit: ``trans``,
    ``tests`` [2], ``tally`` [4 * max_depth] (rows of ``ROWS``, each by depth), ``leaves``,
    ``leaf_box_no_hit``, ``hits``."""
    depth = jnp.asarray(depth, jnp.int32)
    base = shadow_query(tree, prims, ray_of, leaf_box=False)
    inner = sinks.transmittance(tau=prims.tau, threshold=threshold)
    leaf_node = jnp.zeros((prims.radius.shape[0],), jnp.int32).at[
        jnp.where(tree.prim >= 0, tree.prim, prims.radius.shape[0])].set(
        jnp.arange(tree.num_nodes, dtype=jnp.int32), mode="drop")

    def bind(ray):
        probe = base.bind(ray)
        o3, d3, tmax, _ = ray
        o = (o3[0], o3[1], o3[2])
        inv = safe_inv3((d3[0], d3[1], d3[2]))

        def leaf(found, p):
            tested, hit, t, _ = probe.leaf(found, p)
            in_box, _ = node_aabb_hit(tree, leaf_node[p], o, inv, tmax)
            return tested, hit, t, (found, found & in_box)

        return Probe(probe.box, leaf, probe.tmax)

    def init():
        return {**inner.init(), "leaves": jnp.int32(0), "leaf_box_no_hit": jnp.int32(0),
                "hits": jnp.int32(0)}

    def start(s):
        def rule(probe, i):  # a leaf's box too, counted only: every leaf's cylinder is tested
            entered, _ = probe.box(i, probe.tmax)
            row = 2 * (tree.prim[i] >= 0).astype(jnp.int32) + (~entered).astype(jnp.int32)
            one = jnp.zeros((4 * max_depth,), jnp.int32).at[row * max_depth + depth[i]].set(1)
            return entered, one

        return s, rule

    def put(s, hit, t, p, extra):
        found, in_box = extra
        out, stop = inner.put({"trans": s["trans"]}, hit, t, p, ())
        return {**out, "leaves": s["leaves"] + found.astype(jnp.int32),
                "leaf_box_no_hit": s["leaf_box_no_hit"] + (in_box & ~hit).astype(jnp.int32),
                "hits": s["hits"] + hit.astype(jnp.int32)}, stop

    def emit(s, tests, tally):
        return {**{k: s[k] for k in ("trans", "leaves", "leaf_box_no_hit", "hits")},
                "tests": tests, "tally": tally}

    sink = Sink(init, start, put, emit, tally=lambda: jnp.zeros((4 * max_depth,), jnp.int32))
    return walk_kernel(tree, base._replace(bind=bind), sink, nodes_per_step)
