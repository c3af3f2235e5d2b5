"""Building the adaptive volumetric shadow maps of ``hairjax.shadows.avsm`` by splatting.

Every segment's shadow strip is splatted to the texels it covers, so the cost is per fragment
(segment x covered texel), with no BVH walk: a walk per texel through the whole hair visited
673-790 nodes per texel on straight.hair (it cannot stop early: the curve needs every hair).

1. Candidates: per segment, the texel columns its projected centre line crosses along its major
   axis times a bound on the rows its strip touches in one column (``_spans``); their count,
   read first on the host, sizes the arrays (``prepare_maps``).
2. ``segment_fragment`` on every candidate: covered or not, depth and transmittance.
3. The fragments grouped by texel, front to back, by one sort of 32-bit (texel, depth bin) keys
   (``_group``).
4. A texel's first N fragments are its exact curve; the texels with more continue with AT's
   insertions (``hairjax.fragments.at``) in a lane pool.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp

from hairjax.fragments import at as atmod
from hairjax.shadows.avsm import ShadowMaps, segment_fragment
from hairjax.shadows.builds import run_build
from hairjax.shadows.grid import (
    count_candidates,
    depth_bits,
    expand,
    grid_capacity,
    grid_frames,
)
from hairjax.shadows.source import SourceInfo
from hairjax.traverse.pool import run_pool


def _spans(prims, axes, origin, cell, r):
    """Per segment [E]: the texel columns its projected centre line crosses along its major
    axis k (u where |du| >= |dv|, else v; the first column ``k0`` and ``nk`` of them) and a bound
    ``nm`` on the rows (along m) its strip touches in one column, with the ends in texel units.

    ``segment_fragment`` covers a texel only where the centre line crosses the texel's column
    and the strip's cross-section [m(t) - h, m(t) + h] meets the texel's row; inside one column
    m(t) moves by at most |dm / dk| texels, so the strip touches at most floor(|dm / dk| + 2 h)
    + 2 rows there. nk * nm candidate texels per segment therefore hold all that it covers."""
    g0 = (prims.p0 @ axes.T - origin[None]) / cell[None]  # [E, 3] texel units (w: extents)
    g1 = (prims.p1 @ axes.T - origin[None]) / cell[None]
    along_u = jnp.abs(g1[:, 0] - g0[:, 0]) * cell[0] >= jnp.abs(g1[:, 1] - g0[:, 1]) * cell[1]
    k0c, k1c = (jnp.where(along_u, g[:, 0], g[:, 1]) for g in (g0, g1))
    m0c, m1c = (jnp.where(along_u, g[:, 1], g[:, 0]) for g in (g0, g1))
    cell_k = jnp.where(along_u, cell[0], cell[1])
    cell_m = jnp.where(along_u, cell[1], cell[0])
    dk, dm = (k1c - k0c) * cell_k, (m1c - m0c) * cell_m  # world units
    flat = jnp.abs(dk) <= 1e-12 * (1.0 + jnp.abs(k0c * cell_k))  # as segment_fragment's
    lp = jnp.sqrt(dk * dk + dm * dm)
    hm = prims.radius * jnp.where(flat, 1.0, lp / jnp.where(flat, 1.0, jnp.abs(dk))) / cell_m
    slope = jnp.where(flat, 0.0, jnp.abs(m1c - m0c) / jnp.maximum(jnp.abs(k1c - k0c), 1e-30))
    lo = jnp.clip(jnp.floor(jnp.minimum(k0c, k1c)), 0, r - 1)
    hi = jnp.clip(jnp.floor(jnp.maximum(k0c, k1c)), 0, r - 1)
    nk = jnp.where(flat, 1, hi - lo + 1).astype(jnp.int32)
    k0 = jnp.where(flat, jnp.clip(jnp.floor(k0c), 0, r - 1), lo).astype(jnp.int32)
    nm = jnp.clip(jnp.floor(jnp.minimum(slope, jnp.abs(m1c - m0c)) + 2.0 * hm) + 2, 1,
                  r).astype(jnp.int32)
    return {"along_u": along_u, "k0": k0, "nk": nk, "nm": nm, "hm": hm, "k0c": k0c, "k1c": k1c,
            "m0c": m0c, "m1c": m1c, "flat": flat}


def _candidate(sp, seg, local, r):
    """Texel (iu, iv) of candidate ``local`` of segment ``seg``, and whether it is in the grid:
    column k0 + local // nm, row (the strip's lowest row in that column) + local % nm."""
    nm = sp["nm"][seg]
    ik = sp["k0"][seg] + local // nm
    k0c, k1c, m0c, m1c = (sp[n][seg] for n in ("k0c", "k1c", "m0c", "m1c"))
    q = jnp.where(sp["flat"][seg] | (k1c == k0c), 1.0, k1c - k0c)
    ta, tb = (ik - k0c) / q, (ik + 1 - k0c) / q
    t0 = jnp.where(sp["flat"][seg], 0.0, jnp.clip(jnp.minimum(ta, tb), 0.0, 1.0))
    t1 = jnp.where(sp["flat"][seg], 1.0, jnp.clip(jnp.maximum(ta, tb), 0.0, 1.0))
    m_lo = jnp.minimum(m0c + t0 * (m1c - m0c), m0c + t1 * (m1c - m0c)) - sp["hm"][seg]
    im = jnp.floor(m_lo).astype(jnp.int32) + local % nm
    iu = jnp.where(sp["along_u"][seg], ik, im)
    iv = jnp.where(sp["along_u"][seg], im, ik)
    return iu, iv, (iu >= 0) & (iu < r) & (iv >= 0) & (iv < r)


# the splat's candidates per light, on the light grid's frames
_count_jit = jax.jit(functools.partial(count_candidates, spans=_spans), static_argnames=("r",))

INSERTS_PER_STEP = 4  # curve insertions per lane-pool step (amortises the pool's refill)
LANES = 2048


def _curve_kernel(start, stop, depth, trans, first):
    """Lane-pool kernel: item i continues curve ``first`` [i] (an ATState of its first N
    fragments) with the sorted fragments [start[i], stop[i]), front to back."""

    def init(item):
        i = jnp.maximum(item, 0)
        return {"pos": jnp.where(item >= 0, start[i], 0), "stop": jnp.where(item >= 0, stop[i], 0),
                "at": jax.tree_util.tree_map(lambda a: a[i], first)}

    def step(lane):
        at, pos = lane["at"], lane["pos"]
        for j in range(INSERTS_PER_STEP):
            take = pos + j < lane["stop"]
            f = jnp.minimum(pos + j, depth.shape[0] - 1)
            # NaN leaves the AT state unchanged (at_insert)
            at = atmod.at_insert(at, depth[f], jnp.where(take, trans[f], jnp.nan))
        return {**lane, "pos": pos + INSERTS_PER_STEP, "at": at}

    def done(lane):
        return lane["pos"] >= lane["stop"]

    def emit(lane):
        return {"depth": lane["at"].depth, "trans": lane["at"].trans}

    return init, step, done, emit


def _group(texel, depth, tr, extent, r):
    """The fragments [F] (``texel`` r * r for none) grouped by texel, front to back: (texel,
    depth, tau) [F], fragments of one texel whose depths share one of 2^b bins of the depth
    extent (b = ``depth_bits``) merged into one (the product of their taus, at the deepest
    depth), the unused rows last (texel r * r).

    One sort of 32-bit integer keys (texel, depth bin): on the CPU an XLA sort of one integer
    array costs ~1/7 of a sort with payload (a comparator call per comparison), so the payload
    follows by a binary search of each key among the sorted ones instead. The merge is a depth
    bias of at most one bin (extent / 2048 at 1024 texels): a point within it behind another
    hair of its texel misses that hair's shadow, as behind a shadow map's depth bias."""
    b = depth_bits(r)
    none = jnp.uint32((r * r) << b)
    q = jnp.clip(jnp.floor(depth / extent * (1 << b)), 0, (1 << b) - 1).astype(jnp.uint32)
    key = jnp.where(texel < r * r, (texel.astype(jnp.uint32) << b) | q, none)
    srt = jax.lax.sort(key)
    first = jnp.concatenate([jnp.ones((1,), bool), srt[1:] != srt[:-1]])
    rank = jnp.cumsum(first.astype(jnp.int32)) - 1  # [F] unique key index at each sorted row
    u = rank[jnp.searchsorted(srt, key)]  # each fragment's unique key
    n = key.shape[0]
    ukey = jnp.full((n,), none).at[jnp.where(first, rank, n)].set(srt, mode="drop")
    out_d = jnp.full((n,), -jnp.inf, jnp.float32).at[u].max(depth)
    out_t = jnp.ones((n,), jnp.float32).at[u].multiply(tr)
    return (ukey >> b).astype(jnp.int32), out_d, out_t


def _splat_one(prims, frame, r, nodes, capacity):
    """One light's curves [R R, N] (depth, trans) and counts [2] (candidates, fragments): every
    segment's candidate texels get ``segment_fragment``; the fragments, sorted by (texel, depth),
    enter each texel's curve front to back."""
    axes, origin, cell = frame
    sp = _spans(prims, axes, origin, cell, r)
    count = sp["nk"] * sp["nm"]
    seg, local, used = expand(count, capacity)
    iu, iv, inside = _candidate(sp, seg, local, r)
    covered, depth, tr = jax.vmap(
        lambda e, a, b: segment_fragment(prims, e, axes, origin, cell, a, b))(
            seg, jnp.clip(iu, 0, r - 1), jnp.clip(iv, 0, r - 1))
    real = used & inside & covered
    texel = jnp.where(real, iu * r + iv, r * r)  # r * r: no fragment, sorted behind all
    texel, depth, tr = _group(texel, depth, tr, cell[2], r)
    per_texel = jnp.zeros((r * r + 1,), jnp.int32).at[texel].add(1)[:-1]
    stop = jnp.cumsum(per_texel)
    start = stop - per_texel
    # A texel's first N fragments, front to back, are its exact curve (AT inserts them without
    # compressing: each goes behind the others with the product of the taus so far); only the
    # texels with more need AT's insertions, through a lane pool.
    slot = start[:, None] + jnp.arange(nodes, dtype=jnp.int32)[None]  # [R R, N]
    used = jnp.arange(nodes)[None] < per_texel[:, None]
    slot = jnp.minimum(slot, depth.shape[0] - 1)
    out_d = jnp.where(used, depth[slot], jnp.inf)
    out_t = jnp.cumprod(jnp.where(used, tr[slot], 1.0), axis=1)
    count = jnp.minimum(per_texel, nodes)
    over = per_texel > nodes
    nover = jnp.sum(over.astype(jnp.int32))
    ids = jnp.nonzero(over, size=r * r, fill_value=0)[0].astype(jnp.int32)
    first = atmod.ATState(out_d[ids], out_t[ids], count[ids])
    kern = _curve_kernel(start[ids] + nodes, stop[ids], depth, tr, first)
    res, _ = run_pool(kern, nover, r * r, lanes=LANES, refill_every=1)
    dst = jnp.where(jnp.arange(r * r) < nover, ids, r * r)  # rows past the overflows: dropped
    out_d = out_d.at[dst].set(res["depth"], mode="drop")
    out_t = out_t.at[dst].set(res["trans"], mode="drop")
    return out_d, out_t, jnp.stack([jnp.sum(count), jnp.sum(real.astype(jnp.int32))])


@functools.partial(jax.jit, static_argnames=("r", "nodes", "capacity"))
def build_maps(prims, lights, *, r: int, nodes: int, capacity: int) -> ShadowMaps:
    """The shadow maps of all lights (``lights.vec`` = travel directions; directional only);
    ``capacity`` >= every light's candidate count (``_count_jit``)."""
    frame = grid_frames(prims, lights, r)
    depth, trans, counts = jax.lax.map(
        lambda f: _splat_one(prims, f, r, nodes, capacity),
        (frame.axes, frame.origin, frame.cell))
    shape = (lights.count, r, r, nodes)
    return ShadowMaps(frame=frame, depth=depth.reshape(shape),
                      trans=trans.reshape(shape), counts=jnp.sum(counts, axis=0))


def prepare_maps(prims, lights, r: int, nodes: int):
    """The ``avsm`` source of one render, ``r`` x ``r`` texels of ``nodes`` nodes per light:
    (ShadowMaps, SourceInfo), the compile (first use of these shapes only) timed apart from the
    build itself. The candidate count is read first (one small pass) to size the splat's
    arrays."""
    t0 = time.perf_counter()
    capacity = grid_capacity(int(jnp.max(_count_jit(prims, lights, r))))
    t_count = time.perf_counter() - t0
    maps, times = run_build(build_maps, (prims, lights), r=r, nodes=nodes, capacity=capacity)
    return maps, SourceInfo("avsm", compile=times["compile"], build=times["build"] + t_count,
                            bytes=maps.nbytes(), resolution=r)
