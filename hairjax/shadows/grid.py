"""Shadow rays through a light grid instead of the BVH (``render.shadow_rays = "grid"``).

Every shadow ray to a directional light travels along the same direction, so the hair it can
meet is fixed by where it starts on the light's plane. Per light, a grid of R x R texels on
that plane lists, in each texel, every segment whose shadow could fall on it (the light buffer
of Haines and Greenberg 1986, orthographic). A shadow ray then tests the cylinders of its
origin's texel, and no box. A BVH walk reaches the same cylinders through 115 node boxes per
ray on the default job (78-171 on four other jobs), and most of those boxes are crossed by rays
that reach the light, so no order of the walk can skip them. The transmittance pass, build
included, runs 1.97x faster on the default job and 2.0-2.6x on straight.hair (file
transparency and opaque) and the curly and wavy grooms, with the same transmittance to the
last bit on all five (``python -m hairjax.bench.shadow_walk --walks bvh,ungated,grid``,
experiments/results/bench/shadow_walk.md).

The list is conservative, so the hits are the BVH walk's: a segment's capped cylinder lies in
its capsule (the segment swept by a ball of its radius), whose shadow lies in the projected
centre line swept by a square of half-side rho >= the radius (``_spans``). rho carries a float
margin of 1e-6 of the scene's coordinate scale, above the rounding of the projections (a few
ulps of the coordinates) on which the texel of a ray and of a segment are both computed. The
cylinder test itself is ``prims.prim_hit``, the BVH walk's, with the same excluded origin
segment.

Front to back. A texel's entries are sorted by the nearest depth (along the light's travel) of
their capsule: a ray from depth w meets only hair in front of it, so it stops at the first
entry whose nearest depth lies past w (it and all after it lie wholly behind the origin). It
also stops once its transmittance falls below the threshold, as the BVH walk does; the two see
the hits in different orders, so where either stops the results may differ (both below the
threshold), and elsewhere only by the order of one float product (tests/test_light_grid.py).

One sort of 32-bit keys builds the lists (``_build_one``); the count of entries is read first
on the host to size it (``grid_capacity``). Shapes: E segments, NL lights, R texels per axis,
C entry slots per light.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.errors import ConfigError
from hairjax.shadows.builds import run_build
from hairjax.shadows.frame import LightFrame, light_frames
from hairjax.shadows.rays import run_rays
from hairjax.shadows.source import SourceInfo, TransmitOptions, tree_nbytes
from hairjax.traverse.prims import prim_hit

ENTRIES_PER_STEP = 4  # cylinder tests per lane-pool step (amortises the pool's refill)
COORD_MARGIN = 1e-6  # x the largest coordinate: above the projections' rounding (docstring)


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["frame", "start", "prim", "near"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class LightGrid:
    """One texel grid per directional light, all of one shape."""

    frame: LightFrame  # per light: (du, dv) texel size and the depth extent along w
    start: jax.Array  # [NL, R R + 1] int32 first entry of each texel (CSR offsets)
    prim: jax.Array  # [NL, C] int32 the entry's segment, by texel, front to back; unused last
    near: jax.Array  # [NL, C] float32 at or in front of its capsule's nearest depth (in depth
    #                  extents from the front plane), +inf unused

    @property
    def resolution(self) -> int:
        return math.isqrt(self.start.shape[1] - 1)

    def nbytes(self) -> int:
        return tree_nbytes(self)

    def transmit(self, prims, lights, points, point_prim, point_sel, opts: TransmitOptions):
        """The shadow rays of the selected points through the texel lists (``source``)."""
        def kernel_of(ray_of, light_of):
            return shadow_kernel_of(self, prims, ray_of, light_of, threshold=opts.threshold)

        return run_rays(kernel_of, lights, points, point_prim, point_sel, opts)


def grid_frames(prims, lights, r) -> LightFrame:
    """The grids' frames: R x R texels over the segments' light-space bounds padded by twice
    the largest radius; the front plane in front of all hair, one depth extent behind all of
    it (the shadow maps' splat lays its texels on the same frames)."""
    return light_frames(prims, lights, (r, r, 1.0), pad=2.0)


def depth_bits(r: int) -> int:
    """Bits of quantised depth in a 32-bit key beside the texel's (r * r ids and the sentinel
    r * r): 17 at 128 texels per axis, 11 at 1024, 9 at 2048."""
    return 32 - (r * r).bit_length()


def _spans(prims, axes, origin, cell, r):
    """Per segment [E]: the texel columns (along its projection's major axis k, in texel units)
    its shadow can touch, ``k0`` and ``nk`` of them, a bound ``nm`` on the rows it touches in
    one column, and what ``_candidate`` needs to place them.

    The shadow lies in the centre line a -> b swept by a rho-square; in column [c, c + 1] it is
    the line's part with k in [c - rho_k, c + 1 + rho_k], moving in m by at most slope (1 + 2
    rho_k) (slope = |dm / dk| <= 1 on the major axis), widened by rho_m on each side: at most
    floor(slope (1 + 2 rho_k) + 2 rho_m) + 2 rows."""
    scale = jnp.max(jnp.abs(jnp.concatenate([prims.p0, prims.p1])))
    rho = prims.radius * (1.0 + 1e-4) + COORD_MARGIN * scale  # [E] world units
    a = (prims.p0 @ axes.T - origin[None]) / cell[None]  # [E, 3] texel units (w: extents)
    b = (prims.p1 @ axes.T - origin[None]) / cell[None]
    along_u = jnp.abs(b[:, 0] - a[:, 0]) >= jnp.abs(b[:, 1] - a[:, 1])
    ka, kb = (jnp.where(along_u, g[:, 0], g[:, 1]) for g in (a, b))
    ma, mb = (jnp.where(along_u, g[:, 1], g[:, 0]) for g in (a, b))
    rk = rho / jnp.where(along_u, cell[0], cell[1])
    rm = rho / jnp.where(along_u, cell[1], cell[0])
    dk = kb - ka
    flat = jnp.abs(dk) < 1e-6  # a point-like shadow: every column of [k - rho, k + rho]
    slope = jnp.where(flat, 0.0, jnp.abs(mb - ma) / jnp.where(flat, 1.0, jnp.abs(dk)))
    lo = jnp.clip(jnp.floor(jnp.minimum(ka, kb) - rk), 0, r - 1)
    hi = jnp.clip(jnp.floor(jnp.maximum(ka, kb) + rk), 0, r - 1)
    nm = jnp.clip(jnp.floor(slope * (1.0 + 2.0 * rk) + 2.0 * rm) + 2, 1, r)
    near = jnp.minimum(a[:, 2], b[:, 2]) - rho / cell[2]  # [E] fraction of the depth extent
    return {"along_u": along_u, "k0": lo.astype(jnp.int32),
            "nk": (hi - lo + 1).astype(jnp.int32), "nm": nm.astype(jnp.int32), "ka": ka,
            "dk": dk, "ma": ma, "mb": mb, "rk": rk, "rm": rm, "flat": flat, "near": near}


def _candidate(sp, seg, local, r):
    """Texel id of candidate ``local`` of segment ``seg`` (r * r where it is outside the grid or
    the shadow's rows in its column): column k0 + local // nm, row local % nm from the lowest
    row the shadow can reach in that column."""
    g = {n: v[seg] for n, v in sp.items()}
    ik = g["k0"] + local // g["nm"]
    q = jnp.where(g["flat"], 1.0, g["dk"])
    ta = (ik - g["rk"] - g["ka"]) / q
    tb = (ik + 1 + g["rk"] - g["ka"]) / q
    t0 = jnp.where(g["flat"], 0.0, jnp.clip(jnp.minimum(ta, tb), 0.0, 1.0))
    t1 = jnp.where(g["flat"], 1.0, jnp.clip(jnp.maximum(ta, tb), 0.0, 1.0))
    m0 = g["ma"] + t0 * (g["mb"] - g["ma"])
    m1 = g["ma"] + t1 * (g["mb"] - g["ma"])
    row_lo = jnp.floor(jnp.minimum(m0, m1) - g["rm"]).astype(jnp.int32)
    row_hi = jnp.floor(jnp.maximum(m0, m1) + g["rm"]).astype(jnp.int32)
    im = row_lo + local % g["nm"]
    iu = jnp.where(g["along_u"], ik, im)
    iv = jnp.where(g["along_u"], im, ik)
    ok = (im <= row_hi) & (iu >= 0) & (iu < r) & (iv >= 0) & (iv < r)
    return jnp.where(ok, iu * r + iv, r * r)


def count_candidates(prims, lights, r, spans=None):
    """[NL] int32: candidate texels over all segments, per light (sizes a build's arrays):
    the sum of ``nk * nm`` of ``spans(prims, axes, origin, cell, r)`` (this module's
    ``_spans``, or the shadow maps' splat's) on each light's frame (``grid_frames``)."""
    spans = spans or _spans
    frame = grid_frames(prims, lights, r)

    def one(axes, origin, cell):
        sp = spans(prims, axes, origin, cell, r)
        return jnp.sum(sp["nk"] * sp["nm"])

    return jax.vmap(one)(frame.axes, frame.origin, frame.cell)


count_entries = jax.jit(count_candidates)  # r traced: one compile serves every resolution


@jax.jit
def count_entries_at(prims, lights, rs):
    """[len(rs), NL] int32: ``count_entries`` at each resolution of ``rs`` [K], in one pass."""
    return jax.vmap(lambda r: count_candidates(prims, lights, r))(rs)


def grid_capacity(n: int) -> int:
    """Slots for ``n`` entries: n rounded up to 1/8 of its power of two (a few compiled sizes,
    at most 12.5% unused)."""
    step = max(1, 1 << max(int(n).bit_length() - 4, 0))
    return max(step, -(-int(n) // step) * step)


def expand(count, capacity):
    """Slots [capacity] for ``count`` [E] consecutive slots per segment: (segment [C], index
    among its own slots [C], slot in use [C])."""
    ends = jnp.cumsum(count)  # [E]
    slot = jnp.arange(capacity, dtype=jnp.int32)
    # a 1 at each segment's first slot, summed (segments with no slots share the next one's
    # first slot, so the sum steps over them); cheaper than a search
    seg = jnp.cumsum(jnp.zeros((capacity,), jnp.int32).at[ends - count].add(1, mode="drop")) - 1
    seg = jnp.clip(seg, 0, count.shape[0] - 1)
    return seg, slot - (ends[seg] - count[seg]), slot < ends[-1]


def packs(r: int, e: int) -> bool:
    """Whether (texel, depth rank) keys of ``r`` x ``r`` texels and ``e`` segments fit 32 bits:
    (r * r + 1) * e <= 2^32 (the sentinel texel r * r included)."""
    return (r * r + 1) * e <= 1 << 32


def _build_one(prims, frame, r, capacity, packed):
    """One light's (start [R R + 1], prim [C], near [C]): the candidates sorted by texel, then
    front to back by their capsule's nearest depth.

    ``packed`` (``packs``): each segment's rank in depth order (one sort of the E segments) goes
    into the key beside its texel, key = texel * E + rank, so one sort of the keys alone orders
    the entries exactly and the key gives the segment back: on this CPU, XLA sorts one uint32
    array 6-7x faster than one that carries a payload (0.07 s against 0.49 s for 1.5M keys).
    Else the key is (texel, depth bin) and the segment rides along as the sort's payload; an
    entry's depth is then its bin's front edge."""
    axes, origin, cell = frame
    sp = _spans(prims, axes, origin, cell, r)
    seg, local, used = expand(sp["nk"] * sp["nm"], capacity)
    texel = jnp.where(used, _candidate(sp, seg, local, r), r * r)
    e = sp["near"].shape[0]
    if packed:
        order = jnp.argsort(sp["near"]).astype(jnp.int32)  # [E] rank -> segment
        rank = jnp.zeros((e,), jnp.int32).at[order].set(jnp.arange(e, dtype=jnp.int32))
        key = jax.lax.sort(texel.astype(jnp.uint32) * jnp.uint32(e) + rank[seg].astype(
            jnp.uint32))
        texel = (key // jnp.uint32(e)).astype(jnp.int32)
        prim = order[(key % jnp.uint32(e)).astype(jnp.int32)]
        near = sp["near"][prim]
    else:
        b = depth_bits(r)
        q = jnp.clip(jnp.floor(sp["near"][seg] * (1 << b)), 0, (1 << b) - 1).astype(jnp.uint32)
        key, prim = jax.lax.sort(((texel.astype(jnp.uint32) << b) | q, seg), num_keys=1)
        texel = (key >> b).astype(jnp.int32)
        near = (key & jnp.uint32((1 << b) - 1)).astype(jnp.float32) / (1 << b)
    per_texel = jnp.zeros((r * r + 1,), jnp.int32).at[texel].add(1)
    start = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(per_texel[:-1])])
    real = texel < r * r
    return start, jnp.where(real, prim, 0), jnp.where(real, near, jnp.inf)


@functools.partial(jax.jit, static_argnames=("r", "capacity", "packed"))
def build_grid(prims, lights, *, r: int, capacity: int, packed: bool | None = None) -> LightGrid:
    """The light grids of all lights (``lights.vec`` = travel directions; directional only);
    ``capacity`` >= every light's candidate count (``count_entries``); ``packed`` None: where
    the keys fit (``packs``)."""
    if packed is None:
        packed = packs(r, prims.p0.shape[0])
    frame = grid_frames(prims, lights, r)
    start, prim, near = jax.lax.map(lambda f: _build_one(prims, f, r, capacity, packed),
                                    (frame.axes, frame.origin, frame.cell))
    return LightGrid(frame=frame, start=start, prim=prim, near=near)


def _texel_of(grid, j, p, r):
    """(texel id or -1 outside the grid, depth in extents) of point p (3-tuple) in light j's
    grid."""
    axes, origin, cell = grid.frame.light(j)
    c = [(p[0] * axes[i, 0] + p[1] * axes[i, 1] + p[2] * axes[i, 2] - origin[i]) / cell[i]
         for i in range(3)]
    iu, iv = jnp.floor(c[0]).astype(jnp.int32), jnp.floor(c[1]).astype(jnp.int32)
    inside = (iu >= 0) & (iu < r) & (iv >= 0) & (iv < r)
    return jnp.where(inside, iu * r + iv, -1), c[2]


class _Lane(NamedTuple):
    """One shadow ray's walk down its texel's list."""

    o: jax.Array  # [3] origin
    d: jax.Array  # [3] unit direction towards the light
    tmax: jax.Array  # () the ray's extent
    skip: jax.Array  # () int32 the origin's own segment
    w: jax.Array  # () the origin's depth, in depth extents from the front plane
    pos: jax.Array  # () int32 next entry (flat over the lights' lists)
    stop: jax.Array  # () int32 one past the last entry that can be hit
    trans: jax.Array  # () float32 transmittance so far
    tests: jax.Array  # () int32 cylinder tests so far


def shadow_kernel_of(grid, prims, ray_of, light_of, *, threshold=0.05):
    """Lane-pool kernel (``pool.Kernel``) of the shadow rays ``ray_of(item) -> (origin [3],
    unit dir [3], tmax, skip prim)`` towards directional light ``light_of(item)``, through
    ``grid``. emit: ``trans``, ``tests`` [2] (0 node tests, cylinder tests): the any-hit walk's
    outputs (``hairjax.traverse.anyhit``)."""
    r = grid.resolution
    cap = grid.prim.shape[1]
    prim_of, near_of = grid.prim.reshape(-1), grid.near.reshape(-1)

    def init(item):
        i = jnp.maximum(item, 0)
        o, d, tmax, skip = ray_of(i)
        j = light_of(i)
        texel, w = _texel_of(grid, j, o, r)
        t = jnp.maximum(texel, 0)
        pos = j * cap + grid.start[j, t]
        stop = jnp.where((item >= 0) & (texel >= 0), j * cap + grid.start[j, t + 1], pos)
        return _Lane(o, d, tmax, skip, w, pos, stop, jnp.float32(1.0), jnp.int32(0))

    def step(lane):
        o, d = (lane.o[0], lane.o[1], lane.o[2]), (lane.d[0], lane.d[1], lane.d[2])
        pos, stop, trans, tests = lane.pos, lane.stop, lane.trans, lane.tests
        for m in range(ENTRIES_PER_STEP):
            e = jnp.minimum(pos + m, prim_of.shape[0] - 1)
            # an entry wholly behind the origin, and all after it, cannot be hit
            stop = jnp.where((pos + m < stop) & (near_of[e] > lane.w), pos + m, stop)
            p = prim_of[e]
            live = (pos + m < stop) & (trans >= threshold) & (p != lane.skip)
            hit, _ = prim_hit(prims, p, o, d, 0.0, lane.tmax)
            trans = jnp.where(live & hit, trans * prims.tau(p), trans)
            tests = tests + live.astype(jnp.int32)
        return lane._replace(pos=pos + ENTRIES_PER_STEP, stop=stop, trans=trans, tests=tests)

    def done(lane):
        return (lane.pos >= lane.stop) | (lane.trans < threshold)

    def emit(lane):
        return {"trans": lane.trans, "tests": jnp.stack([jnp.int32(0), lane.tests])}

    return init, step, done, emit


AUTO_CANDIDATES = 20  # candidate texels per segment the automatic resolution allows
RESOLUTIONS = (16, 32, 64, 128, 256, 512, 1024)  # the automatic resolution's choices


def auto_resolution(counts, e: int) -> int:
    """Texels per axis when ``render.light_grid`` is 0, from ``count_entries_at(RESOLUTIONS)``
    ([len(RESOLUTIONS), NL]) for ``e`` segments: the finest at which the segments have at most
    ``AUTO_CANDIDATES`` candidate texels each on average, for every light, or half that where
    the keys do not pack (``packs``: the sort then carries a payload). Finer texels shorten a
    ray's list (the hair over one texel) but lengthen the sort that builds the lists (the texels
    over one segment). It picks 128 on the default job, the curly and wavy grooms; at 64, 128
    and 256 texels the transmittance pass with the build is 1.87x, 1.85x, 1.91x (default), 1.71x,
    1.96x, 1.69x (curly) and 1.54x, 2.35x, 1.64x (wavy) faster than with the BVH walk
    (``python -m hairjax.bench.shadow_walk --walks bvh,grid64,grid128,grid256 --jobs
    default,curly,wavy --repeat 2``, experiments/results/bench/shadow_grid_sweep.md)."""
    ok = [r for r, c in zip(RESOLUTIONS, counts)
          if int(max(c)) <= AUTO_CANDIDATES // (1 if packs(r, e) else 2) * e]
    return ok[-1] if ok else RESOLUTIONS[0]


def prepare_grid(prims, lights, r: int, budget_mb: int):
    """The ``grid`` source of one render: (LightGrid, SourceInfo). ``r`` 0: the resolution
    ``auto_resolution`` chooses. The entry counts are read first (one small pass, build time
    like the choice of R) to size the arrays, which must fit ``budget_mb`` (MiB)."""
    rs = RESOLUTIONS if r == 0 else (r,)
    counts, t_count = run_build(count_entries_at, (prims, lights, jnp.asarray(rs, jnp.int32)))
    t0 = time.perf_counter()
    counts = np.asarray(counts)
    r = r or auto_resolution(counts, prims.p0.shape[0])
    n = int(counts[rs.index(r)].max())
    capacity = grid_capacity(n)
    need = lights.count * (8 * capacity + 4 * (r * r + 1)) / 2**20
    if need > budget_mb:
        raise ConfigError(f"render.light_grid: a {r} x {r} light grid needs {need:.0f} MiB "
                          f"({n:,} entries per light), over render.memory_budget_mb = "
                          f"{budget_mb}; set a smaller render.light_grid")
    t_pick = time.perf_counter() - t0
    grid, times = run_build(build_grid, (prims, lights), r=r, capacity=capacity)
    return grid, SourceInfo("grid", compile=times["compile"] + t_count["compile"],
                            build=times["build"] + t_count["build"] + t_pick,
                            bytes=grid.nbytes(), resolution=r)
