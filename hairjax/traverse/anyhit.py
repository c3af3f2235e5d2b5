"""Any-hit transmittance of one shadow ray: the product of the transparencies it crosses.

A query of its own on the walk engine (``hairjax.traverse.walk``), as pbrt keeps IntersectP
beside Intersect: its hits go to the transmittance sink (``sinks.transmittance``: no list, no
cut-off, and the lane stops once the product falls below ``threshold``).

A leaf's box is not tested, its cylinder is (``Query.leaf_box`` False). In the threaded walk a
leaf's next node is i + 1 whether its box is hit or not, so a leaf's box would only decide
whether to run the cylinder test, and under vmap every lane runs that test on every step anyway.
A shadow ray has no cut-off, and a box holds its cylinder, so gating by the box would change no
hit and only cost the step a box test (for a hybrid OBB leaf, a frame built and a ray
transformed: on opaque straight.hair, cone 2x2 at 128x128, the hybrid's transmittance pass took
1.5x the AABB tree's). Internal nodes keep their AABB test. So the walk, and its result, are the
same for an AABB and a hybrid tree of the same topology (tests/test_traverse.py); the hybrid's
OBBs serve the closest-k walks, where a leaf box compares its entry with the cut-off.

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


def shadow_query(tree, prims, ray_of):
    """``walk.Query`` of the shadow rays ``ray_of(item) -> (origin [3], unit dir [3], tmax,
    skip prim)``: AABB tests of internal nodes, the cylinder of every leaf reached but the
    one the ray leaves."""

    def bind(ray):
        o3, d3, tmax, skip = ray
        o, d = (o3[0], o3[1], o3[2]), (d3[0], d3[1], d3[2])
        inv = safe_inv3(d)

        def leaf(found, p):
            test = found & (p != skip)
            hit, t = prim_hit(prims, p, o, d, 0.0, tmax)
            return test, hit & test, t, ()

        return Probe(lambda i, tmax: node_aabb_hit(tree, i, o, inv, tmax), leaf, tmax)

    return Query(ray_of, bind, leaf_box=False)


def shadow_kernel_of(tree, prims, ray_of, *, threshold=0.05, nodes_per_step=NODES_PER_STEP):
    """``shadow_kernel`` whose rays come from ``ray_of(item) -> (origin [3], unit dir [3], tmax,
    skip prim)``, made when a lane takes the item: a queue of mostly empty slots then costs its
    real rays alone (``passes.transmittance_pass``)."""
    if nodes_per_step < 1:
        raise ValueError(f"nodes_per_step must be >= 1, got {nodes_per_step}")
    sink = sinks.transmittance(tau=prims.tau, threshold=threshold)
    return walk_kernel(tree, shadow_query(tree, prims, ray_of), sink, nodes_per_step)
