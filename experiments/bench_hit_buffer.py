"""The trace pass with and without the closest-k kernels' hit buffer, back to back in one process.

    python experiments/bench_hit_buffer.py                       # rays, 128x128, B = 0, 8, 16
    python experiments/bench_hit_buffer.py --method cone --buffers 0 16

straight.hair (configs/scenes/straight_real.toml) at one sample per pixel, the whole image as
one tile on one device. Per (cut-off rule, buffer size): wall and process CPU seconds of the
compiled trace pass, medians of --repeat runs taken round-robin (this machine is shared and
noisy: CPU time is the steadier figure), the ratio to the first buffer size, and a check that
every output (lists, AT states, counters) is bit-identical to the first buffer size's.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from _timing import round_robin

from hairjax.config import load_config
from hairjax.render.conetrace import cone_trace_pass
from hairjax.render.driver import prepare
from hairjax.render.raytrace import ray_trace_pass


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--method", choices=("ray", "cone"), default="ray")
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--buffers", type=int, nargs="+", default=[0, 8, 16])
    p.add_argument("--cutoffs", nargs="+", default=["paper", "exact"])
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    n = args.size
    cfg = load_config("configs/scenes/straight_real.toml", [
        f"image.width={n}", f"image.height={n}", f"render.method={args.method}", "render.rate=1"])
    scene, r = prepare(cfg), cfg.render
    ids = np.arange(n * n)
    pix = jnp.asarray(ids % n, jnp.int32), jnp.asarray(ids // n, jnp.int32)
    call = (scene.tree, scene.prims, scene.camera, *pix, jnp.zeros_like(pix[0]), jnp.int32(1),
            jnp.int32(r.seed))
    kw = {"k": r.fragments, "at_nodes": r.at_nodes, "factor": r.cutoff_factor,
          "lanes": r.lanes, "refill_every": r.refill_every}
    fn = ray_trace_pass
    if args.method == "cone":
        fn = cone_trace_pass
        kw |= {"coverage": r.coverage, "coverage_rule": r.coverage_rule, "q": r.shading_points}
    runs, first = {}, {}
    for c in args.cutoffs:
        for b in args.buffers:
            exe = fn.lower(*call, cutoff=c, hit_buffer=b, **kw).compile()
            out = jax.tree_util.tree_map(np.asarray, exe(*call))
            if c not in first:
                first[c] = out
                print(f"{c}: node tests/px {out['tests'][:, 0].mean():.0f}, prim tests/px "
                      f"{out['tests'][:, 1].mean():.1f}, overflow samples "
                      f"{int((out['overflow'] > 0).sum())}", flush=True)
            else:
                same = jax.tree_util.tree_all(
                    jax.tree_util.tree_map(np.array_equal, first[c], out))
                print(f"{c} B={b}: bit-identical to B={args.buffers[0]}: {same}", flush=True)
            runs[(c, b)] = exe
    times = round_robin(runs, call, args.repeat)
    print(f"{args.method}, {n}x{n}, median of {args.repeat}; ratio = B={args.buffers[0]} / B")
    for c in args.cutoffs:
        base = times[(c, args.buffers[0])]
        for b in args.buffers:
            wall, cpu = times[(c, b)]
            print(f"{c:5s} B={b:3d}: wall {wall:7.3f} s ({base[0] / wall:4.2f}x, "
                  f"{n * n / wall / 1e3:6.1f}k/s)  cpu {cpu:7.3f} s ({base[1] / cpu:4.2f}x)")


if __name__ == "__main__":
    main()
