"""Where a shadow ray's node visits go: visits by tree depth, leaf boxes, empty box volume.

    python -m hairjax.bench.shadow_visits [--config configs/default.toml] [--size 128]
        [--rate 1] [--set KEY=VALUE ...]

Renders the config's fragments tile by tile (the driver's tiling and the trace pass), picks the
shading points the ray-shadow pass would (``stages.shadow_points``) and walks their shadow rays
with the counting sink of ``hairjax.traverse.visits``: the same walk, visits and transmittance
as the render's any-hit pass. Prints markdown: per depth, internal nodes entered and missed,
leaves reached (their AABB entered or not: a box test counted only, the walk skips it), the
leaves whose box is entered without a cylinder hit, and the AABB volume over the cylinder
volume (pi r^2 L) of the segments below, for leaves and internal nodes.
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.config import load_config
from hairjax.renderer import stages
from hairjax.renderer.driver import prepare, trace_args
from hairjax.renderer.tiles import plan_tiles, tiles
from hairjax.shadows.rays import shadow_queue
from hairjax.traverse import visits
from hairjax.traverse.pool import run_pool


@functools.partial(jax.jit, static_argnames=("dmax", "threshold", "lanes", "refill_every",
                                             "min_weight"))
def count_pass(tree, prims, lights, frags, depth, *, dmax, threshold, lanes, refill_every,
               min_weight):
    """Summed counters of one tile's shadow rays (``visits.shadow_visit_kernel``)."""
    s, k, q, _ = frags.points.shape
    ok = stages.shadow_points(frags, min_weight).reshape(-1)
    prim = jnp.broadcast_to(jnp.maximum(frags.frag_prim, 0)[:, :, None], (s, k, q)).reshape(-1)
    ray_of, _, num, cap = shadow_queue(lights, frags.points.reshape(-1, 3), prim, ok)
    kern = visits.shadow_visit_kernel(tree, prims, ray_of, depth, dmax, threshold=threshold)
    res, _ = run_pool(kern, num, cap, lanes=lanes, refill_every=refill_every)
    live = jnp.arange(cap) < num
    out = {k: jnp.sum(jnp.where(live.reshape((-1,) + (1,) * (res[k].ndim - 1)), res[k], 0),
                      axis=0) for k in ("tally", "tests", "leaves", "leaf_box_no_hit", "hits")}
    blocked = jnp.sum((live & (res["trans"] < threshold)).astype(jnp.int32))
    return {**out, "rays": num, "blocked": blocked}


def count_visits(cfg, scene) -> dict:
    """The counters summed over all tiles of ``cfg``'s render (``count_pass``)."""
    r = cfg.render
    trace, ppf = stages.trace_fn(cfg, False)
    trace = jax.jit(trace)
    depth = visits.node_depths(scene.tree)
    dmax = int(depth.max()) + 1
    sums = None
    for tile in tiles(plan_tiles(cfg, ppf)):
        frags = trace(*trace_args(scene, tile, cfg))
        got = count_pass(scene.tree, scene.prims, scene.lights, frags, jnp.asarray(depth),
                         dmax=dmax, threshold=r.shadow_threshold, lanes=r.lanes,
                         refill_every=r.refill_every, min_weight=r.shadow_min_weight)
        got = {k: np.asarray(v, np.int64) for k, v in got.items()}
        sums = got if sums is None else {k: sums[k] + got[k] for k in sums}
    sums["tally"] = sums["tally"].reshape(4, dmax)
    sums["depth"] = depth
    return sums


def _q(a, qs=(10, 50, 90, 99)):
    return " / ".join(f"{x:.1f}" for x in np.percentile(a, qs)) if a.size else "-"


def report(cfg, scene, sums) -> str:
    tree, prims = scene.tree, scene.prims
    p0, p1, rad = (np.asarray(a) for a in (prims.p0, prims.p1, prims.radius))
    ratio = visits.volume_ratios(tree, p0, p1, rad)
    depth, prim = sums["depth"], np.asarray(tree.prim)
    leaf = prim >= 0
    tally, rays = sums["tally"], max(int(sums["rays"]), 1)
    visits_total = int(tally.sum())
    lines = [(f"{int(sums['rays'])} shadow rays, {visits_total / rays:.1f} node visits each "
             f"(walk's own counter: {int(sums['tests'][0]) / rays:.1f}), "
             f"{int(sums['tests'][1]) / rays:.1f} cylinder tests, "
             f"{int(sums['hits']) / rays:.2f} cylinder hits; "
             f"{int(sums['blocked']) / rays:.0%} of the rays stop below the threshold."), ""]
    ent, mis, lin, lout = (tally[k] for k in range(4))
    leaves = int(lin.sum() + lout.sum())
    lines += [(f"Per ray: internal {(ent.sum() + mis.sum()) / rays:.1f} "
              f"(entered {ent.sum() / rays:.1f}, missed {mis.sum() / rays:.1f}), leaves "
              f"{leaves / rays:.1f} (box entered {lin.sum() / rays:.1f}, box missed "
              f"{lout.sum() / rays:.1f}); leaf boxes entered without a cylinder hit "
              f"{int(sums['leaf_box_no_hit']) / rays:.2f} "
              f"({int(sums['leaf_box_no_hit']) / max(int(lin.sum()), 1):.0%} of entered boxes, "
              f"{int(sums['leaf_box_no_hit']) / max(leaves, 1):.0%} of leaf visits)."), ""]
    lines += [("| depth | internal entered / ray | internal missed / ray | leaf box entered / ray "
              "| leaf box missed / ray | nodes | internal AABB / cyl p10/p50/p90/p99 |"),
              "|---|---|---|---|---|---|---|"]
    for dd in range(tally.shape[1]):
        at = depth == dd
        if not at.any():
            continue
        lines.append(f"| {dd} | {ent[dd] / rays:.2f} | {mis[dd] / rays:.2f} | "
                     f"{lin[dd] / rays:.2f} | {lout[dd] / rays:.2f} | {int(at.sum())} | "
                     f"{_q(ratio[at & ~leaf])} |")
    seg = p1 - p0
    length = np.linalg.norm(seg, axis=1)
    axial = np.max(np.abs(seg), axis=1) / np.maximum(length, 1e-30)  # 1: along an axis
    lr, lp = ratio[leaf], prim[leaf]
    diag = axial[lp] < 0.9
    long_ = length[lp] > np.median(length)
    lines += ["", ("Leaf AABB volume / cylinder volume (p10 / p50 / p90 / p99; 4/pi = 1.27 is "
              "a box around an axis-aligned cylinder, the hybrid's OBB test is > 15 x 4/pi):"),
              "", "| leaves | count | AABB / cyl | empty fraction p50 |", "|---|---|---|---|"]
    for name, sel in (("all", np.ones_like(diag)), ("diagonal (max axis cos < 0.9)", diag),
                      ("longer than the median", long_), ("long and diagonal", long_ & diag),
                      ("near an axis", ~diag)):
        sub = lr[sel]
        empty = f"{1 - 1 / np.median(sub):.0%}" if sub.size else "-"
        lines.append(f"| {name} | {int(sel.sum())} | {_q(sub)} | {empty} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default.toml")
    ap.add_argument("--size", type=int, default=128, help="image width = height")
    ap.add_argument("--rate", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    sets = [f"image.width={args.size}", f"image.height={args.size}",
            f"render.rate={args.rate}", *args.set]
    cfg = load_config(Path(args.config), sets)
    scene = prepare(cfg)
    r = cfg.render
    print(f"# {args.config} {cfg.image.width}x{cfg.image.height} {r.method} {r.rate}x{r.rate}, "
          f"{scene.bvh['leaves']} segments, {len(cfg.lights)} lights, bvh {r.bvh}\n")
    print(report(cfg, scene, count_visits(cfg, scene)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
