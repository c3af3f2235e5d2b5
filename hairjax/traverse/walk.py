"""The threaded BVH walk of one lane, shared by every traversal: a query walked into a sink.

Every traversal here is the same stackless walk over the threaded layout (``hairjax.bvh.layout``:
node i's first child is i + 1, and ``skip[i]`` is where the walk goes when it does not enter
i). What differs is split in two:

* a ``Query`` says what one lane walks with: a ray (``closest.py``), a cone (``cone.py``) or a
  shadow ray (``anyhit.py``). Per step it binds a ``Probe``: the node test (``box(i, tmax) ->
  (hit, t_enter)``) and the leaf test (``leaf(found, prim) -> (tested, hit, t, payload)``).
* a ``Sink`` says what the hits become, and how far the walk still looks: the k-closest list
  with adaptive transparency (``sinks.k_closest``), or a transmittance product that stops the
  lane below a threshold (``sinks.transmittance``).

``walk_kernel(tree, query, sink, visits)`` makes the ``pool.Kernel`` the lane pool schedules.
A step makes up to ``visits`` node visits in a ``fori_loop`` (``walk_to_leaf``), stops at the
first leaf it enters, then runs one leaf test. Under vmap every lane pays for the leaf test
(a ray/cylinder test, or a cone coverage worth several box tests) on every step, and most
visits are internal nodes, so a step that is one box test and one leaf test mostly pays for a
leaf test it does not need. The visits are a loop, not a Python unroll: XLA:CPU fused unrolled
copies together and ran them no faster, while the loop keeps the box test its own small body.
Only a hit moves a sink's cut-off, and a hit is the leaf that ends the loop, so a step of V
visits makes the same visits, with the same cut-offs, as V steps of one: any ``visits >= 1``
gives bit-identical results (tests/test_traverse.py, tests/test_cone.py). Each query's default
(``closest.VISITS_PER_STEP``, ``cone.NODES_PER_STEP``, ``anyhit.NODES_PER_STEP``) is the
fastest of those timed in its pass.

A sink sees the hit a step found at the start of the next step (``Sink.start``), not in the step
that found it: fed straight from the leaf test into the [k]-wide list and AT updates, XLA:CPU
fused the cylinder test into those updates and the step ran ~10x slower; carried through the
loop state, the hit is materialised once. A lane is done when its walk has left the tree and
its sink holds no such pending hit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from hairjax.traverse.pool import Kernel

FAR = 3.0e38  # "no cut-off yet": finite, so comparisons and products never make NaN


class Probe(NamedTuple):
    """One step's tests of a query, bound to its lane's ray or cone."""

    box: Callable  # (node i, tmax) -> (entered, t_enter): the node's box test over [0, tmax]
    leaf: Callable  # (found, prim) -> (tested, hit, t, payload tuple): the leaf's primitive test
    tmax: Any  # the query's own range (FAR: unbounded; a shadow ray's distance to the light)


class Query(NamedTuple):
    """What a lane walks with."""

    start: Callable  # item (>= 0) -> the lane's ray pytree (origin, direction, ...)
    bind: Callable  # ray pytree -> Probe, once per step
    leaf_box: bool = True  # False: a leaf is tested whether its box is entered or not


class Sink(NamedTuple):
    """What a lane's hits become (``hairjax.traverse.sinks``)."""

    init: Callable  # () -> state (a pytree of arrays)
    start: Callable  # state -> (state, rule): take in the pending hit; rule(probe, i) ->
    #                  (enter, culled or None): whether the walk enters node i
    put: Callable  # (state, hit, t, prim, payload) -> (state, stop or None): the step's hit
    emit: Callable  # (state, tests [2], culled) -> the item's result; culled: the visits the
    #                 rule counted as culled (``culls``), its tally (``tally``), or None
    pending: Callable | None = None  # state -> bool: a hit not yet taken in (the lane goes on)
    culls: bool = False  # rule reports culled visits (an int32 count)
    tally: Callable | None = None  # () -> int32 [C] zeros: rule's second value is an int32 [C]
    #                  increment per visit instead (summed; counting sinks, bench)
    buffer: Any = None  # hitbuffer.HitBuffer: hits the pool drains in batches, or None


class Lane(NamedTuple):
    node: jax.Array  # int32 next node to visit; N = finished
    ray: Any  # the query's per-lane pytree
    tests: jax.Array  # [2] int32 (node visits, primitive tests)
    culled: jax.Array | None  # int32 visits the sink's rule counted as culled (culls only),
    #                           or int32 [C] its tally (``Sink.tally``)
    hits: Any  # the sink's state


def walk_to_leaf(tree, node, visits, box_test, culled, leaf_box=True):
    """Up to ``visits`` node visits of the threaded walk from ``node``, stopping after the first
    leaf entered.

    ``box_test(i) -> (box, cut)``: whether the walk enters node ``i``, and whether the visit
    counts as culled (``cut`` None: nothing is counted, ``culled`` is None too; an int32 array:
    added to ``culled`` of its shape, a tally); both are masked for a finished lane. With ``leaf_box`` False a leaf is entered whatever its box test says
    (any-hit: its next node is i + 1 either way, and its primitive test decides). Returns (next
    node, found a leaf, its segment (meaningful only if found), visits made, ``culled`` plus the
    visits counted as culled).
    """
    num_nodes = tree.num_nodes
    counting = culled is not None

    def visit(_, c):
        node, found, count, culled = c
        active = (node < num_nodes) & ~found
        i = jnp.minimum(node, num_nodes - 1)
        box, cut = box_test(i)
        is_leaf = tree.prim[i] >= 0
        if not leaf_box:
            box = box | is_leaf
        box = box & active
        leaf = box & is_leaf
        # the walk stays AT the leaf; its segment is read once, after the loop
        nxt = jnp.where(leaf, i, jnp.where(box, i + 1, tree.skip[i]))
        if counting and cut.dtype == jnp.bool_:
            culled = culled + (cut & active).astype(jnp.int32)
        elif counting:
            culled = culled + jnp.where(active, cut, 0).astype(jnp.int32)
        return jnp.where(active, nxt, node), found | leaf, count + active.astype(jnp.int32), culled

    node, found, count, culled = jax.lax.fori_loop(
        0, visits, visit, (node, jnp.bool_(False), jnp.int32(0), culled))
    # Carrying the leaf's segment through the loop instead made the ray walk's trace pass
    # 10-18% slower.
    i = jnp.minimum(node, num_nodes - 1)
    return jnp.where(found, i + 1, node), found, jnp.maximum(tree.prim[i], 0), count, culled


def walk_kernel(tree, query: Query, sink: Sink, visits: int) -> Kernel:
    """The ``pool.Kernel`` walking ``query``'s lanes through ``tree`` into ``sink``, ``visits``
    (static, >= 1) node visits per step."""
    num_nodes = tree.num_nodes
    buf = sink.buffer

    def init(item):
        live = item >= 0
        return Lane(
            node=jnp.where(live, 0, num_nodes).astype(jnp.int32),
            ray=query.start(jnp.maximum(item, 0)),
            tests=jnp.zeros((2,), jnp.int32),
            culled=jnp.int32(0) if sink.culls else (None if sink.tally is None else sink.tally()),
            hits=sink.init(),
        )

    def step(lane):
        hits, rule = sink.start(lane.hits)
        probe = query.bind(lane.ray)
        node, found, p, visits_made, culled = walk_to_leaf(
            tree, lane.node, visits, lambda i: rule(probe, i), lane.culled, query.leaf_box)
        tested, hit, t, payload = probe.leaf(found, p)
        hits, stop = sink.put(hits, hit, t, p, payload)
        if stop is not None:
            node = jnp.where(stop, num_nodes, node)
        tests = lane.tests + jnp.stack([visits_made, tested.astype(jnp.int32)])
        return Lane(node=node, ray=lane.ray, tests=tests, culled=culled, hits=hits)

    def done(lane):
        out = lane.node >= num_nodes
        return out if sink.pending is None else out & ~sink.pending(lane.hits)

    def emit(lane):
        return sink.emit(lane.hits, lane.tests, lane.culled)

    if buf is None:
        return Kernel(init, step, done, emit)
    return Kernel(init, step, done,
                  lambda lane: (emit(lane), buf.held(lane.hits)),
                  lambda lane: buf.due(lane.hits),
                  lambda lane: lane._replace(hits=buf.flush(lane.hits)),
                  lambda out: buf.finish(*out))
