"""Any-hit transmittance of one shadow ray: the product of the transparencies it crosses.

Separate from the closest-k walk (as pbrt keeps Intersect and IntersectP): no list, no cut-off
updates, and it stops as soon as the transmittance falls below ``threshold`` (the light is then
treated as blocked: the returned value is that last, small transmittance).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hairjax.geometry.aabb import safe_inv3
from hairjax.traverse.prims import node_box_hit, prim_hit


class ShadowLane(NamedTuple):
    node: jax.Array  # int32; N = finished
    o: jax.Array  # [3]
    d: jax.Array  # [3] unit, towards the light
    tmax: jax.Array  # float32 distance to the light (FAR for a directional light)
    skip_prim: jax.Array  # int32 segment the ray leaves (excluded: no self-shadowing acne)
    trans: jax.Array  # float32 transmittance so far
    tests: jax.Array  # [2] int32 (node box tests, primitive tests)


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
        box, _ = node_box_hit(tree, i, o, d, safe_inv3(d), lane.tmax)
        box = box & active
        prim = tree.prim[i]
        test = box & (prim >= 0) & (prim != lane.skip_prim)
        p = jnp.maximum(prim, 0)
        hit, _ = prim_hit(prims, p, o, d, 0.0, lane.tmax)
        hit = hit & test
        trans = jnp.where(hit, lane.trans * prims.tau(p), lane.trans)
        nxt = jnp.where(box, i + 1, tree.skip[i])
        nxt = jnp.where(trans < threshold, num_nodes, nxt)
        tests = lane.tests + jnp.stack([active, test]).astype(jnp.int32)
        return lane._replace(node=jnp.where(active, nxt, lane.node), trans=trans, tests=tests)

    def done(lane):
        return lane.node >= num_nodes

    def emit(lane):
        return {"trans": lane.trans, "tests": lane.tests}

    return init, step, done, emit
