"""What a walk's hits become (``walk.Sink``): the k-closest list with AT, or a transmittance.

``k_closest`` keeps the k nearest hits of a ray or a cone (depth, segment, and a cone
fragment's coverage) and feeds every hit to adaptive transparency
(``hairjax.fragments.at``). It culls a node whose entry lies beyond the lane's cut-off:

* ``cutoff = "paper"``: after each hit, tcut = min(tcut, factor * t) (the paper's rule, factor
  1.13); it only decreases, and it may cull hits that belong among the k closest.
* ``cutoff = "exact"``: the k-th closest depth once k hits are held; it never culls one of the k
  closest, so the kept list is exact. What it culls is counted (``culled_full``: nodes entered
  beyond the k-th depth of a full list, whose hits neither the list nor AT sees). The box is
  tested to FAR and its entry compared with the cut-off: the same test as a slab test to it.
* ``opaque`` (a per-segment predicate, or None): an opaque hit also cuts, tcut = min(tcut, t),
  under either rule. Behind an opaque hit AT's visibility is exactly 0, so the image is
  unchanged (tests/test_opaque_cut.py), and a node entered at exactly t is still visited, so
  hits tied with it are kept. For opaque hair this makes the walk a closest-hit query.

``overflow`` counts hits that found the list full (they reach AT; one fragment falls off).

The sink's state is typed: ``Hits`` (depth, segment, a cone fragment's coverage) for the kept
list, the hit buffer and the pending hit, ``Kept`` for what a hit-buffer drain updates, and
``KState`` around them; a walk emits ``Closest``.

Hit buffer (``hit_buffer = B > 0``): a step appends its hit to B slots of the lane (one masked
write per field) instead of running the K+1-wide AT insert and argmin, which under vmap every
lane would pay on every step though only a few % of steps find a hit. The paper rule's cut-off
is one scalar min, so the list waits in the buffer too; the exact rule's needs the k-th depth,
so its list insert stays in the step. The pool drains the buffers (``hitbuffer``) in found
order: the same inserts on the same values as B = 0, so lists, AT states and counters are
bit-identical (tests/test_hit_buffer.py).

``transmittance`` multiplies the transparencies of the hits (any order: a shadow ray keeps no
list) and stops the lane once the product falls below ``threshold``, the light then counted as
blocked (the value returned is that last, small product).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hairjax.fragments import at as atmod
from hairjax.fragments.klist import insert_sorted
from hairjax.traverse import hitbuffer
from hairjax.traverse.walk import FAR, Sink


class Hits(NamedTuple):
    """Hits of one lane, field by field: [k] the kept list, [B] the hit buffer, [] one hit."""

    t: jax.Array  # float32 depth (FAR: empty)
    prim: jax.Array  # int32 segment (-1: an empty list slot; 0 in an empty buffer slot)
    f: jax.Array | None = None  # float32 coverage of a cone fragment (0: empty); None for rays


class Kept(NamedTuple):
    """What a lane keeps of its hits, and what a hit-buffer drain updates."""

    frags: Hits  # [k] the k closest hits, ascending by depth
    at: atmod.ATState  # adaptive transparency of every hit
    overflow: jax.Array  # int32 hits that found the list full


class KState(NamedTuple):
    """The k-closest sink's state of one lane."""

    kept: Kept
    tcut: jax.Array  # float32 cut-off carried: the paper rule's, or the exact rule's opaque cut
    pend_hit: jax.Array  # bool: the last step found a hit not taken in yet
    pend: Hits  # [] that hit
    buf: Hits | None  # [B] buffered hits in found order (None: no buffer)
    buf_n: jax.Array | None  # int32 hits buffered (None: no buffer)


class Closest(NamedTuple):
    """What a closest-k walk emits for one ray or cone (each field [S, ...] over the pool's
    items)."""

    frag_t: jax.Array  # [k] float32 hit depths, ascending (FAR: empty)
    frag_prim: jax.Array  # [k] int32 segments (-1: empty)
    frag_f: jax.Array | None  # [k] float32 cone coverage (0: empty); None for rays
    at: atmod.ATState  # adaptive transparency of every hit ([at_nodes] nodes)
    overflow: jax.Array  # int32 hits that found the list full
    tests: jax.Array  # [2] int32 node tests, primitive tests
    culled_full: jax.Array  # int32 nodes culled beyond the k-th depth of a full list (exact)


def _kept(res: Closest) -> Kept:
    return Kept(Hits(res.frag_t, res.frag_prim, res.frag_f), res.at, res.overflow)


def k_closest(*, k, at_nodes, cutoff, factor, hit_buffer, tau, opaque=None, coverage=False):
    """``Sink`` keeping the k closest hits and AT; emit: ``Closest``.

    ``tau(prim) -> transmittance`` of one hit; with ``coverage`` (a cone's fragments: the
    query's leaf test returns the coverage f as its one payload value) ``tau(prim, f)``.
    """
    if cutoff not in ("paper", "exact"):
        raise ValueError(f"cutoff must be 'paper' or 'exact', not {cutoff!r}")
    if hit_buffer < 0:
        raise ValueError(f"hit_buffer must be >= 0, got {hit_buffer}")
    nbuf = int(hit_buffer)
    # The exact rule's cut-off is the k-th distance: its list stays current in the step.
    list_in_step = nbuf == 0 or cutoff == "exact"

    def empty(shape, prim):
        return Hits(jnp.full(shape, FAR, jnp.float32), jnp.full(shape, prim, jnp.int32),
                    jnp.zeros(shape, jnp.float32) if coverage else None)

    def list_insert(kept, hit, entry):
        # A hit into a full list drops one fragment: itself (if farthest) or the k-th one.
        full = kept.frags.prim[k - 1] >= 0
        lists, tree = jax.tree_util.tree_flatten(kept.frags)
        lists = insert_sorted(tuple(lists), tuple(jax.tree_util.tree_leaves(entry)), hit)
        return kept._replace(frags=jax.tree_util.tree_unflatten(tree, lists),
                             overflow=kept.overflow + (hit & full).astype(jnp.int32))

    def at_insert(at_state, hit, entry):
        trans = tau(entry.prim) if entry.f is None else tau(entry.prim, entry.f)
        at_new = atmod.at_insert(at_state, entry.t, trans)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(hit, a, b), at_new, at_state)

    def insert_buffered(kept, hit, entry):
        """One buffered hit into AT (and the list, if it is not kept current in the step)."""
        if not list_in_step:
            kept = list_insert(kept, hit, entry)
        return kept._replace(at=at_insert(kept.at, hit, entry))

    def init():
        return KState(kept=Kept(empty((k,), -1), atmod.at_init(at_nodes), jnp.int32(0)),
                      tcut=jnp.float32(FAR), pend_hit=jnp.bool_(False), pend=empty((), 0),
                      buf=empty((nbuf,), 0) if nbuf else None,
                      buf_n=jnp.int32(0) if nbuf else None)

    def start(s):
        hit, entry = s.pend_hit, s.pend
        t, p = entry.t, entry.prim
        kept, buf, buf_n = s.kept, s.buf, s.buf_n
        if list_in_step:
            kept = list_insert(kept, hit, entry)
        if nbuf == 0:
            kept = kept._replace(at=at_insert(kept.at, hit, entry))
        else:  # the pool flushes a full buffer before the next step (HitBuffer.due)
            buf, buf_n = hitbuffer.put(buf, buf_n, hit, entry)
        # ``tcut`` (carried): the paper rule's distance, or for the exact rule the opaque cut
        # alone; the exact rule's k-th distance ``kcut`` is read from the list each step.
        tcut = s.tcut
        if cutoff == "paper":
            tcut = jnp.where(hit, jnp.minimum(tcut, factor * t), tcut)
        if opaque is not None:
            tcut = jnp.where(hit & opaque(p), jnp.minimum(tcut, t), tcut)
        s = s._replace(kept=kept, tcut=tcut, buf=buf, buf_n=buf_n)
        if cutoff == "exact":
            full = kept.frags.prim[k - 1] >= 0
            kcut = jnp.where(full, kept.frags.t[k - 1], FAR)

        def rule(probe, i):
            if cutoff == "paper":
                return probe.box(i, tcut)[0], jnp.bool_(False)
            entered, t_enter = probe.box(i, FAR)
            box = entered & (t_enter <= jnp.minimum(kcut, tcut))
            # Only what the k-th distance culls counts: behind an opaque hit nothing is visible.
            return box, entered & ~box & full & (t_enter <= tcut)

        return s, rule

    def put(s, hit, t, p, payload):
        return s._replace(pend_hit=hit, pend=Hits(t, p, payload[0] if coverage else None)), None

    def emit(s, tests, culled):
        fr = s.kept.frags
        return Closest(fr.t, fr.prim, fr.f, s.kept.at, s.kept.overflow, tests, culled)

    def flush(s):
        return s._replace(kept=hitbuffer.drain(s.kept, s.buf, s.buf_n, insert_buffered),
                          buf_n=jnp.int32(0))

    def finish(res, held):
        kept = hitbuffer.drain_all(_kept(res), *held, insert_buffered)
        return res._replace(frag_t=kept.frags.t, frag_prim=kept.frags.prim, frag_f=kept.frags.f,
                            at=kept.at, overflow=kept.overflow)

    buffer = None
    if nbuf:
        buffer = hitbuffer.HitBuffer(held=lambda s: (s.buf, s.buf_n),
                                     due=lambda s: s.buf_n >= nbuf, flush=flush, finish=finish)
    return Sink(init, start, put, emit, pending=lambda s: s.pend_hit, culls=True,
                buffer=buffer)


def transmittance(*, tau, threshold):
    """``Sink`` multiplying ``tau(prim)`` over the hits; stops the lane below ``threshold``.
    emit: ``trans``, ``tests`` [2]."""

    def start(s):
        return s, lambda probe, i: (probe.box(i, probe.tmax)[0], None)

    def put(s, hit, t, p, extra):
        trans = jnp.where(hit, s["trans"] * tau(p), s["trans"])
        return {"trans": trans}, trans < threshold

    return Sink(lambda: {"trans": jnp.float32(1.0)}, start, put,
                lambda s, tests, culled: {"trans": s["trans"], "tests": tests})
