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
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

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


def shadow_kernel(tree, prims, origins, dirs, tmaxs, skip_prims, *, threshold=0.05):
    """Kernel (init, step, done, emit) for shadow rays [R, 3] with per-ray tmax and origin prim.

    Why exclude the origin segment rather than offset the origin: an offset large enough for
    float32 at 1e5 from the origin is larger than a thin hair's radius and would let shadow
    rays skip neighbouring strands; excluding the segment it starts on is exact. Its strand
    neighbours at a joint are different segments and may still (correctly) shadow it.
    """
    num_nodes = tree.num_nodes

    def init(item):
        live = item >= 0
        i = jnp.maximum(item, 0)
        return ShadowLane(
            node=jnp.where(live, 0, num_nodes).astype(jnp.int32),
            o=origins[i],
            d=dirs[i],
            tmax=tmaxs[i],
            skip_prim=skip_prims[i],
            trans=jnp.float32(1.0),
            tests=jnp.zeros((2,), jnp.int32),
        )

    def step(lane):
        active = lane.node < num_nodes
        i = jnp.minimum(lane.node, num_nodes - 1)
        o = (lane.o[0], lane.o[1], lane.o[2])
        d = (lane.d[0], lane.d[1], lane.d[2])
        box, _ = node_aabb_hit(tree, i, o, safe_inv3(d), lane.tmax)  # read by internal nodes
        prim = tree.prim[i]
        test = active & (prim >= 0) & (prim != lane.skip_prim)
        p = jnp.maximum(prim, 0)
        hit, _ = prim_hit(prims, p, o, d, 0.0, lane.tmax)
        hit = hit & test
        trans = jnp.where(hit, lane.trans * prims.tau(p), lane.trans)
        nxt = jnp.where(box, i + 1, tree.skip[i])  # for a leaf both are i + 1
        nxt = jnp.where(trans < threshold, num_nodes, nxt)
        tests = lane.tests + jnp.stack([active, test]).astype(jnp.int32)
        return lane._replace(node=jnp.where(active, nxt, lane.node), trans=trans, tests=tests)

    def done(lane):
        return lane.node >= num_nodes

    def emit(lane):
        return {"trans": lane.trans, "tests": lane.tests}

    return init, step, done, emit
