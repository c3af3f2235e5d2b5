"""Time the procedural grooms and check their counts against Table 1 of the paper.

    python -m hairjax.bench.scenes [--scale S] [--repeat N] [--seed K]

Prints one row per scene: strands, segments, the Table-1 segment count (scaled like the strand
count), the deviation from it, and the median wall time of ``make_scene`` over N runs.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time

import numpy as np

from hairjax.errors import ConfigError
from hairjax.scenes import SCENES, make_scene, scene_names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0, help="strand-count scale in (0, 1]")
    ap.add_argument("--repeat", type=int, default=3, help="runs per scene (median reported)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")

    print(f"# make_scene scale={args.scale:g} seed={args.seed} repeat={args.repeat} "
          f"numpy {np.__version__} python {platform.python_version()} {platform.machine()}")  # fmt: skip
    head = f"{'scene':<14}{'strands':>9}{'segments':>11}{'table1':>11}{'dev %':>8}{'seconds':>9}"
    print(head)
    print("-" * len(head))
    worst = 0.0
    for name in scene_names():
        spec = SCENES[name]
        times = []
        try:
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                hair = make_scene(name, scale=args.scale, seed=args.seed)
                times.append(time.perf_counter() - t0)
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        target = spec.segments * hair.num_strands / spec.strands
        dev = 100.0 * (hair.num_segments - target) / target
        worst = max(worst, abs(dev))
        print(f"{name:<14}{hair.num_strands:>9,}{hair.num_segments:>11,}{round(target):>11,}"
              f"{dev:>+8.2f}{statistics.median(times):>9.3f}")  # fmt: skip
        del hair
    print(f"# worst |deviation| {worst:.2f}% (Table 1 tolerance 1%)")
    return 0 if worst < 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
