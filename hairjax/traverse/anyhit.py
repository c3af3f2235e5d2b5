"""Any-hit transmittance of one shadow ray: the product of the transparencies it crosses.

Separate from the closest-k walk (as pbrt keeps Intersect and IntersectP): no list, no cut-off
updates, and it stops as soon as the transmittance falls below ``threshold`` (the light is then
treated as blocked: the returned value is that last, small transmittance).

A leaf's box is not tested: its cylinder is. In the threaded walk a leaf's next node is i + 1
whether its box is hit or not, so a leaf's box only decides whether to run the cylinder test,
and under vmap every lane runs that test on every step anyway. A shadow ray has no cut-off, and
a box holds its cylinder, so gating by the box changes no hit: it only cost the step a box test
(for a hybrid OBB leaf, a frame built and a ray transformed; measured on opaque straight.hair,
cone 2x2 at 128x128, the hybrid's transmittance pass took 1.5x the AABB tree's). Internal nodes
keep their AABB test. So the walk, and its result, are the same for an AABB and a hybrid tree
of the same topology (tests/test_traverse.py); the hybrid's OBBs serve the closest-k walks,
where a leaf box compares its entry with the cut-off.

A step makes up to ``nodes_per_step`` node visits, stopping at the first leaf, then one cylinder
test (for that leaf). Under vmap every lane pays for the cylinder test on every step, while only
~14% of a shadow ray's visits are leaves (default scene). The visits are a ``fori_loop``, not a
Python unroll: unrolled (session 6) XLA:CPU fused the copies together and the pass ran no faster
(1.0x at 2-3 visits); as a loop the node visit stays its own small body. The walk visits the
same nodes in the same order, so the transmittance and the counters are bit-identical to one
visit per step (tests/test_traverse.py). Measured on the default scene's 1.2M shadow rays
(`/tmp/s7/shadow_ab.py`, session 7, median of 3): 3.55-3.89 s with one visit per step, 2.31-3.02
s with 2, 2.49-2.79 s with 4 and 2.52 s with 8.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from hairjax.geometry.aabb import safe_inv3
from hairjax.traverse.prims import node_aabb_hit, prim_hit


class ShadowLane(NamedTuple):
    node: jax.Array  # int32; N = finished
    o: jax.Array  # [3]
    d: jax.Array  # [3] unit, towards the light
    tmax: jax.Array  # float32 distance to the light (FAR for a directional light)
    skip_prim: jax.Array  # int32 segment the ray leaves (excluded: no self-shadowing acne)
    trans: jax.Array  # float32 transmittance so far
    tests: jax.Array  # [2] int32 (nodes visited, cylinder tests: leaves visited, origin excluded)


# Node visits per step (module docstring); any value >= 1 gives the same result.
NODES_PER_STEP = 4


def shadow_kernel(tree, prims, origins, dirs, tmaxs, skip_prims, *, threshold=0.05,
                  nodes_per_step=NODES_PER_STEP):
    """Kernel (init, step, done, emit) for shadow rays [R, 3] with per-ray tmax and origin prim.

    Why exclude the origin segment rather than offset the origin: an offset large enough for
    float32 at 1e5 from the origin is larger than a thin hair's radius and would let shadow
    rays skip neighbouring strands; excluding the segment it starts on is exact. Its strand
    neighbours at a joint are different segments and may still (correctly) shadow it.
    """
    return shadow_kernel_of(tree, prims, lambda i: (origins[i], dirs[i], tmaxs[i], skip_prims[i]),
                            threshold=threshold, nodes_per_step=nodes_per_step)


def shadow_kernel_of(tree, prims, ray_of, *, threshold=0.05, nodes_per_step=NODES_PER_STEP):
    """``shadow_kernel`` whose rays come from ``ray_of(item) -> (origin [3], unit dir [3], tmax,
    skip prim)``, made when a lane takes the item: a queue of mostly empty slots then costs its
    real rays alone (``passes.transmittance_pass``)."""
    if nodes_per_step < 1:
        raise ValueError(f"nodes_per_step must be >= 1, got {nodes_per_step}")
    num_nodes = tree.num_nodes

    def init(item):
        live = item >= 0
        o, d, tmax, skip = ray_of(jnp.maximum(item, 0))
        return ShadowLane(
            node=jnp.where(live, 0, num_nodes).astype(jnp.int32),
            o=o,
            d=d,
            tmax=tmax,
            skip_prim=skip,
            trans=jnp.float32(1.0),
            tests=jnp.zeros((2,), jnp.int32),
        )

    def step(lane):
        o = (lane.o[0], lane.o[1], lane.o[2])
        d = (lane.d[0], lane.d[1], lane.d[2])
        inv = safe_inv3(d)

        def visit(_, c):
            node, at_leaf, prim, visits = c
            active = (node < num_nodes) & ~at_leaf
            i = jnp.minimum(node, num_nodes - 1)
            box, _ = node_aabb_hit(tree, i, o, inv, lane.tmax)  # read by internal nodes
            leaf = active & (tree.prim[i] >= 0)
            nxt = jnp.where(box, i + 1, tree.skip[i])  # for a leaf both are i + 1
            return (jnp.where(active, nxt, node), at_leaf | leaf,
                    jnp.where(leaf, tree.prim[i], prim), visits + active.astype(jnp.int32))

        node, _, prim, visits = lax.fori_loop(
            0, nodes_per_step, visit, (lane.node, jnp.bool_(False), jnp.int32(-1), jnp.int32(0)))
        test = (prim >= 0) & (prim != lane.skip_prim)
        p = jnp.maximum(prim, 0)
        hit, _ = prim_hit(prims, p, o, d, 0.0, lane.tmax)
        hit = hit & test
        trans = jnp.where(hit, lane.trans * prims.tau(p), lane.trans)
        node = jnp.where(trans < threshold, num_nodes, node)
        tests = lane.tests + jnp.stack([visits, test.astype(jnp.int32)])
        return lane._replace(node=node, trans=trans, tests=tests)

    def done(lane):
        return lane.node >= num_nodes

    def emit(lane):
        return {"trans": lane.trans, "tests": lane.tests}

    return init, step, done, emit
