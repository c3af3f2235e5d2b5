"""The ray trace pass on opaque hair with and without the opaque cut, back to back in one process.

    python experiments/bench_opaque_cut.py                 # straight.hair made opaque, 256x256
    python experiments/bench_opaque_cut.py --size 128 --cutoffs paper

straight.hair (configs/scenes/straight_real.toml) with every segment's transparency set to 0, as
bench_peer renders it, at one sample per pixel, the whole image as one tile on one device. Per
cut-off rule: node tests per ray, and wall and process CPU seconds of the compiled trace pass
with ``opaque_cut`` False (the reference) and True, as medians of --repeat runs taken
round-robin, and a check that what the shading reads (alpha, and each fragment's weight x AT
visibility) is bit-identical.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax.numpy as jnp
import numpy as np
from _timing import round_robin

from hairjax.config import load_config
from hairjax.render.driver import fragment_visibility, prepare
from hairjax.render.raytrace import ray_trace_pass


def shaded(out):
    """(alpha [S], weight x visibility [S, K]): the trace outputs the shading pass reads."""
    vis = fragment_visibility(out)
    return np.asarray(1.0 - out["at"].trans[:, -1]), np.asarray(out["frag_weight"] * vis)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--cutoffs", nargs="+", default=["paper", "exact"])
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    n = args.size
    cfg = load_config("configs/scenes/straight_real.toml", [
        f"image.width={n}", f"image.height={n}", "render.method=ray", "render.rate=1"])
    scene, r = prepare(cfg), cfg.render
    prims = dataclasses.replace(scene.prims, transparency=None, default_transparency=0.0)
    ids = np.arange(n * n)
    pix = jnp.asarray(ids % n, jnp.int32), jnp.asarray(ids // n, jnp.int32)
    call = (scene.tree, prims, scene.camera, *pix, jnp.zeros_like(pix[0]), jnp.int32(1),
            jnp.int32(r.seed))
    kw = {"k": r.fragments, "at_nodes": r.at_nodes, "factor": r.cutoff_factor,
          "lanes": r.lanes, "refill_every": r.refill_every}
    runs = {}
    for c in args.cutoffs:
        outs = {}
        for cut in (False, True):
            exe = ray_trace_pass.lower(*call, cutoff=c, opaque_cut=cut, **kw).compile()
            outs[cut] = exe(*call)
            runs[(c, cut)] = exe
        (a0, w0), (a1, w1) = shaded(outs[False]), shaded(outs[True])
        tests = [float(np.asarray(outs[cut]["tests"])[:, 0].mean()) for cut in (False, True)]
        print(f"{c}: node tests per ray {tests[0]:.1f} -> {tests[1]:.1f}; alpha and weights "
              f"bit-identical: {np.array_equal(a0, a1) and np.array_equal(w0, w1)}", flush=True)
    times = round_robin(runs, call, args.repeat)
    print(f"opaque straight.hair, {n}x{n}, 1 ray per pixel, median of {args.repeat}")
    for c in args.cutoffs:
        (w0, c0), (w1, c1) = times[(c, False)], times[(c, True)]
        print(f"{c:5s}: wall {w0:6.3f} s -> {w1:6.3f} s ({w0 / w1:4.2f}x, {n * n / w1 / 1e3:6.1f}k "
              f"rays/s)  cpu {c0:6.3f} s -> {c1:6.3f} s ({c0 / c1:4.2f}x)")


if __name__ == "__main__":
    main()
