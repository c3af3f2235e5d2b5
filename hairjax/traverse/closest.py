"""Closest-k traversal of one ray: the k nearest hair hits, and adaptive transparency of all.

``closest_kernel`` is the ray query on the walk engine (``hairjax.traverse.walk``): the node
test is the ray's slab test of the node's AABB, or of its OBB for a hybrid OBB leaf
(``prims.node_box_hit``); the leaf test is the ray/cylinder test of the leaf's segment. Its hits
go to the k-closest sink (``sinks.k_closest``: the list, AT, the paper or exact cut-off, the hit
buffer), with each hit's transmittance the segment's transparency.

Opaque hits (transparency 0; ``Prims.opacity``) also cut (``opaque_cut``). For opaque hair the
walk is then a closest-hit walk, the ray query a peer renderer makes (Mitsuba, Embree): on
opaque straight.hair at 256x256 it visits ~56 nodes per ray instead of the paper rule's ~203
(``docs/notes/opaque-cut.md``). Hair with no opaque segment compiles without it.

The defaults are the fastest settings measured on the trace pass at 256x256, one ray per pixel
(the pass times ``python -m hairjax.bench.profile_passes`` prints): a step makes up to 4 node
visits (8 were no faster, 16 slower), and each lane buffers 16 hits (8 and 16 both ~1.3-1.5x
faster than no buffer; 16 flushes less often).
"""

from __future__ import annotations

from hairjax.geometry.aabb import safe_inv3
from hairjax.traverse import sinks
from hairjax.traverse.prims import node_box_hit, prim_hit
from hairjax.traverse.walk import FAR, Probe, Query, walk_kernel

__all__ = ["FAR", "HIT_BUFFER", "VISITS_PER_STEP", "closest_kernel", "ray_query"]

HIT_BUFFER = 16  # hits buffered per lane before AT (sinks.k_closest); any value, same result
VISITS_PER_STEP = 4  # node visits per step (walk.walk_to_leaf); any value >= 1, same result


def ray_query(tree, prims, origins, dirs):
    """``walk.Query`` of the rays ``origins, dirs`` [R, 3] (unit directions)."""

    def start(i):
        return origins[i], dirs[i]

    def bind(ray):
        o = (ray[0][0], ray[0][1], ray[0][2])
        d = (ray[1][0], ray[1][1], ray[1][2])
        inv = safe_inv3(d)

        def leaf(found, p):
            hit, t = prim_hit(prims, p, o, d, 0.0, FAR)
            return found, hit & found, t, ()

        return Probe(lambda i, tmax: node_box_hit(tree, i, o, d, inv, tmax), leaf, FAR)

    return Query(start, bind)


def closest_kernel(tree, prims, origins, dirs, *, k=8, at_nodes=8, cutoff="paper", factor=1.13,
                   hit_buffer=HIT_BUFFER, opaque_cut=True, visits_per_step=VISITS_PER_STEP):
    """Kernel (``pool.Kernel``) for the rays ``origins, dirs`` [R, 3].

    emit: ``sinks.Closest``: ``frag_t`` [k] ascending hit distances (FAR = empty), ``frag_prim``
    [k] (-1 = empty), ``frag_f`` None, ``at``, ``overflow``, ``tests`` [2] (node box tests,
    cylinder tests), ``culled_full``.
    ``hit_buffer`` (static): hits buffered per lane before AT sees them; 0 inserts every hit in
    its step (the reference). Any value gives the same result.
    ``opaque_cut`` (static): cull behind the nearest opaque hit found (module docstring); False
    is the reference the tests compare it with. Off by itself where no segment is opaque.
    ``visits_per_step`` (static): node visits per step; 1 is the reference.
    """
    if visits_per_step < 1:
        raise ValueError(f"visits_per_step must be >= 1, got {visits_per_step}")
    opaque_cut = bool(opaque_cut) and prims.opacity != "never"
    sink = sinks.k_closest(k=k, at_nodes=at_nodes, cutoff=cutoff, factor=factor,
                           hit_buffer=hit_buffer, tau=prims.tau,
                           opaque=prims.is_opaque if opaque_cut else None)
    return walk_kernel(tree, ray_query(tree, prims, origins, dirs), sink, visits_per_step)
