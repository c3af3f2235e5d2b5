"""The forward walk, recorded: which fragments every cone keeps, and the constants the
gradient path holds fixed (shadow-ray transmittance, the share of unlisted fragments).

The walk is the renderer's own trace pass (``renderer.stages.trace_fn``) and shadow-ray pass
(``renderer.stages.transmit``), tile by tile, on the host's loop; nothing here is
differentiated (``lax.while_loop`` has no reverse mode, and visibility is held fixed anyway).
What comes out is compacted to the real fragments, so the gradient path has a fixed shape that
needs no data-dependent loop (``fragments.sparse.map_where`` has one, and reverse mode cannot
go through it).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from hairjax import shadows
from hairjax.camera import sample_cones
from hairjax.renderer import stages
from hairjax.renderer.tiles import plan_tiles, tiles

PAD = 1024  # fragment counts are padded to a multiple: re-traces rarely recompile


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["frag_seg", "frag_slot", "coverage", "vis_ratio", "point_ok", "shadow", "dirs", "tan_half", "frag_t",
                 "rest"],
    meta_fields=["height", "width", "spp", "k", "fragments"],
)
@dataclasses.dataclass(frozen=True)
class Record:
    """The kept fragments of one forward walk. S samples (pixel-major: pixel * spp + sub),
    K fragments per sample, F real fragments padded to a multiple of ``PAD``, Q points each."""

    frag_seg: jax.Array  # [F] int32 segment of each fragment (0 for padding)
    frag_slot: jax.Array  # [F] int32 its slot sample * K + k (S * K for padding: dropped)
    coverage: jax.Array  # [F] float32 the walk's coverage f (checks; the path recomputes it)
    # [F] float32 AT's visibility in front of the fragment over the exact product of the kept
    # fragments in front of it: 1 unless AT compressed the sample's curve (more fragments than
    # nodes); held fixed, so that the image at the recorded parameters is the render's
    vis_ratio: jax.Array
    point_ok: jax.Array  # [F, Q] bool: the shading point is real (the forward's point_ok)
    shadow: jax.Array  # [F, Q, NL] float32 shadow-ray transmittance, held fixed
    dirs: jax.Array  # [S, 3] float32 cone axes
    tan_half: jax.Array  # [S] float32 cone half-angle tangents
    frag_t: jax.Array  # [S, K] float32 recorded depths: who is in front of whom (FAR empty)
    rest: jax.Array  # [S] float32 transmittance of the fragments beyond the K kept (AT's)
    height: int
    width: int
    spp: int
    k: int
    fragments: int  # F before padding

    def changed(self, other: Record) -> float:
        """Share of pixels whose set of (segment, slot) fragments differs from ``other``'s."""
        def sets(rec):
            seg = np.asarray(rec.frag_seg)[: rec.fragments]
            slot = np.asarray(rec.frag_slot)[: rec.fragments]
            grid = np.full((rec.height * rec.width * rec.spp * rec.k,), -1, np.int64)
            grid[slot] = seg
            return np.sort(grid.reshape(rec.height * rec.width, -1), axis=1)
        return float(np.mean(np.any(sets(self) != sets(other), axis=1)))


@functools.partial(jax.jit, static_argnames=("rate",))
def _cones(cam, px, py, sub, rate):
    _, axes, tan_half = sample_cones(cam, jnp.maximum(px, 0), py, sub, rate)
    return axes, tan_half


def record(cfg, tree, prims, cam, lights) -> Record:
    """Run the forward walk of ``cfg`` (cone method, analytic coverage, chord points: see
    ``api.gradient_config``) over the whole frame on ``tree`` / ``prims``, camera ``cam``,
    ``geometry.lights.Lights`` ``lights``, and record it."""
    r = cfg.render
    spp = r.rate * r.rate
    width, height = cfg.image.width, cfg.image.height
    total = width * height
    trace, q = stages.trace_fn(cfg, False)
    # every real point's transmittance (min_weight None): a hidden fragment's colour still
    # enters the gradient of the coverage in front of it
    source, _ = shadows.prepare(cfg.shadow_source, tree, prims, lights, r)
    opts = dataclasses.replace(shadows.options(cfg.shadow_source, r), min_weight=None)
    k, nl = r.fragments, lights.count
    s_all = total * spp
    dirs = np.zeros((s_all, 3), np.float32)
    tan_half = np.zeros((s_all,), np.float32)
    frag_t = np.zeros((s_all, k), np.float32)
    frag_prim = np.full((s_all, k), -1, np.int32)
    point_ok = np.zeros((s_all, k, q), bool)
    shadow = np.zeros((s_all, k, q, nl), np.float32)
    rest = np.ones((s_all,), np.float32)
    cover = np.zeros((s_all, k), np.float32)
    ratio = np.ones((s_all, k), np.float32)
    for tile in tiles(plan_tiles(cfg, q)):  # the driver's tiles, on one device
        frags = trace(tree, prims, cam, tile.px, tile.py, tile.sub, jnp.int32(r.rate),
                      jnp.int32(r.seed))
        trans, _ = stages.transmit(source, prims, lights, frags, opts=opts)
        axes, th = _cones(cam, tile.px, tile.py, tile.sub, r.rate)
        px, sub = np.asarray(tile.px), np.asarray(tile.sub)
        pix = np.where(px >= 0, np.asarray(tile.py) * width + px, -1)
        real = pix >= 0
        g = (pix * spp + sub)[real]  # padded pixels repeat real ones: the same values
        dirs[g], tan_half[g] = np.asarray(axes)[real], np.asarray(th)[real]
        frag_t[g] = np.asarray(frags.frag_t)[real]
        frag_prim[g] = np.asarray(frags.frag_prim)[real]
        point_ok[g] = np.asarray(frags.point_ok)[real]
        shadow[g] = np.asarray(trans)[real]
        # AT's total over the kept product: the unlisted fragments' share, held fixed
        f = np.where(frag_prim[g] >= 0, np.asarray(frags.frag_coverage)[real], 0.0)
        cover[g] = f
        tau = np.asarray(jax.vmap(jax.vmap(prims.tau))(jnp.maximum(frags.frag_prim, 0)))[real]
        tau = (1.0 - f) + f * tau  # [s, K], 1 for empty slots
        kept = np.prod(tau, axis=1)
        t = frag_t[g]
        exact = np.prod(np.where(t[:, :, None] < t[:, None, :], tau[:, :, None], 1.0), axis=1)
        at_vis = np.asarray(stages.fragment_visibility(frags.at, frags.frag_t))[real]
        ratio[g] = np.where(exact > 0, at_vis / np.where(exact > 0, exact, 1.0), 1.0)
        total_t = np.asarray(frags.at.trans)[real, -1]
        rest[g] = np.where(kept > 0, np.clip(total_t / np.where(kept > 0, kept, 1.0), 0, 1), 1)
    if np.any(np.diff(frag_t, axis=1) < 0):  # image._visibility relies on the sink's order
        raise ValueError("record: a sample's fragments are not sorted nearest first")
    flat = np.flatnonzero(frag_prim.reshape(-1) >= 0)
    n = flat.size
    pad = max(PAD, -(-n // PAD) * PAD)
    seg = np.zeros((pad,), np.int32)
    slot = np.full((pad,), s_all * k, np.int32)
    seg[:n], slot[:n] = frag_prim.reshape(-1)[flat], flat
    cov = np.zeros((pad,), np.float32)
    cov[:n] = cover.reshape(-1)[flat]
    vr = np.ones((pad,), np.float32)
    vr[:n] = ratio.reshape(-1)[flat]
    ok = np.zeros((pad, q), bool)
    sh = np.zeros((pad, q, nl), np.float32)
    ok[:n], sh[:n] = point_ok.reshape(-1, q)[flat], shadow.reshape(-1, q, nl)[flat]
    return Record(
        frag_seg=jnp.asarray(seg), frag_slot=jnp.asarray(slot), coverage=jnp.asarray(cov), vis_ratio=jnp.asarray(vr),
        point_ok=jnp.asarray(ok),
        shadow=jnp.asarray(sh), dirs=jnp.asarray(dirs), tan_half=jnp.asarray(tan_half),
        frag_t=jnp.asarray(frag_t), rest=jnp.asarray(rest), height=height, width=width,
        spp=spp, k=k, fragments=n,
    )
