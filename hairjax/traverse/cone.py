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
* sink: ``sinks.k_closest`` with the coverage carried per fragment (``Closest.frag_f``), the
  paper or exact cut-off, and the hit buffer, as for rays.

The lane keeps no shading points: the pass recomputes them for the k kept fragments after the
walk (``fragment_points``), k coverage evaluations per cone instead of carrying and shifting a
[k, q, 3] array on every step. A step makes up to ``NODES_PER_STEP`` node tests before its one
coverage evaluation: only ~5-10% of the nodes a cone visits are leaves it tests, and a coverage
costs several box tests. 8 was the fastest of 4-16 on the cone 2x2 trace pass at 256x256 over
the default groom and straight.hair (12-16 won on the groom and lost more on straight.hair).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hairjax.fragments import sparse
from hairjax.geometry.aabb import safe_inv3
from hairjax.geometry.cone import Cone, cone_aabb, cone_obb
from hairjax.geometry.coverage import cone_coverage_analytic, cone_coverage_rays5
from hairjax.traverse import sinks
from hairjax.traverse.closest import HIT_BUFFER
from hairjax.traverse.prims import leaf_obb
from hairjax.traverse.walk import FAR, Probe, Query, walk_kernel

END0, END1 = 1, 2  # bits of the strand-end flags: p0 / p1 is a strand end
# Node tests per step (module docstring); any value >= 1 gives the same result.
NODES_PER_STEP = 8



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


def cone_query(tree, prims, origins, axes, tan_half, *, coverage, coverage_rule, q, points):
    """``walk.Query`` of the cones ``origins, axes`` [C, 3], ``tan_half`` [C]: the node test is
    ``node_cone_hit``, the leaf test the fragment's coverage (payload: its coverage f)."""
    ends = strand_ends(prims) if coverage == "analytic" else None

    def start(i):
        return origins[i], axes[i], jnp.asarray(tan_half[i], jnp.float32)

    def bind(cone):
        o = (cone[0][0], cone[0][1], cone[0][2])
        d = (cone[1][0], cone[1][1], cone[1][2])
        tan_a = cone[2]
        inv = safe_inv3(d)

        def leaf(found, p):
            ch = prim_coverage(prims, ends, p, o, d, tan_a, coverage=coverage,
                               coverage_rule=coverage_rule, q=q, points=points)
            return (found, ch.hit & found, jnp.asarray(ch.depth, jnp.float32),
                    (jnp.asarray(ch.coverage, jnp.float32),))

        return Probe(lambda i, tmax: node_cone_hit(tree, i, o, d, inv, tan_a, tmax), leaf, FAR)

    return Query(start, bind)


def cone_kernel(tree, prims, origins, axes, tan_half, *, k=8, at_nodes=8, cutoff="paper",
                factor=1.13, coverage="rays5", coverage_rule=True, q=4,
                nodes_per_step=NODES_PER_STEP, hit_buffer=HIT_BUFFER, points="spiral"):
    """Kernel (``pool.Kernel``) for the cones ``origins, axes`` [C, 3], ``tan_half`` [C].

    ``nodes_per_step`` (static): node tests per step before the step's one coverage evaluation;
    any value gives the same result, as does ``hit_buffer`` (fragments buffered per lane before
    AT, ``sinks.k_closest``; 0 = none). emit: ``sinks.Closest``: ``frag_t`` [k] (FAR = empty),
    ``frag_prim`` [k] (-1), ``frag_f`` [k] (0), ``at``, ``overflow`` (fragments that did not fit
    the list: each insert into a full list drops one), ``tests`` [2] (node box tests, primitive
    coverage tests), ``culled_full`` (exact cut-off: nodes entered beyond the k-th depth of a
    full list, culled unseen).
    """
    _check(cutoff, coverage, q, points)
    if nodes_per_step < 1:
        raise ValueError(f"nodes_per_step must be >= 1, got {nodes_per_step}")
    sink = sinks.k_closest(k=k, at_nodes=at_nodes, cutoff=cutoff, factor=factor,
                           hit_buffer=hit_buffer, coverage=True,
                           tau=lambda p, f: (1.0 - f) + f * prims.tau(p))
    query = cone_query(tree, prims, origins, axes, tan_half, coverage=coverage,
                       coverage_rule=coverage_rule, q=q, points=points)
    return walk_kernel(tree, query, sink, nodes_per_step)


def fragment_points(prims, origins, axes, tan_half, frag_t, frag_prim, *, coverage,
                    coverage_rule, q, points="spiral"):
    """Shading points of the kept fragments: (points [C, k, q, 3], ok [C, k, q]).

    Recomputes each kept fragment's ``ConeHit`` (the same function the walk ran; only for the
    kept ones, ``fragments.sparse.map_where``) and takes its valid slots. Empty slots, and invalid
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

