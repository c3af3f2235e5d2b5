"""What a walk's hits become (``walk.Sink``): the k-closest list with AT, or a transmittance.

``k_closest`` keeps the k nearest hits of a ray or a cone (depth, segment, and any payload such
as a cone fragment's coverage) and feeds every hit to adaptive transparency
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

Hit buffer (``hit_buffer = B > 0``): a step appends its hit to B slots of the lane (one masked
write per payload) instead of running the K+1-wide AT insert and argmin, which under vmap every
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

import jax
import jax.numpy as jnp

from hairjax.fragments import at as atmod
from hairjax.fragments.klist import insert_sorted
from hairjax.traverse import hitbuffer
from hairjax.traverse.walk import FAR, Sink


def k_closest(*, k, at_nodes, cutoff, factor, hit_buffer, tau, opaque=None, payload=()):
    """``Sink`` keeping the k closest hits and AT.

    ``tau(prim, *payload) -> transmittance`` of one hit; ``payload``: ``(name, dtype)`` of each
    per-hit value beyond depth and segment (the query's leaf test returns them in this order;
    emitted as ``frag_<name>``, 0 where empty). emit: ``frag_t`` [k] ascending (FAR = empty),
    ``frag_prim`` [k] (-1 = empty), ``frag_<name>`` [k], ``at``, ``overflow``.
    """
    if cutoff not in ("paper", "exact"):
        raise ValueError(f"cutoff must be 'paper' or 'exact', not {cutoff!r}")
    if hit_buffer < 0:
        raise ValueError(f"hit_buffer must be >= 0, got {hit_buffer}")
    nbuf = int(hit_buffer)
    names = ("t", "prim", *(n for n, _ in payload))
    dtypes = (jnp.float32, jnp.int32, *(dt for _, dt in payload))
    frag = tuple(f"frag_{n}" for n in names)
    pend = tuple(f"pend_{n}" for n in names)
    bufs = tuple(f"buf_{n}" for n in names)
    # The exact rule's cut-off is the k-th distance: its list stays current in the step.
    list_in_step = nbuf == 0 or cutoff == "exact"

    def empty(dtypes, first, prim, shape):
        fills = (first, prim) + (0,) * (len(dtypes) - 2)
        return tuple(jnp.full(shape, v, dt) for v, dt in zip(fills, dtypes))

    def list_insert(s, hit, entry):
        # A hit into a full list drops one fragment: itself (if farthest) or the k-th one.
        full = s["frag_prim"][k - 1] >= 0
        lists = insert_sorted(tuple(s[f] for f in frag), entry, hit)
        return {**dict(zip(frag, lists)), "overflow": s["overflow"] + (hit & full).astype(jnp.int32)}

    def at_insert(at_state, hit, entry):
        at_new = atmod.at_insert(at_state, entry[0], tau(*entry[1:]))
        return jax.tree_util.tree_map(lambda a, b: jnp.where(hit, a, b), at_new, at_state)

    def insert_buffered(s, hit, *entry):
        """One buffered hit into AT (and the list, if it is not kept current in the step)."""
        out = {f: s[f] for f in (*frag, "overflow")}
        if not list_in_step:
            out = list_insert(s, hit, entry)
        return {**out, "at": at_insert(s["at"], hit, entry)}

    def init():
        s = {**dict(zip(frag, empty(dtypes, FAR, -1, (k,)))),
             "at": atmod.at_init(at_nodes), "overflow": jnp.int32(0), "tcut": jnp.float32(FAR),
             "pend_hit": jnp.bool_(False), **dict(zip(pend, empty(dtypes, FAR, 0, ())))}
        if nbuf:
            s.update(zip(bufs, empty(dtypes, FAR, 0, (nbuf,))), buf_n=jnp.int32(0))
        return s

    def start(s):
        hit = s["pend_hit"]
        entry = tuple(s[f] for f in pend)
        t, p = entry[0], entry[1]
        s = dict(s)
        if list_in_step:
            s.update(list_insert(s, hit, entry))
        if nbuf == 0:
            s["at"] = at_insert(s["at"], hit, entry)
        else:  # the pool flushes a full buffer before the next step (HitBuffer.due)
            held, s["buf_n"] = hitbuffer.put(tuple(s[f] for f in bufs), s["buf_n"], hit, entry)
            s.update(zip(bufs, held))
        # ``tcut`` (carried): the paper rule's distance, or for the exact rule the opaque cut
        # alone; the exact rule's k-th distance ``kcut`` is read from the list each step.
        tcut = s["tcut"]
        if cutoff == "paper":
            tcut = jnp.where(hit, jnp.minimum(tcut, factor * t), tcut)
        if opaque is not None:
            tcut = jnp.where(hit & opaque(p), jnp.minimum(tcut, t), tcut)
        s["tcut"] = tcut
        if cutoff == "exact":
            full = s["frag_prim"][k - 1] >= 0
            kcut = jnp.where(full, s["frag_t"][k - 1], FAR)

        def rule(probe, i):
            if cutoff == "paper":
                return probe.box(i, tcut)[0], jnp.bool_(False)
            entered, t_enter = probe.box(i, FAR)
            box = entered & (t_enter <= jnp.minimum(kcut, tcut))
            # Only what the k-th distance culls counts: behind an opaque hit nothing is visible.
            return box, entered & ~box & full & (t_enter <= tcut)

        return s, rule

    def put(s, hit, t, p, extra):
        return {**s, "pend_hit": hit, **dict(zip(pend, (t, p, *extra)))}, None

    def emit(s):
        return {f: s[f] for f in (*frag, "at", "overflow")}

    buffer = None
    if nbuf:
        buffer = hitbuffer.HitBuffer(state_fields=(*frag, "overflow", "at"), buf_fields=bufs,
                                     insert=insert_buffered)
    return Sink(init, start, put, emit, pending=lambda s: s["pend_hit"], culls=True,
                buffer=buffer)


def transmittance(*, tau, threshold):
    """``Sink`` multiplying ``tau(prim)`` over the hits; stops the lane below ``threshold``.
    emit: ``trans``."""

    def start(s):
        return s, lambda probe, i: (probe.box(i, probe.tmax)[0], None)

    def put(s, hit, t, p, extra):
        trans = jnp.where(hit, s["trans"] * tau(p), s["trans"])
        return {"trans": trans}, trans < threshold

    return Sink(lambda: {"trans": jnp.float32(1.0)}, start, put, lambda s: {"trans": s["trans"]})
