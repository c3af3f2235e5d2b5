"""Light transmittance from adaptive volumetric shadow maps (``render.shadows = "avsm"``).

Beyond the paper (its conclusion proposes adaptive volumetric shadow maps, Salvi et al. 2010):
a shadow ray per stored shading point and light costs a BVH walk per sample, yet light and hair
are the same for every sample. Here each directional light gets, once per render, a light-space
grid of R x R texels; each texel's ray is walked through the BVH once and keeps a compressed
transmittance curve of N nodes, built with the adaptive-transparency insertion of
``hairjax.fragments.at`` (the same compression the fragment lists use). Shading points look the
curve up at their light-space depth. The cost is per texel, not per sample.

The texel's curve. A texel stands for its square footprint (du x dv, across the light); its
walk enters every node whose AABB, grown by the footprint's half-diagonal, meets the texel's
centre ray (a conservative beam test: every segment the square's beam can touch is visited).
Each segment the walk reaches is projected on the light plane, where the hair's shadow is a
strip of width 2 r, and the strip is clipped to the texel's square (``segment_fragment``); the
part inside gives its coverage of the texel c = (strip area inside) / (du dv), capped at 1, and
the segment enters the curve as one fragment at the light-space depth of the clipped piece's middle
with transmittance 1 - c (1 - tau): the average over the square of what a shadow ray through it
would see (a hair covering the fraction c darkens that part only). Hairs in one texel multiply
(unrelated positions across the square). A texel as wide as a hair (c -> 1) is a shadow ray.

The lookup. Bilinear across the four texel centres around the point's (u, v); in depth, each
texel's curve is the AT step function (``at_visibility``: the nodes strictly in front of the
depth). Self-shadowing: a point lies on its own segment, which sits in the curve at (nearly) the
point's depth; shadow rays exclude it (``anyhit``'s skip_prim), and so does the lookup: it
re-clips the point's own segment to each of the four texels and, where the segment has a
fragment there, looks that texel up just in front of it (min(point depth, own depth - eps)), so
neither the own hair nor anything behind it counts. Node depths are fragment depths (AT deletes
nodes, never moves a depth), so the own node is excluded whenever it survived compression.

Compression: with more fragments than N nodes, AT merges the step that changes the area under
the curve least; the total transmittance (the light reaching anything behind the hair) stays
exact. Point lights are not supported (the grid is orthographic; config.py rejects them).

Shapes: E segments, NL lights, R = ``render.avsm_resolution`` texels per axis, N =
``render.avsm_nodes`` curve nodes.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp

from hairjax.fragments import at as atmod
from hairjax.geometry.aabb import ray_aabb, safe_inv3
from hairjax.render.volume_shadows import _basis
from hairjax.traverse.closest import FAR
from hairjax.traverse.pool import run_pool
from hairjax.traverse.walk import walk_to_leaf

NODES_PER_STEP = 4  # node visits per walk step, stopping at the first leaf (as anyhit's)
DEPTH_EPS = 1e-5  # x the light-space depth extent: "just in front of" the own fragment
# Texel walks differ in length: a small pool refills often (a 64 x 64 map built 2.6x slower
# with 4096 lanes than with 512)
LANES = 512


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["axes", "origin", "cell", "depth", "trans", "visits"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ShadowMaps:
    """One texel grid per light, all of one shape (one function maps over the lights)."""

    axes: jax.Array  # [NL, 3, 3] float32 rows u, v, w (w = the light's travel direction)
    origin: jax.Array  # [NL, 3] (u, v) of the grid's corner, w of the front plane
    cell: jax.Array  # [NL, 3] (du, dv) texel size, and the depth extent along w
    depth: jax.Array  # [NL, R, R, N] float32 node depths from the front plane, +inf unused
    trans: jax.Array  # [NL, R, R, N] float32 transmittance behind each node
    visits: jax.Array  # [2] int32 node visits and segments reached by all texel walks

    @property
    def resolution(self) -> int:
        return int(self.depth.shape[1])

    def nbytes(self) -> int:
        return int(sum(a.size * a.dtype.itemsize for a in jax.tree_util.tree_leaves(self)))


def _frame(prims, travel, r):
    """(axes [3, 3], origin [3], cell [3]) of one light's grid: R x R texels over the segments'
    light-space bounds padded by the largest radius; the front plane in front of all hair."""
    axes = _basis(travel)
    ends = jnp.concatenate([prims.p0, prims.p1]) @ axes.T  # [2E, 3]
    pad = jnp.max(prims.radius)
    lo = jnp.min(ends, axis=0) - 2.0 * pad
    hi = jnp.max(ends, axis=0) + 2.0 * pad
    ext = jnp.maximum(hi - lo, 1e-6 * (1.0 + jnp.max(jnp.abs(ends))))  # flat scenes
    return axes, lo, ext / jnp.asarray([r, r, 1.0], jnp.float32)


def _project(p, axes, origin):
    """Light-space (u, v, w) of a point given as a 3-tuple, relative to the grid's corner."""
    return tuple(p[0] * axes[i, 0] + p[1] * axes[i, 1] + p[2] * axes[i, 2] - origin[i]
                 for i in range(3))


QUAD = 4  # midpoint-rule points along a segment's clipped piece (module docstring)


def _overlap(c, h, half):
    """Length of [c - h, c + h] inside [-half, half]."""
    return jnp.maximum(jnp.minimum(c + h, half) - jnp.maximum(c - h, -half), 0.0)


def segment_fragment(prims, seg, axes, origin, cell, iu, iv):
    """(covered, depth, transmittance) of segment ``seg`` in texel (iu, iv): whether its strip
    (the hair's shadow on the light plane) covers part of the texel's square, the light-space
    depth of the covered piece (from the front plane, weighted by coverage) and the texel's
    average transmittance through it.

    The strip's area inside the square, along the projected centre line's major axis k (the
    other is m): the centre line is clipped to the square's extent along k, and at QUAD points
    of that piece the strip's cross-section along m, [m(t) - h, m(t) + h] with h = r L / |p_k|
    (the strip's half-width measured along m), is clipped to the square's extent along m. The
    cap term of the projected area (a hair along the light) is spread the same way."""
    p0 = tuple(prims.p0[seg, i] for i in range(3))
    p1 = tuple(prims.p1[seg, i] for i in range(3))
    g0, g1 = _project(p0, axes, origin), _project(p1, axes, origin)
    cu = (iu.astype(jnp.float32) + 0.5) * cell[0]
    cv = (iv.astype(jnp.float32) + 0.5) * cell[1]
    a = (g0[0] - cu, g0[1] - cv)  # the segment's ends, projected, from the texel centre
    p = (g1[0] - g0[0], g1[1] - g0[1])
    dw = g1[2] - g0[2]
    lp = jnp.sqrt(p[0] * p[0] + p[1] * p[1])  # projected length = |d x w|
    along_u = jnp.abs(p[0]) >= jnp.abs(p[1])
    ak, pk, half_k = (jnp.where(along_u, x, y) for x, y in ((a[0], a[1]), (p[0], p[1]),
                                                            (0.5 * cell[0], 0.5 * cell[1])))
    am, pm, half_m = (jnp.where(along_u, y, x) for x, y in ((a[0], a[1]), (p[0], p[1]),
                                                            (0.5 * cell[0], 0.5 * cell[1])))
    flat = jnp.abs(pk) <= 1e-12 * (1.0 + jnp.abs(ak))  # a hair along the light: a disc
    q = jnp.where(flat, 1.0, pk)
    ta, tb = (-half_k - ak) / q, (half_k - ak) / q
    t0 = jnp.where(flat, jnp.where(jnp.abs(ak) <= half_k, 0.0, 2.0),
                   jnp.maximum(jnp.minimum(ta, tb), 0.0))
    t1 = jnp.where(flat, 1.0, jnp.minimum(jnp.maximum(ta, tb), 1.0))
    span = jnp.maximum(t1 - t0, 0.0)
    r = prims.radius[seg]
    h = r * jnp.where(flat, 1.0, lp / jnp.where(flat, 1.0, jnp.abs(pk)))
    ov, ovt = jnp.float32(0.0), jnp.float32(0.0)
    for j in range(QUAD):  # midpoints of QUAD equal pieces of [t0, t1]
        t = t0 + (j + 0.5) / QUAD * span
        o = _overlap(am + t * pm, h, half_m)
        ov, ovt = ov + o, ovt + o * t
    inside = ov / (QUAD * 2.0 * h)  # mean fraction of the strip's width inside, in [0, 1]
    length2 = lp * lp + dw * dw
    length = jnp.sqrt(length2)
    cos = jnp.abs(dw) / jnp.where(length > 0, length, 1.0)
    area = jnp.where(length > 0, 2.0 * r * lp + jnp.pi * r * r * cos, 0.0)
    c = jnp.minimum(span * inside * area / (cell[0] * cell[1]), 1.0)
    covered = (span > 0) & (c > 0)
    t_mid = ovt / jnp.where(ov > 0, ov, 1.0)
    depth = g0[2] + t_mid * dw
    return covered, depth, 1.0 - c * (1.0 - prims.tau(seg))


def texel_kernel(tree, prims, axes, origin, cell, r, nodes):
    """Lane-pool kernel (init, step, done, emit) of texel walks for one light: item i is
    texel (i // R, i % R); emits its AT curve and counts."""
    num_nodes = tree.num_nodes
    w = (axes[2, 0], axes[2, 1], axes[2, 2])
    inv = safe_inv3(w)
    grow = 0.5 * jnp.sqrt(cell[0] * cell[0] + cell[1] * cell[1])  # footprint half-diagonal

    def origin_of(iu, iv):
        u = origin[0] + (iu.astype(jnp.float32) + 0.5) * cell[0]
        v = origin[1] + (iv.astype(jnp.float32) + 0.5) * cell[1]
        return tuple(u * axes[0, k] + v * axes[1, k] + origin[2] * axes[2, k] for k in range(3))

    def init(item):
        live = item >= 0
        i = jnp.maximum(item, 0)
        return {"node": jnp.where(live, 0, num_nodes).astype(jnp.int32),
                "iu": (i // r).astype(jnp.int32), "iv": (i % r).astype(jnp.int32),
                "at": atmod.at_init(nodes), "tests": jnp.zeros((2,), jnp.int32)}

    def step(lane):
        o = origin_of(lane["iu"], lane["iv"])

        def box_test(i):
            lo, hi = tree.lo[i], tree.hi[i]
            hit, _ = ray_aabb(o, inv, tuple(lo[k] - grow for k in range(3)),
                              tuple(hi[k] + grow for k in range(3)), 0.0, FAR)
            return hit, jnp.bool_(False)

        node, found, seg, visits, _ = walk_to_leaf(tree, lane["node"], NODES_PER_STEP, box_test,
                                                   jnp.int32(0))
        covered, depth, tr = segment_fragment(prims, seg, axes, origin, cell, lane["iu"],
                                              lane["iv"])
        add = found & covered
        # NaN leaves the AT state unchanged (at_insert): one insert per step, taken or not
        at = atmod.at_insert(lane["at"], depth, jnp.where(add, tr, jnp.nan))
        tests = lane["tests"] + jnp.stack([visits, found.astype(jnp.int32)])
        return {**lane, "node": node, "at": at, "tests": tests}

    def done(lane):
        return lane["node"] >= num_nodes

    def emit(lane):
        return {"depth": lane["at"].depth, "trans": lane["at"].trans, "tests": lane["tests"]}

    return init, step, done, emit


@functools.partial(jax.jit, static_argnames=("r", "nodes", "lanes"))
def build_maps(tree, prims, lights, *, r: int, nodes: int, lanes: int = LANES) -> ShadowMaps:
    """The shadow maps of all lights (``lights.vec`` = travel directions; directional only)."""
    axes, origin, cell = jax.vmap(lambda v: _frame(prims, v, r))(lights.vec)

    def one(frame):
        kern = texel_kernel(tree, prims, *frame, r, nodes)
        res, _ = run_pool(kern, r * r, r * r, lanes=lanes)
        return res

    res = jax.lax.map(one, (axes, origin, cell))  # lights one after another
    shape = (lights.count, r, r, nodes)
    return ShadowMaps(axes=axes, origin=origin, cell=cell, depth=res["depth"].reshape(shape),
                      trans=res["trans"].reshape(shape),
                      visits=jnp.sum(res["tests"], axis=(0, 1)))


def curve_at(depth, trans, z):
    """Transmittance of one texel's curve (``depth``, ``trans`` [N]) strictly in front of z."""
    return atmod.at_visibility(atmod.ATState(depth, trans, jnp.int32(0)), z)


def bilinear(gu, gv, r):
    """Texel (iu, iv) below a point at texel coordinates (gu, gv) (centres at integers) and the
    fractions (fu, fv) in [0, 1]; points beyond the outer centres take the edge texels."""
    iu = jnp.clip(jnp.floor(gu), 0, r - 2).astype(jnp.int32)
    iv = jnp.clip(jnp.floor(gv), 0, r - 2).astype(jnp.int32)
    return iu, iv, jnp.clip(gu - iu, 0.0, 1.0), jnp.clip(gv - iv, 0.0, 1.0)


def _lookup_one(prims, axes, origin, cell, depth, trans, p, prim):
    """Transmittance toward one light at point p (a 3-tuple) on segment ``prim``, the own
    segment excluded (module docstring)."""
    r = depth.shape[0]
    g = _project(p, axes, origin)
    iu, iv, fu, fv = bilinear(g[0] / cell[0] - 0.5, g[1] / cell[1] - 0.5, r)
    eps = DEPTH_EPS * cell[2]
    total = jnp.float32(0.0)
    for a in (0, 1):
        for b in (0, 1):
            ju, jv = iu + a, iv + b
            own, own_depth, _ = segment_fragment(prims, prim, axes, origin, cell, ju, jv)
            z = jnp.where(own, jnp.minimum(g[2], own_depth - eps), g[2])
            wgt = (fu if a else 1.0 - fu) * (fv if b else 1.0 - fv)
            total += wgt * curve_at(depth[ju, jv], trans[ju, jv], z)
    return total


def avsm_transmittance_pass(maps: ShadowMaps, prims, points, point_prim, point_ok):
    """Transmittance [S, K, Q, NL] for shading points [S, K, Q, 3] (``point_prim`` [S, K] their
    segments, ``point_ok`` [S, K, Q] real points; the others get 0 as in the ray pass), and the
    counts [3] (zeros: no shadow rays)."""
    s, k, q, _ = points.shape
    flat = points.reshape(-1, 3)
    xyz = (flat[:, 0], flat[:, 1], flat[:, 2])
    prim = jnp.broadcast_to(point_prim[:, :, None], (s, k, q)).reshape(-1)

    def per_light(grid):
        axes, origin, cell, depth, trans = grid
        return jax.vmap(lambda x, y, z, e: _lookup_one(prims, axes, origin, cell, depth, trans,
                                                       (x, y, z), e))(*xyz, prim)

    # the lights one after another, each lookup vmapped over the points (volume_shadows' reason)
    tr = jax.lax.map(per_light, (maps.axes, maps.origin, maps.cell, maps.depth, maps.trans))
    tr = jnp.where(point_ok.reshape(1, -1), tr, 0.0)
    return tr.T.reshape(s, k, q, -1), jnp.zeros((3,), jnp.int32)


_BUILDS: dict = {}
_MAX_BUILDS = 4


def prepare_maps(tree, prims, lights, r: int, nodes: int):
    """(ShadowMaps, {"compile": s, "build": s}): the maps of one render, the compile (first use
    of these shapes only) timed apart from the build itself."""
    t0 = time.perf_counter()
    sig = jax.tree_util.tree_map(lambda a: (a.shape, str(a.dtype)), (tree, prims, lights))
    key = (r, nodes, jax.tree_util.tree_structure((tree, prims, lights)), str(sig))
    exe = _BUILDS.get(key)
    if exe is None:
        exe = build_maps.lower(tree, prims, lights, r=r, nodes=nodes).compile()
        if len(_BUILDS) >= _MAX_BUILDS:
            _BUILDS.pop(next(iter(_BUILDS)))
        _BUILDS[key] = exe
    t1 = time.perf_counter()
    maps = jax.block_until_ready(exe(tree, prims, lights))
    return maps, {"compile": t1 - t0, "build": time.perf_counter() - t1}
