"""Light transmittance from a volumetric shadow map (``render.shadows = "volume"``).

Beyond the paper (its conclusion proposes a shadow map to speed up shading): instead of one
shadow ray per stored shading point and light, each directional light gets a light-space grid
built once per render:

1. splat: M points along every segment each add their optical depth to the grid, bilinearly
   over (u, v) nodes (the plane across the light) and into one depth slice (w, along the light);
2. a cumulative sum along w turns the slices into the optical depth from the light to every
   slice boundary (a deep opacity map with exp(-depth) in place of a cumulative product of
   per-slice transmittances; the two are the same thing, the sum is cheaper and exact in
   float32 for the depths that matter, < ~20);
3. lookup: per shading point, trilinear interpolation of that depth (bilinear over the four
   (u, v) nodes, linear between the slice boundaries), minus the point's own segment's share,
   and transmittance = exp(-depth).

The estimator. A shadow ray multiplies by tau (the segment's transparency) per hair it crosses.
The map stands for the *average* of that over the point's neighbourhood of about a cell: for a
hair covering a fraction c of a cell's cross-section, the average transmittance through the
cell is 1 - c (1 - tau), hence optical depth sigma = -log(1 - c (1 - tau)); for many hairs at
unrelated positions the averages multiply, hence the sum of sigmas. Each splat point stands for
1/M of its segment, c = its projected area / cell area (the capped cylinder's, / M).
For small pieces sigma ~ c (1 - tau) (the opacity, not -log tau: a discrete hair darkens the
covered part only), and a piece that covers a whole cell gets the exact -log tau. The product
assumes hairs at unrelated positions (a Poisson crossing count; the tests' random slab agrees
with the shadow rays' mean within 0.01); hairs packed side by side without overlap block
more: a regular layer covering 40% with tau = 0.3 lets 1 - 0.4 x 0.7 = 0.72 through, the
estimate says exp(-0.4 x 0.7) = 0.76.

Self-shadowing bias. A shading point lies on its own segment, whose splat points sit at the
point's own depth, so a plain lookup would count part of the own segment (up to all of it when
a cell is as small as a hair: a fully self-shadowed hair). The shadow rays exclude the own
segment (``anyhit.shadow_kernel``'s skip_prim), so the lookup does the same exactly: it
re-evaluates the M splat points of the point's segment with the very weights the splat and the
trilinear lookup give them, and subtracts that share. Other hairs in the point's own slice are
counted by the fraction of the slice in front of the point (linear interpolation of the
cumulative depth), unbiased for hair spread evenly in depth, so the lookup is not shifted
toward the light (``LOOKUP_SHIFT`` = 0 slices; a shift would lighten every point by the mass in
the shift). Measured on straight.hair (64x64, cone 2x2, N = 128, image RMS against ray shadows
1.63%): shifts of 0.25 / 0.5 / 1 slice gave 1.57 / 1.82 / 2.66%, so no shift is kept (the
remaining error is the map's blur: points the shadow rays find fully lit average 0.67).

Limits: a splat point puts its piece's whole footprint into one 2x2-node patch, so nodes are
kept at least a hair diameter apart (``_frames``); nothing finer than a cell is resolved (the
map is a smoothed shadow: a strand's own thin shadow on its neighbour is spread over a cell);
point lights are not supported (config.py rejects them).

Shapes: E segments, NL lights, N = ``render.shadow_grid`` nodes per (u, v) axis and slices
along w, M splat points per segment (from the scene, ``samples_per_segment``; carried as the
shape of ``ShadowVolumes.frac`` so a compiled lookup cannot meet a different M).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.shadows.builds import run_build
from hairjax.shadows.frame import LightFrame, light_frames
from hairjax.shadows.source import SourceInfo, TransmitOptions, looked_up, tree_nbytes

# Splat points per segment: enough for a spacing of at most half a cell along every grid axis
# (the bilinear splat then leaves no beading), at most MAX_SAMPLES (the splat's cost is E x M).
MAX_SAMPLES = 32
SAMPLES_PER_CELL = 2.0
LOOKUP_SHIFT = 0.0  # slices toward the light; see the module docstring (own segment subtracted)
MAX_OPACITY = 1.0 - 1e-6  # c (1 - tau) clamp: an opaque piece covering a cell gives depth ~14


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["frame", "depth", "frac"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ShadowVolumes:
    """One light-space grid per light, all of one shape (one function maps over the lights)."""

    frame: LightFrame  # per light: node (0, 0) and slice boundary 0 at the origin; (du, dv,
    #                    dw) node spacing and slice thickness
    depth: jax.Array  # [NL, N, N, N + 1] optical depth from the light to each slice boundary
    frac: jax.Array  # [M] splat positions along a segment, (j + 0.5) / M

    @property
    def n(self) -> int:
        return int(self.depth.shape[1])

    def nbytes(self) -> int:
        return tree_nbytes(self)

    def transmit(self, prims, lights, points, point_prim, point_sel, opts: TransmitOptions):
        """The map's lookup at the selected points (``source``); no rays, zero counts."""
        del lights, opts  # the light frames are in the maps
        return looked_up(volume_transmittance(self, prims, points, point_prim, point_sel))


def _frames(prims, lights, n) -> LightFrame:
    """The maps' frames: the segments' light-space bounds padded by the largest radius; u, v
    with n nodes (n - 1 intervals, each at least a hair diameter), w with n slices.

    Nodes at least a hair's width apart across the light: a splat point stands for its whole
    footprint, which must fit its 2x2-node patch (else a fine grid or a scene seen edge-on
    would pile a hair's opacity into one column); the grid then reaches beyond the hair."""
    return light_frames(prims, lights, (n - 1, n - 1, n), pad=1.0, min_cell=2.0)


@functools.partial(jax.jit, static_argnames=("n",))
def _max_cells(prims, lights, *, n):
    frame = _frames(prims, lights, n)
    axes, cell = frame.axes, frame.cell
    d = prims.p1 - prims.p0  # [E, 3]
    span = jnp.abs(jnp.einsum("lij,ej->lei", axes, d)) / cell[:, None, :]  # [NL, E, 3] cells
    return jnp.max(span)


def samples_per_segment(prims, lights, n: int) -> int:
    """M for this scene and grid: the longest segment's extent in cells x SAMPLES_PER_CELL."""
    cells = float(_max_cells(prims, lights, n=n))
    return int(np.clip(math.ceil(SAMPLES_PER_CELL * cells), 1, MAX_SAMPLES))


def _to_grid(p, axes, origin, cell):
    """Grid coordinates (u, v, w) of points given as 3-tuples (scalars or [G] arrays alike)."""
    return tuple((p[0] * axes[i, 0] + p[1] * axes[i, 1] + p[2] * axes[i, 2] - origin[i])
                 / cell[i] for i in range(3))


def _segment_grid(prims, seg, axes, origin, cell, m):
    """Segments ``seg`` ([G] or a scalar) in grid coordinates (u, v in node units, w in slice
    units): first ends g0 and steps dg as 3-tuples (splat point j at g0 + (j + 0.5) / M dg),
    and the optical depth sigma of each of their M splat points.

    Component-wise, as ``hairjax.geometry`` (its module docstring): under vmap a [3] array's
    dot or cross products become many tiny kernels, scalar arithmetic fuses."""
    p0 = tuple(prims.p0[seg, i] for i in range(3))
    p1 = tuple(prims.p1[seg, i] for i in range(3))
    g0 = _to_grid(p0, axes, origin, cell)
    dg = tuple(a - b for a, b in zip(_to_grid(p1, axes, origin, cell), g0, strict=True))
    d = tuple(b - a for a, b in zip(p0, p1, strict=True))
    # projected area of the capped cylinder: side 2 r |d x w| plus one cap pi r^2 |cos| (a hair
    # along the light still shadows, as a shadow ray along it crosses it); zero length: none
    r = prims.radius[seg]
    dw = d[0] * axes[2, 0] + d[1] * axes[2, 1] + d[2] * axes[2, 2]
    len2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    length = jnp.sqrt(len2)
    side = jnp.sqrt(jnp.maximum(len2 - dw * dw, 0.0))  # |d x w| for a unit w
    cos = jnp.abs(dw) / jnp.where(length > 0, length, 1.0)
    area = jnp.where(length > 0, 2.0 * r * side + jnp.pi * r * r * cos, 0.0) / m
    c = jnp.minimum(area / (cell[0] * cell[1]), 1.0)
    tau = prims.tau(seg)
    return g0, dg, -jnp.log1p(-jnp.minimum(c * (1.0 - tau), MAX_OPACITY))


def _corners(gu, gv, n):
    """The bilinear nodes below (iu, iv) int32 and the fractions (fu, fv) in [0, 1]; a
    coordinate on the last node belongs to the last interval (so iu <= n - 2)."""
    iu = jnp.clip(jnp.floor(gu), 0, n - 2).astype(jnp.int32)
    iv = jnp.clip(jnp.floor(gv), 0, n - 2).astype(jnp.int32)
    return iu, iv, jnp.clip(gu - iu, 0.0, 1.0), jnp.clip(gv - iv, 0.0, 1.0)


def _splat_one(prims, frac, axes, origin, cell, n):
    """[N, N, N + 1] cumulative optical depth of one light's grid."""
    seg = jnp.arange(prims.p0.shape[0], dtype=jnp.int32)
    g0, dg, sig = _segment_grid(prims, seg, axes, origin, cell, frac.shape[0])  # [E] each
    g = [(a[:, None] + frac[None, :] * b[:, None]).reshape(-1) for a, b in zip(g0, dg,
                                                                               strict=True)]
    sigma = jnp.repeat(sig, frac.shape[0])  # [E M], as g's components
    iu, iv, fu, fv = _corners(g[0], g[1], n)  # all splat points lie inside the grid
    k = jnp.clip(jnp.floor(g[2]), 0, n - 1).astype(jnp.int32)
    grid = jnp.zeros((n * n * n,), jnp.float32)
    for a in (0, 1):
        for b in (0, 1):
            wgt = (fu if a else 1.0 - fu) * (fv if b else 1.0 - fv)
            grid = grid.at[((iu + a) * n + (iv + b)) * n + k].add(wgt * sigma)
    grid = grid.reshape(n, n, n)
    return jnp.concatenate([jnp.zeros((n, n, 1), jnp.float32), jnp.cumsum(grid, axis=2)], axis=2)


def _fractions(m):
    """[M] float32 splat positions (j + 0.5) / M, rounded as float32 arithmetic rounds them."""
    return (np.arange(m, dtype=np.float32) + np.float32(0.5)) / np.float32(m)


@functools.partial(jax.jit, static_argnames=("n", "m"))
def build_volumes(prims, lights, *, n: int, m: int) -> ShadowVolumes:
    """The shadow maps of all lights (``lights.vec`` = travel directions; directional only)."""
    frac = jnp.asarray(_fractions(m))
    frame = _frames(prims, lights, n)
    depth = jax.vmap(lambda a, o, c: _splat_one(prims, frac, a, o, c, n))(
        frame.axes, frame.origin, frame.cell)
    return ShadowVolumes(frame=frame, depth=depth, frac=frac)


def _tent(x):
    return jnp.maximum(1.0 - jnp.abs(x), 0.0)


def _lookup_one(prims, frac, axes, origin, cell, depth, p, prim):
    """Optical depth toward one light at point p (a 3-tuple), its own segment ``prim``
    excluded."""
    n = depth.shape[0]
    g = _to_grid(p, axes, origin, cell)
    s = jnp.clip(g[2] - LOOKUP_SHIFT, 0.0, float(n))  # before the grid: 0; behind it: all
    k = jnp.clip(jnp.floor(s), 0, n - 1).astype(jnp.int32)
    t = s - k
    iu, iv, _, _ = _corners(g[0], g[1], n)  # node weights: tents, as for the own points
    tu = [_tent(g[0] - iu - a) for a in (0, 1)]  # the point's node weights, u then v
    tv = [_tent(g[1] - iv - b) for b in (0, 1)]
    total = jnp.float32(0.0)
    for a in (0, 1):
        for b in (0, 1):
            # a point outside the (u, v) extent has no hair toward the light: the tents give
            # outside nodes 0 (the clamped corner fractions would smear the edge column out);
            # two scalar gathers (indexing the column first would gather all N + 1 slices)
            d0, d1 = depth[iu + a, iv + b, k], depth[iu + a, iv + b, k + 1]
            total += tu[a] * tv[b] * (d0 * (1.0 - t) + d1 * t)
    # The own segment's splat points: their share of this lookup, with the same node weights
    # (tents = the splat's bilinear weights) and the fraction of their slice in front of s.
    # Node weights are separable, tent(u) tent(v), so the share is sigma sum_j h_j U_j V_j with
    # U_j = sum_a tent(g_u - iu - a) tent(u_j - iu - a). The sum over j is a Python loop (M is
    # static): under vmap a reduction over a minor axis of M runs ~100x slower on XLA:CPU than
    # M fused elementwise steps (measured: 10 s vs 0.03 s for 1M points x 32).
    g0, dg, sig = _segment_grid(prims, prim, axes, origin, cell, frac.shape[0])
    own = jnp.float32(0.0)
    for fj in _fractions(frac.shape[0]):  # constants: a traced frac[j] would block fusion
        og = [a + fj * b for a, b in zip(g0, dg, strict=True)]  # as the splat has it
        h = jnp.clip(s - jnp.clip(jnp.floor(og[2]), 0, n - 1), 0.0, 1.0)
        own_u = tu[0] * _tent(og[0] - iu) + tu[1] * _tent(og[0] - iu - 1)
        own_v = tv[0] * _tent(og[1] - iv) + tv[1] * _tent(og[1] - iv - 1)
        own += h * own_u * own_v
    return jnp.maximum(total - sig * own, 0.0)


def volume_transmittance(vol: ShadowVolumes, prims, points, point_prim, point_sel):
    """Transmittance [P, NL] for shading points [P, 3] on segments ``point_prim`` [P]; points
    not in ``point_sel`` [P] get 0, as in the ray pass."""
    xyz = (points[:, 0], points[:, 1], points[:, 2])  # [P] each: contiguous, vmapped as scalars
    frame = vol.frame

    def per_light(grid):
        axes, origin, cell, depth = grid
        return jax.vmap(lambda x, y, z, e: _lookup_one(prims, vol.frac, axes, origin, cell,
                                                       depth, (x, y, z), e))(*xyz, point_prim)

    # [NL, P]: the lights one after another (lax.map), each lookup vmapped over the points.
    # Why not vmap over the lights too: XLA:CPU then fused both lights and the [P, NL]
    # interleave into one per-element kernel, 4-6x slower (measured 1.5-2 s vs 0.47 s for
    # 2 x 512K lookups); the loop keeps each light's kernel a plain vectorised loop.
    depth = jax.lax.map(per_light, (frame.axes, frame.origin, frame.cell, vol.depth))
    return jnp.where(point_sel[None, :], jnp.exp(-depth), 0.0).T


def prepare_volumes(prims, lights, n: int):
    """The ``volume`` source of one render, ``n`` nodes per axis: (ShadowVolumes, SourceInfo),
    the compile (first use of these shapes only) timed apart from the build itself."""
    m = samples_per_segment(prims, lights, n)
    vol, times = run_build(build_volumes, (prims, lights), n=n, m=m)
    return vol, SourceInfo("volume", compile=times["compile"], build=times["build"],
                           bytes=vol.nbytes(), resolution=n)
