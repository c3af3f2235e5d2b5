"""Closest-k traversal of one ray, feeding adaptive transparency with every hit found.

The walk follows the threaded layout (``hairjax.bvh.layout``). A node is culled when its entry
distance exceeds the lane's cut-off ``tcut``:

* ``cutoff = "paper"``: after each hit, tcut = min(tcut, factor * t_hit) (factor 1.13) -- the
  paper's rule; it only ever decreases, and it may cull hits that belong among the k closest.
* ``cutoff = "exact"``: tcut = the k-th closest distance once k hits are held; never culls one
  of the k closest, so the kept list is exact.

Opaque hits (transparency 0; ``Prims.opacity``) also cut: tcut = min(tcut, t_hit) under either
rule. Behind an opaque hit AT's visibility is exactly 0 (a product with tau = 0), so a fragment
there gets weight 0 whatever else the list holds: the image is unchanged, bit for bit where all
hair is opaque (tests/test_opaque_cut.py), and a node whose entry equals t_hit is still visited,
so hits tied with it are kept. For opaque hair this is a closest-hit walk, the ray query a peer
renderer makes (Mitsuba, Embree): on opaque straight.hair at 256x256 it visits ~56 nodes per
ray instead of the paper rule's ~203 (``docs/notes/opaque-cut.md``). Hair with no opaque
segment compiles without it.

Nothing is lost silently. ``overflow`` counts hits that found the k-list full (they reached AT,
and one fragment fell off the list). ``culled_full`` counts, for the exact rule, nodes whose box
the ray does enter but beyond the k-th distance: they may hold hits that neither the list nor
AT ever sees (the exact rule's price; with fewer than k hits it never culls). The box is tested
to FAR and its entry compared with tcut, which is the same test as a slab test to tcut.

Hit buffer (``hit_buffer = B > 0``, the default): the walk only needs the cut-off, so a step
appends its hit to a per-lane buffer of B (one masked [B] write) instead of inserting it into
AT (K+1-wide ops and an argmin, run under vmap on every step of every lane, though only a few
% of steps find a hit: ~30% of the trace pass on straight.hair). The paper rule's cut-off is one
scalar min; the exact rule's needs the k-th distance, so it keeps the k-list insert in the step.
When any lane's buffer is full, the pool flushes all (``pool.Kernel.flush``: a pool-wide
branch), and the rest is drained for all rays after the walks (``finish``); both kernels share
this machinery (``hairjax.traverse.hitbuffer``). Hits enter the list
and AT in the order they were found, as with B = 0 (every hit inserted in its step, kept as the
reference): the same operations on the same values, so lists, AT states and counters are
bit-identical.

Visits per step (``visits_per_step = V``, default 4): a step makes up to V node visits in a
``fori_loop`` and stops at the first leaf whose box is hit; that leaf's cylinder test ends the
step. Only a hit moves the cut-offs, so the walk visits the same nodes in the same order with
the same cut-offs as one visit per step, and the results are bit-identical
(tests/test_traverse.py). The loop's body is the box test alone, a few fusions; a whole step is
~50 (the cylinder test, the buffered insert, the cut-off updates). Opaque straight.hair spends
~56 visits per ray for ~6 leaf hits (AABB tree), so most steps were a box test paying for a
step. Measured (session 9, `/tmp/s9/vps.py`, the trace pass at 256x256, one ray per pixel, one
device, medians of 3-5 alternating runs): opaque, AABB 1 -> 4 visits 0.34-0.39 -> 0.26-0.30 s,
hybrid 0.54 -> 0.32 s; the file's transparency, paper rule 1.50 -> 1.13 s, exact rule 0.92 ->
0.66 s. 8 visits were no faster than 4, and 16 slower. Session 8 had timed a loop like this one
on 16,384 rays as no faster (1 visit 225-324 ms, 4 visits 198-294 ms, a noisier host); these
whole-image runs agree with each other in all four settings.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hairjax.geometry.aabb import safe_inv3
from hairjax.render import at as atmod
from hairjax.traverse import hitbuffer
from hairjax.traverse.pool import Kernel
from hairjax.traverse.prims import node_box_hit, prim_hit, walk_to_leaf

FAR = 3.0e38  # "no cut-off yet": finite, so comparisons and products never make NaN
# Default hit-buffer size. Measured (straight.hair, 128x128, one ray per pixel, CPU time of the
# trace pass): B = 8 and 16 both ~1.3-1.5x faster than B = 0 (paper rule), their difference
# within the noise; 16 flushes less often (20 vs 65 flushes in ~2500 pool steps).
HIT_BUFFER = 16
# Node visits per step (module docstring); any value >= 1 gives the same result.
VISITS_PER_STEP = 4


# The lane fields a walk's result holds (``emit``), before the hit buffer's are added.
RESULTS = ("frag_t", "frag_prim", "at", "tests", "overflow", "culled_full")


class RayLane(NamedTuple):
    node: jax.Array  # int32 next node to visit; N = finished
    o: jax.Array  # [3] origin
    d: jax.Array  # [3] unit direction
    tcut: jax.Array  # float32 culling distance
    frag_t: jax.Array  # [k] float32 ascending hit distances (FAR = empty)
    frag_prim: jax.Array  # [k] int32 segment of each hit (-1 = empty)
    at: tuple  # adaptive transparency state (hairjax.render.at)
    tests: jax.Array  # [2] int32 (node box tests, primitive tests)
    overflow: jax.Array  # int32 hits that did not fit the k-list (kept only in AT)
    culled_full: jax.Array  # int32 nodes entered beyond the k-th hit of a full list, culled
    pend_hit: jax.Array  # bool: the previous step found a hit not yet inserted
    pend_t: jax.Array  # float32 its distance
    pend_prim: jax.Array  # int32 its segment
    buf_t: jax.Array  # [B] float32 hits found but not yet in AT (and the paper rule's list)
    buf_prim: jax.Array  # [B] int32 their segments
    buf_n: jax.Array  # int32 hits in the buffer, in found order


def insert_sorted(ts, ids, t, prim, ok):
    """Insert (t, prim) into the ascending k-list; the farthest falls off. No-op if not ok."""
    k = ts.shape[0]
    pos = jnp.sum((ts <= t).astype(jnp.int32))
    idx = jnp.arange(k)
    prev_t = jnp.concatenate([ts[:1], ts[:-1]])
    prev_i = jnp.concatenate([ids[:1], ids[:-1]])
    new_t = jnp.where(idx < pos, ts, jnp.where(idx == pos, t, prev_t))
    new_i = jnp.where(idx < pos, ids, jnp.where(idx == pos, prim, prev_i))
    return jnp.where(ok, new_t, ts), jnp.where(ok, new_i, ids)


def closest_kernel(tree, prims, origins, dirs, *, k=8, at_nodes=8, cutoff="paper", factor=1.13,
                   hit_buffer=HIT_BUFFER, opaque_cut=True, visits_per_step=VISITS_PER_STEP):
    """Kernel (``pool.Kernel``) for the rays ``origins, dirs`` [R, 3].

    ``hit_buffer`` (static): hits buffered per lane before AT sees them (module docstring);
    0 inserts every hit in its step (the reference). Any value gives the same result.
    ``opaque_cut`` (static): cull behind the nearest opaque hit found (module docstring); False
    is the reference the tests compare it with. Off by itself where no segment is opaque.
    ``visits_per_step`` (static): node visits per step (module docstring); 1 is the reference.
    """
    num_nodes = tree.num_nodes
    if visits_per_step < 1:
        raise ValueError(f"visits_per_step must be >= 1, got {visits_per_step}")
    if cutoff not in ("paper", "exact"):
        raise ValueError(f"cutoff must be 'paper' or 'exact', not {cutoff!r}")
    if hit_buffer < 0:
        raise ValueError(f"hit_buffer must be >= 0, got {hit_buffer}")
    nbuf = int(hit_buffer)
    opaque_cut = bool(opaque_cut) and prims.opacity != "never"
    # The exact rule's cut-off is the k-th distance: its list stays current in the step.
    list_in_step = nbuf == 0 or cutoff == "exact"

    def list_insert(ft, fp, overflow, hit, t, p):
        # A hit into a full list drops one fragment: itself (if farthest) or the k-th one.
        full = fp[k - 1] >= 0
        overflow = overflow + (hit & full).astype(jnp.int32)
        ft, fp = insert_sorted(ft, fp, t, p, hit)
        return ft, fp, overflow

    def at_insert(at_state, hit, t, p):
        at_new = atmod.at_insert(at_state, t, prims.tau(p))
        return jax.tree_util.tree_map(lambda a, b: jnp.where(hit, a, b), at_new, at_state)

    def insert_buffered(s, hit, t, p):
        """One buffered hit into AT (and the list, if it is not kept current in the step)."""
        ft, fp, overflow = s["frag_t"], s["frag_prim"], s["overflow"]
        if not list_in_step:
            ft, fp, overflow = list_insert(ft, fp, overflow, hit, t, p)
        return {"frag_t": ft, "frag_prim": fp, "overflow": overflow,
                "at": at_insert(s["at"], hit, t, p)}

    def init(item):
        live = item >= 0
        i = jnp.maximum(item, 0)
        return RayLane(
            node=jnp.where(live, 0, num_nodes).astype(jnp.int32),
            o=origins[i],
            d=dirs[i],
            tcut=jnp.float32(FAR),
            frag_t=jnp.full((k,), FAR, jnp.float32),
            frag_prim=jnp.full((k,), -1, jnp.int32),
            at=atmod.at_init(at_nodes),
            tests=jnp.zeros((2,), jnp.int32),
            overflow=jnp.int32(0),
            culled_full=jnp.int32(0),
            pend_hit=jnp.bool_(False),
            pend_t=jnp.float32(FAR),
            pend_prim=jnp.int32(0),
            buf_t=jnp.full((nbuf,), FAR, jnp.float32),
            buf_prim=jnp.zeros((nbuf,), jnp.int32),
            buf_n=jnp.int32(0),
        )

    def step(lane):
        # Software-pipelined: first insert the hit the previous step found, then test this
        # step's node. Carrying the hit through the loop state makes XLA materialise it; fed
        # straight into the k-list and AT updates, XLA:CPU fused the cylinder test into those
        # [k]-wide updates and the step ran ~10x slower (measured, see the README). The buffer
        # write is pipelined the same way.
        hit, t, p = lane.pend_hit, lane.pend_t, lane.pend_prim
        ft, fp, overflow = lane.frag_t, lane.frag_prim, lane.overflow
        if list_in_step:
            ft, fp, overflow = list_insert(ft, fp, overflow, hit, t, p)
        at_state, buf_t, buf_prim, buf_n = lane.at, lane.buf_t, lane.buf_prim, lane.buf_n
        if nbuf == 0:
            at_state = at_insert(at_state, hit, t, p)
        else:  # the pool flushes a full buffer before the next step (flush_due)
            (buf_t, buf_prim), buf_n = hitbuffer.put((buf_t, buf_prim), buf_n, hit, (t, p))
        # ``tcut`` (carried): the paper rule's distance, or for the exact rule the opaque cut
        # alone; the exact rule's k-th distance ``kcut`` is read from the list each step.
        tcut = lane.tcut
        if cutoff == "paper":
            tcut = jnp.where(hit, jnp.minimum(tcut, factor * t), tcut)
        if opaque_cut:
            tcut = jnp.where(hit & prims.is_opaque(p), jnp.minimum(tcut, t), tcut)

        o = (lane.o[0], lane.o[1], lane.o[2])
        d = (lane.d[0], lane.d[1], lane.d[2])
        inv = safe_inv3(d)
        if cutoff == "exact":
            full = fp[k - 1] >= 0
            kcut = jnp.where(full, ft[k - 1], FAR)

        def box_test(i):
            if cutoff == "paper":
                return node_box_hit(tree, i, o, d, inv, tcut)[0], jnp.bool_(False)
            entered, t_enter = node_box_hit(tree, i, o, d, inv, FAR)
            box = entered & (t_enter <= jnp.minimum(kcut, tcut))
            # Only what the k-th distance culls counts: behind an opaque hit nothing is visible.
            return box, entered & ~box & full & (t_enter <= tcut)

        node, test, p, visits, culled_full = walk_to_leaf(tree, lane.node, visits_per_step,
                                                          box_test, lane.culled_full)
        hit, t = prim_hit(prims, p, o, d, 0.0, FAR)
        tests = lane.tests + jnp.stack([visits, test.astype(jnp.int32)])
        return RayLane(
            node=node,
            o=lane.o,
            d=lane.d,
            tcut=tcut,
            frag_t=ft,
            frag_prim=fp,
            at=at_state,
            tests=tests,
            overflow=overflow,
            culled_full=culled_full,
            pend_hit=hit & test,
            pend_t=t,
            pend_prim=p,
            buf_t=buf_t,
            buf_prim=buf_prim,
            buf_n=buf_n,
        )

    def done(lane):
        return (lane.node >= num_nodes) & ~lane.pend_hit

    def emit(lane):
        return {f: getattr(lane, f) for f in RESULTS}

    if nbuf == 0:
        return Kernel(init, step, done, emit)
    return hitbuffer.buffered_kernel(
        init, step, done, emit, state_fields=("frag_t", "frag_prim", "overflow", "at"),
        buf_fields=("buf_t", "buf_prim"), insert=insert_buffered)
