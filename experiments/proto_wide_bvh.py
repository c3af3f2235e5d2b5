"""Prototype: a W-wide BVH with a per-lane stack against the threaded binary walk (issue 8).

    python experiments/proto_wide_bvh.py                     # opaque straight.hair, 256x256
    python experiments/proto_wide_bvh.py --widths 4 --stacks 16 24 64
    python experiments/proto_wide_bvh.py --quick             # a procedural groom, seconds

Issue 8 names wider nodes as the lever for the ray walk: the profile shows its time in node
visits (``experiments/profile_passes.py``), and a 4- or 8-wide node tests its children's boxes
together, in fewer steps. This measures that before it is built into the renderer. The binary
tree the renderer builds (``--bvh``, AABB by default) is collapsed into W-wide nodes on the host
(``collapse``: open the child of largest area until W children). The walk (``wide_kernel``) is a
closest-hit query for opaque hair, the query a peer renderer makes: per step one wide node, its
W child boxes and the cylinders of its leaf children tested at once, hit children sorted by
entry distance, the nearest taken next and the rest pushed on a fixed stack of S entries; with
no child to take it pops the topmost entry that is not beyond the closest hit. A full stack
drops entries and counts them (``overflow``: reported, never silent; a dropped entry may hide
a hit).

Both walks run through the same lane pool (``pool.run_pool``, the config's lanes and refill
interval) on one device, on the same rays (one per pixel). Printed per (W, S): steps and
tests per ray, overflows, agreement with the renderer's first hit (the trace pass with the
opaque cut, ``raytrace.ray_trace_pass``), and medians of --repeat timings taken round-robin.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.camera import tile_rays
from hairjax.config import load_config
from hairjax.errors import HairjaxError
from hairjax.geometry.aabb import ray_aabb, safe_inv3
from hairjax.geometry.cylinder import ray_cylinder
from hairjax.render.driver import prepare
from hairjax.render.raytrace import ray_trace_pass
from hairjax.traverse.closest import FAR
from hairjax.traverse.pool import Kernel, run_pool

EMPTY_LO, EMPTY_HI = 1e30, -1e30  # an unused child slot: a box no ray enters (finite: no NaN)


def collapse(tree, width):
    """(lo [M, W, 3], hi [M, W, 3], child [M, W] int32) from a threaded binary tree: child >= 0 a
    wide node, < 0 the segment -(child + 1); unused slots get an empty box and segment 0.

    Each wide node opens its binary node's children, then repeatedly the internal child of
    largest surface area, until it has W children or only leaves; children keep the threaded
    (near-first) order. Wide nodes are numbered breadth first; the root is 0.
    """
    if width < 2:
        raise ValueError(f"width must be >= 2, got {width}")
    prim, skip = np.asarray(tree.prim), np.asarray(tree.skip)
    lo, hi = np.asarray(tree.lo), np.asarray(tree.hi)
    ext = np.maximum(hi - lo, 0.0)
    area = ext[:, 0] * ext[:, 1] + ext[:, 1] * ext[:, 2] + ext[:, 2] * ext[:, 0]
    kids = lambda i: [i + 1, int(skip[i + 1])]  # threaded layout: left child i+1, right after it
    order, groups, index = [0], [], {0: 0}
    while len(groups) < len(order):
        b = order[len(groups)]
        ch = kids(b) if prim[b] < 0 else [b]
        while len(ch) < width:
            inner = [c for c in ch if prim[c] < 0]
            if not inner:
                break
            c = max(inner, key=lambda c: area[c])
            j = ch.index(c)
            ch[j:j + 1] = kids(c)
        for c in ch:
            if prim[c] < 0:
                index[c] = len(order)
                order.append(c)
        groups.append(ch)
    m = len(groups)
    wlo = np.full((m, width, 3), EMPTY_LO, np.float32)
    whi = np.full((m, width, 3), EMPTY_HI, np.float32)
    wch = np.full((m, width), -1, np.int32)
    for k, ch in enumerate(groups):
        for j, c in enumerate(ch):
            wlo[k, j], whi[k, j] = lo[c], hi[c]
            wch[k, j] = index[c] if prim[c] < 0 else -(int(prim[c]) + 1)
    return wlo, whi, wch


def wide_kernel(wlo, whi, wch, prims, origins, dirs, *, stack):
    """Closest-hit kernel (``pool.Kernel``) for opaque hair over a ``collapse``d tree."""
    width = wch.shape[1]
    slots, lanes_w = jnp.arange(stack), jnp.arange(width)

    def init(item):
        i = jnp.maximum(item, 0)
        return {"cur": jnp.where(item >= 0, 0, -1).astype(jnp.int32),
                "stack": jnp.zeros((stack,), jnp.int32), "stack_t": jnp.zeros((stack,)),
                "sp": jnp.int32(0), "o": origins[i], "d": dirs[i], "t": jnp.float32(FAR),
                "prim": jnp.int32(-1), "steps": jnp.int32(0), "overflow": jnp.int32(0)}

    def step(s):
        active = s["cur"] >= 0
        node = jnp.maximum(s["cur"], 0)
        o, d = tuple(s["o"][a] for a in range(3)), tuple(s["d"][a] for a in range(3))
        inv = safe_inv3(d)
        box = lambda lo, hi: ray_aabb(o, inv, tuple(lo), tuple(hi), 0.0, s["t"])
        hit, t_in = jax.vmap(box)(wlo[node], whi[node])
        hit = hit & active
        child = wch[node]
        leaf = child < 0
        seg = jnp.maximum(-child - 1, 0)
        cyl = lambda a, b, r: ray_cylinder(o, d, tuple(a), tuple(b), r, 0.0, s["t"])[:2]
        chit, ct = jax.vmap(cyl)(prims.p0[seg], prims.p1[seg], prims.radius[seg])
        ct = jnp.where(chit & hit & leaf, ct, FAR)
        j = jnp.argmin(ct)
        closer = ct[j] < s["t"]
        t, prim = jnp.where(closer, ct[j], s["t"]), jnp.where(closer, seg[j], s["prim"])
        # the internal children entered before the closest hit, nearest first (rank 0)
        take = hit & ~leaf & (t_in <= t)
        key = jnp.where(take, t_in, jnp.inf)
        before = (key[None, :] < key[:, None]) | ((key[None, :] == key[:, None])
                                                  & (lanes_w[None, :] < lanes_w[:, None]))
        rank = jnp.sum(before, axis=1)
        count = jnp.sum(take.astype(jnp.int32))
        nearest = jnp.sum(jnp.where(take & (rank == 0), child, 0))
        put = (take & (rank >= 1))[:, None] & ((s["sp"] + count - 1 - rank)[:, None]
                                               == slots[None, :])  # [W, S]
        written = jnp.any(put, axis=0)
        st = jnp.where(written, jnp.sum(jnp.where(put, child[:, None], 0), axis=0), s["stack"])
        st_t = jnp.where(written, jnp.sum(jnp.where(put, t_in[:, None], 0.0), axis=0),
                         s["stack_t"])
        sp = s["sp"] + jnp.maximum(count - 1, 0)
        overflow = s["overflow"] + jnp.maximum(sp - stack, 0)
        sp = jnp.minimum(sp, stack)
        live = (slots < sp) & (st_t <= t)
        top = jnp.max(jnp.where(live, slots, -1))
        popped = jnp.where(top >= 0, st[jnp.maximum(top, 0)], -1)
        cur = jnp.where(active, jnp.where(count > 0, nearest, popped), -1)
        sp = jnp.where(count > 0, sp, jnp.maximum(top, 0))
        return {**s, "cur": cur, "stack": st, "stack_t": st_t, "sp": sp, "t": t, "prim": prim,
                "steps": s["steps"] + active.astype(jnp.int32), "overflow": overflow}

    def emit(s):
        return {k: s[k] for k in ("t", "prim", "steps", "overflow")}

    return Kernel(init, step, lambda s: s["cur"] < 0, emit)


@jax.jit
def camera_rays(cam, px, py, seed):
    origin, dirs = tile_rays(cam, px, py, 1, seed=seed)
    dirs = dirs.reshape(-1, 3)
    return jnp.broadcast_to(origin[None], dirs.shape), dirs


def compile_wide(arrays, prims, o, d, *, stack, lanes, refill_every):
    fn = jax.jit(lambda wlo, whi, wch, prims, o, d: run_pool(
        wide_kernel(wlo, whi, wch, prims, o, d, stack=stack), o.shape[0], o.shape[0],
        lanes=lanes, refill_every=refill_every)[0])
    args = (*map(jnp.asarray, arrays), prims, o, d)
    return fn.lower(*args).compile(), args


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a procedural groom at 64x64")
    p.add_argument("--size", type=int, help="image width = height (256; quick 64)")
    p.add_argument("--widths", type=int, nargs="+", default=[4, 8])
    p.add_argument("--stacks", type=int, nargs="+", default=[24])
    p.add_argument("--bvh", default="aabb", choices=("aabb", "hybrid"))
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    n = args.size or (64 if args.quick else 256)
    if min(args.widths) < 2 or min(args.stacks) < 1 or args.repeat < 1 or n < 1:
        print("proto_wide_bvh: widths must be >= 2, stacks, --repeat and --size >= 1",
              file=sys.stderr)
        return 2
    sets = [f"image.width={n}", f"image.height={n}", "render.method=ray", "render.rate=1",
            f"render.bvh={args.bvh}"]
    try:
        if args.quick:
            from hairjax.config import config_from_dict
            cfg = config_from_dict({"name": "quick", "scene": {"procedural": "straight",
                                                               "scale": 0.02}}, overrides=sets)
        else:
            cfg = load_config("configs/scenes/straight_real.toml", sets)
        scene = prepare(cfg)
    except HairjaxError as e:
        print(f"proto_wide_bvh: {e}", file=sys.stderr)
        return 2
    r = cfg.render
    prims = dataclasses.replace(scene.prims, transparency=None, default_transparency=0.0)
    ids = np.arange(n * n)
    px, py = jnp.asarray(ids % n, jnp.int32), jnp.asarray(ids // n, jnp.int32)
    seed = jnp.int32(r.seed)
    call = (scene.tree, prims, scene.camera, px, py, jnp.zeros_like(px), jnp.int32(1), seed)
    binary = ray_trace_pass.lower(*call, k=r.fragments, at_nodes=r.at_nodes,
                                  cutoff="paper", factor=r.cutoff_factor, lanes=r.lanes,
                                  refill_every=r.refill_every).compile()
    ref = jax.tree_util.tree_map(np.asarray, binary(*call))
    ref_prim, ref_t = ref["frag_prim"][:, 0], ref["frag_t"][:, 0]
    o, d = camera_rays(scene.camera, px, py, seed)
    print(f"# {n}x{n}, one opaque ray per pixel, {args.bvh} tree of {scene.tree.num_nodes} "
          f"nodes; binary threaded walk: {ref['tests'][:, 0].mean():.1f} node visits per ray",
          flush=True)
    runs = {"binary": (binary, call)}
    for w in args.widths:
        arrays = collapse(scene.tree, w)
        for s in args.stacks:
            exe, wargs = compile_wide(arrays, prims, o, d, stack=s, lanes=r.lanes,
                                      refill_every=r.refill_every)
            res = jax.tree_util.tree_map(np.asarray, exe(*wargs))
            both = (res["prim"] >= 0) & (ref_prim >= 0)
            rel = np.abs(res["t"][both] - ref_t[both]) / np.maximum(ref_t[both], 1e-30)
            print(f"W={w} S={s}: {arrays[2].shape[0]} wide nodes, {res['steps'].mean():.1f} "
                  f"steps per ray, overflow {int(res['overflow'].sum())}; hit/miss agrees "
                  f"{np.mean((res['prim'] >= 0) == (ref_prim >= 0)):.5f}, segment agrees "
                  f"{np.mean(res['prim'][both] == ref_prim[both]):.5f}, max rel |dt| "
                  f"{rel.max() if rel.size else 0.0:.2e}", flush=True)
            runs[f"W={w} S={s}"] = (exe, wargs)
    times = {k: [] for k in runs}
    for _ in range(args.repeat):
        for k, (exe, a) in runs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(exe(*a))
            times[k].append(time.perf_counter() - t0)
    base = float(np.median(times["binary"]))
    print(f"| walk | s (median of {args.repeat}) | M rays/s | binary / this |\n|---|---:|---:|---:|")
    for k, v in times.items():
        m = float(np.median(v))
        print(f"| {k} | {m:.3f} | {n * n / m / 1e6:.3f} | {base / m:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
