"""Light transmittance: shadow rays vs the adaptive volumetric shadow map vs the uniform volume.

    python -m hairjax.bench.shadow_maps [--config configs/default.toml] [--size 256] [--rate 2]
        [--maps 128x8,256x8,256x4,512x8] [--grid 128] [--repeat 3] [--set KEY=VALUE ...]

One prepared scene, one process: the shadow-ray render of the config (the reference image),
``shadows = "volume"`` at --grid, and ``shadows = "avsm"`` at each RxN (texels per axis x
curve nodes). Per row: RMS (percent of [0, 1], clip(image, 0, 1), all pixels and channels)
against the shadow-ray image, the median of --repeat transmittance-pass seconds (the map's
build included, compile excluded), its ratio to the shadow rays', the build alone, the lookup
(transmittance - build) and the map's fragments (segment x covered texel) per texel, with the
mean difference and the RMS of 8x8-pixel means (``error_parts``). The renders use one XLA host
device per core, as the CLI's do. ``--ref-cache`` takes a ray-method shadow-ray render that
``bench.cone`` or ``bench.windows`` stored for the same config (the 16x16 reference of
straight.hair costs minutes a render).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

from hairjax.bench import host_devices
from hairjax.bench.cone import reference_cache
from hairjax.config import load_config
from hairjax.experiments.runner import rms_percent
from hairjax.renderer.driver import prepare, render
from hairjax.shadows import avsm_build


def _run(cfg, scene, repeat):
    outs = [render(cfg, scene) for _ in range(repeat + 1)][1:]  # the first compiles
    trans = statistics.median(o.timings["transmittance"] for o in outs)
    build = statistics.median(o.shadows["build"] for o in outs)
    return outs[-1], trans, build


def error_parts(img, ref, box: int = 8):
    """(mean difference, RMS of the differences' means over box x box pixel blocks), percent of
    [0, 1] as ``rms_percent``: the bias, and the error left at a coarser scale. An error that
    is pixel-scale noise (the shadow rays' sharp per-point hits against the map's texel
    average) falls with the box; a bias or a misplaced shadow does not."""
    d = np.clip(img, 0, 1) - np.clip(ref, 0, 1)
    h, w = d.shape[0] // box * box, d.shape[1] // box * box
    coarse = d[:h, :w].reshape(h // box, box, w // box, box, -1).mean(axis=(1, 3))
    return 100.0 * float(d.mean()), 100.0 * float(np.sqrt(np.mean(coarse ** 2)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default.toml")
    ap.add_argument("--size", type=int, default=None, help="image width = height")
    ap.add_argument("--rate", type=int, default=None)
    ap.add_argument("--method", default=None, choices=("ray", "cone"))
    ap.add_argument("--maps", default="128x8,256x8,256x4,512x8")
    ap.add_argument("--grid", type=int, default=128, help='shadows = "volume" grid (0: none)')
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--ref-cache", default=None, metavar="DIR",
                    help="a ray-method shadow-ray render stored here by bench.cone or "
                    "bench.windows for the same config is used instead of rendering it (its "
                    "single timed render stands for the median)")
    args = ap.parse_args(argv)
    sets = list(args.set)
    if args.size:
        sets += [f"image.width={args.size}", f"image.height={args.size}"]
    if args.rate:
        sets.append(f"render.rate={args.rate}")
    if args.method:
        sets.append(f'render.method="{args.method}"')
    cfg = load_config(Path(args.config), sets)
    host_devices()
    scene = prepare(cfg)
    r = cfg.render
    print(f"# {args.config} {cfg.image.width}x{cfg.image.height} {r.method} {r.rate}x{r.rate}, "
          f"{scene.bvh['leaves']} segments, {len(cfg.lights)} lights, median of {args.repeat}")
    cached = reference_cache(args.ref_cache, cfg) if r.method == "ray" else None
    if cached is not None and cached[0].exists():
        ref_image = np.load(cached[0])
        t_rays = json.loads(cached[1].read_text())["transmittance"]
        print(f"# shadow rays: the render stored in {cached[0]}")
    else:
        ref, t_rays, _ = _run(cfg, scene, args.repeat)
        ref_image = ref.image
        rays = ref.counters["shadow_rays"]
        print(f"# shadow rays: {rays}, {ref.counters['shadow_node_tests'] / max(rays, 1):.1f} "
              f"node visits per ray")
    print("| shadows | RMS vs rays % | mean diff % | RMS of 8x8 means % | transmittance s | "
          "x rays | build s | lookup s | fragments/texel | map MiB |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print(f"| rays | 0 | 0 | 0 | {t_rays:.3f} | 1.00 | - | - | - | - |")
    rows = []
    if args.grid:
        rows.append(("volume " + str(args.grid), cfg.with_render(shadows="volume",
                                                                 shadow_grid=args.grid)))
    for spec in args.maps.split(","):
        res, nodes = (int(x) for x in spec.split("x"))
        rows.append((f"avsm {res}x{nodes}", cfg.with_render(shadows="avsm", avsm_resolution=res,
                                                            avsm_nodes=nodes)))
    for label, c in rows:
        out, t, build = _run(c, scene, args.repeat)
        vis = "-"
        if c.render.shadows == "avsm":
            maps, _ = avsm_build.prepare_maps(scene.prims, scene.lights,
                                              c.render.avsm_resolution, c.render.avsm_nodes)
            vis = f"{int(maps.counts[1]) / (maps.depth.shape[0] * maps.resolution ** 2):.0f}"
        bias, coarse = error_parts(out.image, ref_image)
        print(f"| {label} | {rms_percent(out.image, ref_image):.2f} | {bias:+.3f} | "
              f"{coarse:.2f} | {t:.3f} | "
              f"{t / t_rays:.2f} | {build:.3f} | {t - build:.3f} | {vis} | "
              f"{out.shadows['bytes'] / 2**20:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
