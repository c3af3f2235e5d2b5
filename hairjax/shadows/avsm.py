"""Light transmittance from adaptive volumetric shadow maps (``render.shadows = "avsm"``).

Beyond the paper (its conclusion proposes adaptive volumetric shadow maps, Salvi et al. 2010):
a shadow ray per stored shading point and light costs a BVH walk per sample, yet light and hair
are the same for every sample. Here each directional light gets, once per render, a light-space
grid of R x R texels, each keeping a compressed transmittance curve of N nodes built with the
adaptive-transparency insertion of ``hairjax.fragments.at`` (the same compression the fragment
lists use); shading points look the curve up at their light-space depth. This module holds the
maps, a segment's fragment in a texel and the lookup; ``avsm_build`` builds the maps.

The texel's curve. A texel stands for its square footprint (du x dv, across the light). Each
segment is projected on the light plane, where the hair's shadow is a strip of width 2 r, and
the strip is clipped to the texel's square (``segment_fragment``); the part inside gives its
coverage of the texel c = (strip area inside) / (du dv), capped at 1, and the segment enters the
curve as one fragment at the light-space depth of the clipped piece's middle with transmittance
1 - c (1 - tau): the average over the square of what a shadow ray through it would see (a hair
covering the fraction c darkens that part only). Hairs in one texel multiply (unrelated
positions across the square). A texel as wide as a hair (c -> 1) is a shadow ray.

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

import jax
import jax.numpy as jnp

from hairjax.fragments import at as atmod
from hairjax.shadows.frame import LightFrame, to_light
from hairjax.shadows.source import TransmitOptions, looked_up, tree_nbytes

DEPTH_EPS = 1e-5  # x the light-space depth extent: "just in front of" the own fragment


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["frame", "depth", "trans", "counts"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ShadowMaps:
    """One texel grid per light, all of one shape (one function maps over the lights)."""

    frame: LightFrame  # the light grid's frames (``grid.grid_frames``)
    depth: jax.Array  # [NL, R, R, N] float32 node depths from the front plane, +inf unused
    trans: jax.Array  # [NL, R, R, N] float32 transmittance behind each node
    counts: jax.Array  # [2] int32 candidate texels and fragments, summed over the lights

    @property
    def resolution(self) -> int:
        return int(self.depth.shape[1])

    def nbytes(self) -> int:
        return tree_nbytes(self)

    def transmit(self, prims, lights, points, point_prim, point_sel, opts: TransmitOptions):
        """The maps' lookup at the selected points (``source``); no rays, zero counts."""
        del lights, opts  # the light frames are in the maps
        return looked_up(avsm_transmittance(self, prims, points, point_prim, point_sel))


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
    g0, g1 = to_light(p0, axes, origin), to_light(p1, axes, origin)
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
    g = to_light(p, axes, origin)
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


LOOKUP_CHUNK = 8192  # points per lookup chunk: only the chunks holding selected points run


def avsm_transmittance(maps: ShadowMaps, prims, points, point_prim, point_sel):
    """Transmittance [P, NL] for shading points [P, 3] on segments ``point_prim`` [P]; only the
    ``point_sel`` [P] points are looked up, the others get 0, as in the ray pass.

    The selected points are gathered to the front and looked up LOOKUP_CHUNK at a time, in a
    loop that stops after the last one: most of a tile's point slots are empty (short fragment
    lists, hidden fragments), and a lookup over all of them cost ~10x the selected ones'."""
    n, nl = points.shape[0], maps.depth.shape[0]
    num = jnp.sum(point_sel.astype(jnp.int32))
    chunk = min(LOOKUP_CHUNK, n)
    padded = -(-n // chunk) * chunk
    idx = jnp.nonzero(point_sel, size=padded, fill_value=0)[0].astype(jnp.int32)

    def one(i):  # [NL] for point i
        p = (points[i, 0], points[i, 1], points[i, 2])
        return jnp.stack([_lookup_one(prims, *maps.frame.light(li),
                                      maps.depth[li], maps.trans[li], p, point_prim[i])
                          for li in range(nl)])

    def body(c, out):
        ids = jax.lax.dynamic_slice(idx, (c * chunk,), (chunk,))
        return jax.lax.dynamic_update_slice(out, jax.vmap(one)(ids), (c * chunk, 0))

    out = jax.lax.fori_loop(0, (num + chunk - 1) // chunk, body,
                            jnp.zeros((padded, nl), jnp.float32))
    dst = jnp.where(jnp.arange(padded) < num, idx, n)  # rows past the selected: dropped
    return jnp.zeros((n, nl), jnp.float32).at[dst].set(out, mode="drop")
