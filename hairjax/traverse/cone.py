"""Closest-k traversal of one cone (paper Algorithm 1): fragments with coverage, fed to AT.

The walk is ``closest_kernel``'s (threaded layout, stackless), with the ray's box test replaced
by the conservative cone tests of ``hairjax.geometry.cone`` and the ray/cylinder test by a
coverage estimate of the segment inside the cone (``hairjax.geometry.coverage``):

* node test (``node_cone_hit``): ``cone_aabb`` on the node's AABB, ``cone_obb`` on a hybrid OBB
  leaf. Both are conservative: no box holding a point of the cone is reported missed, and the
  returned ``t_enter`` is a lower bound of the axial depth of every cone point in the box. A
  fragment's depth is the axial depth of one of its shading points, a point of the cylinder (so
  of the leaf's box) on a ray inside the cone, hence >= t_enter; culling a node whose t_enter
  exceeds the cut-off therefore never loses a fragment nearer than the cut-off. One exception
  in principle: an analytic fragment that no spiral ray and not the axis ray hits takes the
  cylinder point nearest the axis, and the orthographic area may count a sliver the true
  (perspective) cone just misses; such a fragment could be culled. tests/test_cone.py compares
  the walk with brute force over all segments and finds no loss.
* leaf: ``cone_coverage_rays5`` (``coverage_rule`` = the paper's rule) or
  ``cone_coverage_analytic`` (strand-end flags from ``strand_ends``). A hit is a fragment
  (depth, prim, coverage f); every fragment feeds AT with tau = (1 - f) + f * transparency, and
  the k nearest by depth are kept.
* cut-off (as ``closest_kernel``): "paper": tcut = min(tcut, factor * depth) after each fragment;
  "exact": tcut = the k-th depth once k fragments are held (the kept list is then exact).

The lane keeps no shading points: the pass recomputes them for the k kept fragments after the
walk (``fragment_points``), k coverage evaluations per cone instead of carrying and shifting a
[k, q, 3] array on every step. The insert is software-pipelined as in ``closest_kernel``, and
fragments wait in a per-lane buffer before they enter AT (and, for the paper rule, the list),
as there (``hit_buffer``; 0 = insert in the step): bit-identical results.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hairjax.geometry.aabb import safe_inv3
from hairjax.geometry.cone import Cone, cone_aabb, cone_obb
from hairjax.geometry.coverage import cone_coverage_analytic, cone_coverage_rays5
from hairjax.render import at as atmod
from hairjax.render import sparse
from hairjax.traverse import hitbuffer
from hairjax.traverse.closest import FAR, HIT_BUFFER
from hairjax.traverse.pool import Kernel
from hairjax.traverse.prims import leaf_obb, walk_to_leaf

END0, END1 = 1, 2  # bits of the strand-end flags: p0 / p1 is a strand end
# Node tests per step (``cone_kernel``); any value >= 1 gives the same result. Measured (session
# 10, ad hoc /tmp/s10/conev.py: the cone 2x2 trace pass at 256x256 on 2 host devices, medians of
# 5 alternating runs, bit-identical): 4 -> 8 took the default groom 1.14 -> 0.96 s and
# 0.86 -> 0.82 s, the opaque groom 0.95 -> 0.88 s, straight.hair 5.46 -> 5.15 s, opaque
# straight.hair 5.30 -> 5.10 s and 4.25 -> 4.08 s. 12 and 16 were faster on the groom, slower
# on straight.hair (0.82 / 0.78 s; 4.52 / 4.72 s against 4.08 s at 8).
NODES_PER_STEP = 8


RESULTS = ("frag_t", "frag_prim", "frag_f", "at", "tests", "overflow", "culled_full")  # emit's


class ConeLane(NamedTuple):
    node: jax.Array  # int32 next node to visit; N = finished
    o: jax.Array  # [3] apex
    d: jax.Array  # [3] unit axis
    tan_a: jax.Array  # float32 tan(half-angle)
    tcut: jax.Array  # float32 culling depth
    frag_t: jax.Array  # [k] float32 ascending fragment depths (FAR = empty)
    frag_prim: jax.Array  # [k] int32 segment of each fragment (-1 = empty)
    frag_f: jax.Array  # [k] float32 coverage of each fragment (0 = empty)
    at: tuple  # adaptive transparency state
    tests: jax.Array  # [2] int32 (node box tests, primitive coverage tests)
    overflow: jax.Array  # int32 fragments that did not fit the k-list (kept only in AT)
    culled_full: jax.Array  # int32 nodes entered beyond the k-th of a full list (exact rule)
    pend_hit: jax.Array  # bool: the previous step found a fragment not yet inserted
    pend_t: jax.Array  # float32 its depth
    pend_prim: jax.Array  # int32 its segment
    pend_f: jax.Array  # float32 its coverage
    buf_t: jax.Array  # [B] float32 fragments found but not yet in AT (closest.py: hit buffer)
    buf_prim: jax.Array  # [B] int32 their segments
    buf_f: jax.Array  # [B] float32 their coverages
    buf_n: jax.Array  # int32 fragments in the buffer, in found order


def strand_ends(prims):
    """[E] int8 strand-end flags (bit END0: p0 is a strand end, bit END1: p1 is).

    ``prims.ends`` when the Prims carry them (``Prims.from_segments(seg, with_ends=True)``, from
    ``Segments.strand``); otherwise derived from segment adjacency: consecutive segments of a
    strand are stored consecutively and share their joint point bit for bit (both endpoints are
    the same hair point), so segment e starts a strand unless p1[e-1] == p0[e], and ends one
    unless p0[e+1] == p1[e]. (Two strands whose tip and next root coincide exactly would be
    merged; a groom never has that.)
    """
    ends = getattr(prims, "ends", None)
    if ends is not None:
        return ends
    p0, p1 = prims.p0, prims.p1
    joined = jnp.all(p1[:-1] == p0[1:], axis=1)  # [E-1]: segment e-1 continues into e
    yes = jnp.ones((1,), bool)
    start = jnp.concatenate([yes, ~joined])
    end = jnp.concatenate([~joined, yes])
    return (start.astype(jnp.int8) * END0 + end.astype(jnp.int8) * END1).astype(jnp.int8)


def node_cone_hit(tree, i, o, d, inv, tan_a, tmax):
    """Cone test of node ``i``: its AABB, or its OBB for a hybrid OBB leaf; (hit, t_enter).

    Structure as ``prims.node_box_hit``: for a hybrid tree both tests run and one is selected.
    """
    lo, hi = tree.lo[i], tree.hi[i]
    hit, t_enter = cone_aabb(o, inv, d, tan_a, (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]),
                             0.0, tmax)
    if not tree.hybrid:
        return hit, t_enter
    frame, r, length, is_obb = leaf_obb(tree, i)  # stored or derived storage: the same box
    ohit, ot = cone_obb(frame, r, length, o, d, tan_a, 0.0, tmax)
    return jnp.where(is_obb, ohit, hit), jnp.where(is_obb, ot, t_enter)


def segment_of(prims, ends, prim):
    """``(p0, p1, r, end0, end1)`` of segment ``prim`` as the coverage functions take them
    (3-tuples, radius, strand-end bools); ``ends`` None (rays5 reads none): both False."""
    a, b = prims.p0[prim], prims.p1[prim]
    p0, p1, r = (a[0], a[1], a[2]), (b[0], b[1], b[2]), prims.radius[prim]
    if ends is None:
        return p0, p1, r, False, False
    e = ends[prim]
    return p0, p1, r, (e & END0) != 0, (e & END1) != 0


def prim_coverage(prims, ends, prim, o, d, tan_a, *, coverage, coverage_rule, q,
                  points="spiral"):
    """``ConeHit`` of the cone (apex o, axis d, tan_a) vs segment ``prim`` over [0, FAR]."""
    cone = Cone(o, d, tan_a, 0.0)
    p0, p1, r, end0, end1 = segment_of(prims, ends if coverage == "analytic" else None, prim)
    if coverage == "rays5":
        return cone_coverage_rays5(cone, p0, p1, r, 0.0, FAR, k=q, paper_rule=coverage_rule)
    return cone_coverage_analytic(cone, p0, p1, r, 0.0, FAR, k=q, end0=end0, end1=end1,
                                  points=points)


def insert_sorted3(ts, ids, fs, t, prim, f, ok):
    """Insert (t, prim, f) into the ascending k-list; the farthest falls off. No-op if not ok."""
    k = ts.shape[0]
    pos = jnp.sum((ts <= t).astype(jnp.int32))
    idx = jnp.arange(k)

    def put(xs, x):
        prev = jnp.concatenate([xs[:1], xs[:-1]])
        new = jnp.where(idx < pos, xs, jnp.where(idx == pos, x, prev))
        return jnp.where(ok, new, xs)

    return put(ts, t), put(ids, prim), put(fs, f)


def _check(cutoff, coverage, q, points="spiral"):
    if cutoff not in ("paper", "exact"):
        raise ValueError(f"cutoff must be 'paper' or 'exact', not {cutoff!r}")
    if coverage not in ("rays5", "analytic"):
        raise ValueError(f"coverage must be 'rays5' or 'analytic', not {coverage!r}")
    if points not in ("spiral", "chord") or (points == "chord" and coverage != "analytic"):
        raise ValueError(f"points must be 'spiral', or 'chord' with analytic coverage, not "
                         f"{points!r} with {coverage!r}")
    if q < 1:
        raise ValueError(f"shading points q must be >= 1, got {q}")


def cone_kernel(tree, prims, origins, axes, tan_half, *, k=8, at_nodes=8, cutoff="paper",
                factor=1.13, coverage="rays5", coverage_rule=True, q=4,
                nodes_per_step=NODES_PER_STEP, hit_buffer=HIT_BUFFER, points="spiral"):
    """Kernel (``pool.Kernel``) for the cones ``origins, axes`` [C, 3], ``tan_half`` [C].

    ``nodes_per_step`` (static): node tests per step before the step's one coverage evaluation
    (see ``step``); any value gives the same result, as does ``hit_buffer`` (fragments buffered
    per lane before AT, see ``closest_kernel``; 0 = none). emit: ``frag_t`` [k] (FAR = empty),
    ``frag_prim`` [k] (-1), ``frag_f`` [k] (0), ``at``, ``tests`` [2] (node box tests, primitive
    coverage tests), ``overflow`` (fragments that did not fit the list: each insert into a full
    list drops one), ``culled_full`` (exact cut-off: nodes entered beyond the k-th depth of a
    full list, culled unseen; see closest.py).
    """
    _check(cutoff, coverage, q, points)
    if nodes_per_step < 1:
        raise ValueError(f"nodes_per_step must be >= 1, got {nodes_per_step}")
    if hit_buffer < 0:
        raise ValueError(f"hit_buffer must be >= 0, got {hit_buffer}")
    num_nodes = tree.num_nodes
    ends = strand_ends(prims) if coverage == "analytic" else None
    nbuf = int(hit_buffer)
    list_in_step = nbuf == 0 or cutoff == "exact"  # the exact cut-off reads the k-th depth

    def list_insert(ft, fp, ff, overflow, hit, t, p, f):
        full = fp[k - 1] >= 0
        overflow = overflow + (hit & full).astype(jnp.int32)
        ft, fp, ff = insert_sorted3(ft, fp, ff, t, p, f, hit)
        return ft, fp, ff, overflow

    def at_insert(at_state, hit, t, p, f):
        tau = (1.0 - f) + f * prims.tau(p)
        at_new = atmod.at_insert(at_state, t, tau)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(hit, a, b), at_new, at_state)

    def insert_buffered(s, hit, t, p, f):
        """One buffered fragment into AT (and the list, if it is not kept current)."""
        ft, fp, ff, overflow = s["frag_t"], s["frag_prim"], s["frag_f"], s["overflow"]
        if not list_in_step:
            ft, fp, ff, overflow = list_insert(ft, fp, ff, overflow, hit, t, p, f)
        return {"frag_t": ft, "frag_prim": fp, "frag_f": ff, "overflow": overflow,
                "at": at_insert(s["at"], hit, t, p, f)}

    def init(item):
        live = item >= 0
        i = jnp.maximum(item, 0)
        return ConeLane(
            node=jnp.where(live, 0, num_nodes).astype(jnp.int32),
            o=origins[i],
            d=axes[i],
            tan_a=jnp.asarray(tan_half[i], jnp.float32),
            tcut=jnp.float32(FAR),
            frag_t=jnp.full((k,), FAR, jnp.float32),
            frag_prim=jnp.full((k,), -1, jnp.int32),
            frag_f=jnp.zeros((k,), jnp.float32),
            at=atmod.at_init(at_nodes),
            tests=jnp.zeros((2,), jnp.int32),
            overflow=jnp.int32(0),
            culled_full=jnp.int32(0),
            pend_hit=jnp.bool_(False),
            pend_t=jnp.float32(FAR),
            pend_prim=jnp.int32(0),
            pend_f=jnp.float32(0.0),
            buf_t=jnp.full((nbuf,), FAR, jnp.float32),
            buf_prim=jnp.zeros((nbuf,), jnp.int32),
            buf_f=jnp.zeros((nbuf,), jnp.float32),
            buf_n=jnp.int32(0),
        )

    def step(lane):
        # Pipelined as closest_kernel.step: insert the fragment found by the previous step,
        # then test this step's node (a fresh coverage result fed straight into the [k]-wide
        # list/AT updates gets fused into them by XLA:CPU, ~10x slower).
        hit, t, p, f = lane.pend_hit, lane.pend_t, lane.pend_prim, lane.pend_f
        ft, fp, ff, overflow = lane.frag_t, lane.frag_prim, lane.frag_f, lane.overflow
        if list_in_step:
            ft, fp, ff, overflow = list_insert(ft, fp, ff, overflow, hit, t, p, f)
        at_state, buf_n = lane.at, lane.buf_n
        buf_t, buf_prim, buf_f = lane.buf_t, lane.buf_prim, lane.buf_f
        if nbuf == 0:
            at_state = at_insert(at_state, hit, t, p, f)
        else:  # the pool flushes a full buffer before the next step (flush_due)
            (buf_t, buf_prim, buf_f), buf_n = hitbuffer.put((buf_t, buf_prim, buf_f), buf_n,
                                                            hit, (t, p, f))
        if cutoff == "paper":
            tcut = jnp.where(hit, jnp.minimum(lane.tcut, factor * t), lane.tcut)
        else:
            tcut = jnp.where(fp[k - 1] >= 0, ft[k - 1], lane.tcut)

        # Up to ``nodes_per_step`` node tests, stopping at the first leaf whose box is hit;
        # then one coverage evaluation (for that leaf, if any). Under vmap every lane pays for
        # the coverage on every step, and it costs several box tests (5-6 ray/cylinder tests,
        # and the area), while only ~5-10% of the nodes a cone visits are leaves it tests. tcut
        # changes only when a fragment is inserted, i.e. after a leaf, so the sequence of
        # (node, tcut) tests is the same as with one node per step: same fragments, same counts.
        o = (lane.o[0], lane.o[1], lane.o[2])
        d = (lane.d[0], lane.d[1], lane.d[2])
        inv = safe_inv3(d)
        full_now = fp[k - 1] >= 0

        def box_test(i):
            if cutoff == "paper":
                return node_cone_hit(tree, i, o, d, inv, lane.tan_a, tcut)[0], jnp.bool_(False)
            # as closest_kernel: count what the exact cut-off culls beyond a full list
            entered, t_enter = node_cone_hit(tree, i, o, d, inv, lane.tan_a, FAR)
            box = entered & (t_enter <= tcut)
            return box, entered & ~box & full_now

        node, found, p, box_tests, culled = walk_to_leaf(tree, lane.node, nodes_per_step,
                                                         box_test, lane.culled_full)
        ch = prim_coverage(prims, ends, p, o, d, lane.tan_a, coverage=coverage,
                           coverage_rule=coverage_rule, q=q, points=points)
        tests = lane.tests + jnp.stack([box_tests, found.astype(jnp.int32)])
        return ConeLane(
            node=node,
            o=lane.o,
            d=lane.d,
            tan_a=lane.tan_a,
            tcut=tcut,
            frag_t=ft,
            frag_prim=fp,
            frag_f=ff,
            at=at_state,
            tests=tests,
            overflow=overflow,
            culled_full=culled,
            pend_hit=ch.hit & found,
            pend_t=jnp.asarray(ch.depth, jnp.float32),
            pend_prim=p,
            pend_f=jnp.asarray(ch.coverage, jnp.float32),
            buf_t=buf_t,
            buf_prim=buf_prim,
            buf_f=buf_f,
            buf_n=buf_n,
        )

    def done(lane):
        return (lane.node >= num_nodes) & ~lane.pend_hit

    def emit(lane):
        return {f: getattr(lane, f) for f in RESULTS}

    if nbuf == 0:
        return Kernel(init, step, done, emit)
    return hitbuffer.buffered_kernel(
        init, step, done, emit,
        state_fields=("frag_t", "frag_prim", "frag_f", "overflow", "at"),
        buf_fields=("buf_t", "buf_prim", "buf_f"), insert=insert_buffered)


def fragment_points(prims, origins, axes, tan_half, frag_t, frag_prim, *, coverage,
                    coverage_rule, q, points="spiral"):
    """Shading points of the kept fragments: (points [C, k, q, 3], ok [C, k, q]).

    Recomputes each kept fragment's ``ConeHit`` (the same function the walk ran; only for the
    kept ones, ``render.sparse.map_where``) and takes its valid slots. Empty slots, and invalid
    points, get the apex (no huge numbers reach the shading maths) with ok False. Should a
    recomputation disagree with the walk at a rounding edge and give no valid point for a kept
    fragment, slot 0 is the axis point at the fragment's depth.
    """
    ends = strand_ends(prims) if coverage == "analytic" else None

    def one(o, d, tan_a, t, prim):
        oo, dd = (o[0], o[1], o[2]), (d[0], d[1], d[2])
        keep = prim >= 0
        ch = prim_coverage(prims, ends, jnp.maximum(prim, 0), oo, dd, tan_a, coverage=coverage,
                           coverage_rule=coverage_rule, q=q, points=points)
        ok = ch.valid & keep
        pts = jnp.stack([ch.px, ch.py, ch.pz], axis=-1)  # [q, 3]
        axis_pt = o + jnp.where(keep, t, 0.0) * d
        none = keep & ~jnp.any(ok)
        slot0 = jnp.arange(q) == 0
        ok = ok | (none & slot0)
        pts = jnp.where((none & slot0)[:, None], axis_pt[None, :], pts)
        pts = jnp.where(ok[:, None], pts, o[None, :])
        return pts, ok

    # Only the kept fragments are recomputed (``sparse.map_where``: 12% of the slots on the
    # default job's cone 2x2); an empty slot's points are the apex, not ok, as ``one`` gives.
    c, k = frag_prim.shape
    flat_t, flat_prim = frag_t.reshape(-1), frag_prim.reshape(-1)

    def kept(i):
        cone = i // k
        return jax.vmap(one)(origins[cone], axes[cone], tan_half[cone], flat_t[i], flat_prim[i])

    apex = jnp.broadcast_to(origins[:, None, None, :], (c, k, q, 3)).reshape(c * k, q, 3)
    pts, ok = sparse.map_where(flat_prim >= 0, kept, (apex, jnp.zeros((c * k, q), jnp.bool_)))
    return pts.reshape(c, k, q, 3), ok.reshape(c, k, q)

