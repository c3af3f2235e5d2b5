"""Any-hit transmittance of one shadow ray: the product of the transparencies it crosses.

A query of its own on the walk engine (``hairjax.traverse.walk``), as pbrt keeps IntersectP
beside Intersect: its hits go to the transmittance sink (``sinks.transmittance``: no list, no
cut-off, and the lane stops once the product falls below ``threshold``).

A leaf's AABB gates its cylinder test (``Query.leaf_box``), as an internal node's gates its
subtree. A box holds its cylinder (grown by the radius, and the slab test is conservative), so
the gate changes no hit and no order, and the transmittance is bit-identical to testing every
leaf's cylinder (tests/test_shadow_visits.py). What it changes is the step: a step ends at
the first leaf it enters, and 53% of the leaves a shadow ray reaches are boxes it misses
(default scene, ``python -m hairjax.bench.shadow_visits``), so without the gate those leaves
ended steps for a cylinder test that could not hit. It cuts the cylinder tests per shadow
ray to 0.41-0.75x and the pool's steps by 8-15%; the transmittance pass runs at 1.00-1.11x the
ungated walk's speed over five jobs, transmittance bit-identical (``python -m
hairjax.bench.shadow_walk --walks bvh,ungated,grid``, experiments/results/bench/shadow_walk.md). A
hybrid tree's OBB leaves are gated by their world AABB, not their OBB: the OBB test (a frame
built, the ray transformed) cost the hybrid's transmittance pass 1.5x on opaque straight.hair,
cone 2x2 at 128x128. So the walk, and its result, are the same for an AABB and a hybrid tree
of the same topology (tests/test_traverse.py); the hybrid's OBBs serve the closest-k walks,
where a leaf box compares its entry with the cut-off.

Most of a shadow ray's visits are boxes on its way out of the hair, which no order of the walk
skips; for directional lights ``hairjax.shadows.grid`` finds the same hits with no walk,
2.0-2.6x faster over the same five jobs (the same benchmark).

Only ~14% of a shadow ray's visits are leaves (default scene), so a step makes up to
``NODES_PER_STEP`` visits before its one cylinder test: on the default scene's 1.2M shadow rays
2-8 visits took the pass ~1.4x faster than one, 4 about the best.
"""

from __future__ import annotations

from hairjax.geometry.aabb import safe_inv3
from hairjax.traverse import sinks
from hairjax.traverse.prims import node_aabb_hit, prim_hit
from hairjax.traverse.walk import Probe, Query, walk_kernel

# Node visits per step (module docstring); any value >= 1 gives the same result.
NODES_PER_STEP = 4


def shadow_kernel(tree, prims, origins, dirs, tmaxs, skip_prims, *, threshold=0.05,
                  nodes_per_step=NODES_PER_STEP):
    """Kernel (``pool.Kernel``) for shadow rays [R, 3] with per-ray tmax and origin segment.
    emit: ``trans`` (the transmittance), ``tests`` [2] (nodes visited, cylinder tests).

    Why exclude the origin segment rather than offset the origin: an offset large enough for
    float32 at 1e5 from the origin is larger than a thin hair's radius and would let shadow
    rays skip neighbouring strands; excluding the segment it starts on is exact. Its strand
    neighbours at a joint are different segments and may still (correctly) shadow it.
    """
    return shadow_kernel_of(tree, prims, lambda i: (origins[i], dirs[i], tmaxs[i], skip_prims[i]),
                            threshold=threshold, nodes_per_step=nodes_per_step)


def shadow_query(tree, prims, ray_of, *, leaf_box=True):
    """``walk.Query`` of the shadow rays ``ray_of(item) -> (origin [3], unit dir [3], tmax,
    skip prim)``: AABB tests of every node, then the cylinder of each leaf whose box the ray
    enters but the one it leaves. ``leaf_box`` False: every leaf reached is cylinder-tested,
    its box not (the same hits; ``hairjax.traverse.visits`` counts that walk)."""

    def bind(ray):
        o3, d3, tmax, skip = ray
        o, d = (o3[0], o3[1], o3[2]), (d3[0], d3[1], d3[2])
        inv = safe_inv3(d)

        def leaf(found, p):
            test = found & (p != skip)
            hit, t = prim_hit(prims, p, o, d, 0.0, tmax)
            return test, hit & test, t, ()

        return Probe(lambda i, tmax: node_aabb_hit(tree, i, o, inv, tmax), leaf, tmax)

    return Query(ray_of, bind, leaf_box=leaf_box)


def shadow_kernel_of(tree, prims, ray_of, *, threshold=0.05, nodes_per_step=NODES_PER_STEP,
                     leaf_box=True):
    """``shadow_kernel`` whose rays come from ``ray_of(item) -> (origin [3], unit dir [3], tmax,
    skip prim)``, made when a lane takes the item: a queue of mostly empty slots then costs its
    real rays alone (``passes.transmittance_pass``). ``leaf_box``: see ``shadow_query``."""
    if nodes_per_step < 1:
        raise ValueError(f"nodes_per_step must be >= 1, got {nodes_per_step}")
    sink = sinks.transmittance(tau=prims.tau, threshold=threshold)
    return walk_kernel(tree, shadow_query(tree, prims, ray_of, leaf_box=leaf_box), sink,
                       nodes_per_step)
