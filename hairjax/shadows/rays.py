"""Shadow rays: one per selected shading point and light, run through the lane pool.

The two ray sources (the BVH's any-hit walk, ``BvhRays``, and the light grid's texel lists,
``hairjax.shadows.grid.LightGrid``) share the queue: the selected (point, light) slots are
compacted into one queue (``shadow_queue``) whose entry i makes its ray only when a lane takes
it, so a queue of mostly empty slots costs its real rays alone. They differ only in the kernel
a lane runs (``run_rays``' ``kernel_of``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from hairjax.bvh.layout import Threaded
from hairjax.geometry.lights import light_direction, light_of
from hairjax.shadows.source import TransmitOptions
from hairjax.traverse.anyhit import shadow_kernel_of
from hairjax.traverse.closest import FAR
from hairjax.traverse.pool import run_pool


def shadow_queue(lights, points, point_prim, point_sel):
    """The shadow rays of shading points [P, 3] as a queue: (ray_of(i) -> (origin [3], unit dir
    [3], tmax, skip prim) of entry i, idx [C] the (point, light) slot of each entry, num the
    real entries, C = P x NL the capacity). Only ``point_sel`` [P] points are queued; a ray
    skips its point's own segment ``point_prim`` [P]."""
    nl = lights.count
    mask = jnp.broadcast_to(point_sel[:, None], (points.shape[0], nl)).reshape(-1)
    cap = mask.shape[0]
    (idx,) = jnp.nonzero(mask, size=cap, fill_value=0)
    num = jnp.sum(mask.astype(jnp.int32))

    def ray_of(i):  # queue entry i: slot idx[i] = (point, light), made when a lane takes it
        slot = idx[i]
        point, j = slot // nl, slot % nl
        p = points[point]
        towards, tmax = light_direction(light_of(lights, j), (p[0], p[1], p[2]))
        return p, jnp.stack(towards), jnp.minimum(tmax, FAR), point_prim[point]

    return ray_of, idx, num, cap


def run_rays(kernel_of, lights, points, point_prim, point_sel, opts: TransmitOptions):
    """(transmittance [P, NL], counts [4]) of the shadow rays of ``point_sel`` points, each run
    by the lane-pool kernel ``kernel_of(ray_of, light_of)`` (``light_of(i)``: queue entry i's
    light). Counts: node box tests, primitive tests, rays cast, pool steps. Points not selected
    get transmittance 0 and cost nothing."""
    nl = lights.count
    ray_of, idx, num, cap = shadow_queue(lights, points, point_prim, point_sel)
    kernel = kernel_of(ray_of, lambda i: idx[i] % nl)
    res, steps = run_pool(kernel, num, cap, lanes=opts.lanes, refill_every=opts.refill_every)
    live = jnp.arange(cap) < num
    trans = jnp.zeros((cap,), jnp.float32).at[jnp.where(live, idx, cap)].set(
        res["trans"], mode="drop"
    )
    tests = jnp.sum(jnp.where(live[:, None], res["tests"], 0), axis=0)
    counts = jnp.concatenate([tests, num[None], jnp.asarray(steps, jnp.int32)[None]])
    return trans.reshape(-1, nl), counts


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["tree"],
    meta_fields=["leaf_box"],
)
@dataclasses.dataclass(frozen=True)
class BvhRays:
    """Shadow rays that walk the scene's BVH (the paper's; any light). ``leaf_box``: a leaf's
    AABB gates its cylinder test (``anyhit.shadow_query``; False tests every leaf reached, the
    same hits)."""

    tree: Threaded
    leaf_box: bool = True

    def transmit(self, prims, lights, points, point_prim, point_sel, opts: TransmitOptions):
        def kernel_of(ray_of, light_of):
            del light_of  # a BVH walk serves every light alike
            return shadow_kernel_of(self.tree, prims, ray_of, threshold=opts.threshold,
                                    leaf_box=self.leaf_box)

        return run_rays(kernel_of, lights, points, point_prim, point_sel, opts)

    def nbytes(self) -> int:
        return 0  # the scene's own BVH: nothing built for the shadows
