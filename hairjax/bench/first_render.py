"""First render including compilation: ``hairjax render`` in a fresh process, cold and warm.

    python -m hairjax.bench.first_render                  # configs/default.toml, 3 + 3 runs
    python -m hairjax.bench.first_render configs/default.toml --set render.method=ray \
        --set render.rate=4
    python -m hairjax.bench.first_render --quick          # a tiny groom, 1 + 1 run (seconds)

Each repeat runs the CLI twice in new processes: "cold" with an empty XLA persistent cache
(``HAIRJAX_XLA_CACHE`` pointed at a fresh folder: the first render on a new machine), then
"warm" with the cache that run filled (every later render of the same shapes). Reported per
mode, medians over the repeats: the process's wall time (what a user waits for, jax's import
included) and, from the render's own JSON, its wall time and parts: scene and BVH (``prepare``),
``compile`` and the three passes. The target is the process under ``--target`` seconds (10).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hairjax.bench import ROOT

PARTS = ("process", "wall", "prepare", "compile", "passes")


def run_cli(config: str, sets: list[str], cache: Path, out: Path) -> dict:
    """One ``hairjax render`` in a new process; {part: seconds} (``PARTS``)."""
    cmd = [sys.executable, "-m", "hairjax.cli", "render", config, "--quiet", "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    env = {**os.environ, "HAIRJAX_XLA_CACHE": str(cache)}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        lines = (proc.stderr.strip() or proc.stdout.strip() or "no output").splitlines()
        raise SystemExit(f"bench_first_render: hairjax render failed ({proc.returncode}): "
                         f"{lines[-1]}")
    (meta,) = out.glob("*.json")
    t = json.loads(meta.read_text())["timings"]
    return {"process": seconds, "wall": t["wall"], "prepare": t["prepare"],
            "compile": t["compile"], "passes": t["total"]}


def measure(config: str, sets: list[str], repeat: int) -> dict:
    """{"cold": [runs], "warm": [runs]}: per repeat a cold run into a fresh cache, then a warm
    one from it."""
    runs = {"cold": [], "warm": []}
    for _ in range(repeat):
        with tempfile.TemporaryDirectory(prefix="hairjax-first-") as tmp:
            cache = Path(tmp) / "xla"
            for mode in ("cold", "warm"):
                out = Path(tmp) / mode
                runs[mode].append(run_cli(config, sets, cache, out))
    return runs


def summary(runs: dict) -> dict:
    return {mode: {p: statistics.median(r[p] for r in rs) for p in PARTS}
            for mode, rs in runs.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs" / "default.toml"),
                    help="a config, scene name or .hair file (default: configs/default.toml)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="config override, as for hairjax render (repeatable)")
    ap.add_argument("--repeat", type=int, default=None, help="cold + warm pairs (3; quick 1)")
    ap.add_argument("--quick", action="store_true",
                    help="a 1%% groom at 48x48, one pair (a smoke test of the benchmark)")
    ap.add_argument("--target", type=float, default=10.0, help="seconds (10)")
    ap.add_argument("--json", default=None, help="write the runs and medians here")
    args = ap.parse_args(argv)
    if args.repeat is not None and args.repeat < 1:
        print(f"bench_first_render: --repeat = {args.repeat}: must be at least 1",
              file=sys.stderr)
        return 2
    repeat = args.repeat or (1 if args.quick else 3)
    sets = list(args.sets)
    if args.quick:
        sets = ["scene.scale=0.01", "image.width=48", "image.height=48", *sets]
    label = " ".join([Path(args.config).name, *(f"--set {s}" for s in sets)])
    print(f"# bench_first_render: {label}; {repeat} cold + warm pair(s), "
          f"{os.cpu_count()} CPU cores", flush=True)
    runs = measure(args.config, sets, repeat)
    med = summary(runs)
    head = f"{'mode':<6}" + "".join(f"{p + ' s':>11}" for p in PARTS) + f"{'target':>10}"
    print(head)
    print("-" * len(head))
    for mode, m in med.items():
        ok = "met" if m["process"] <= args.target else "not met"
        print(f"{mode:<6}" + "".join(f"{m[p]:>11.2f}" for p in PARTS)
              + f"{ok:>10}")
    print(f"# medians of {repeat}; process = the whole `hairjax render` (import included), "
          f"wall = render(): prepare + compile + passes; target: process <= {args.target:g} s")
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"config": args.config, "sets": sets, "repeat": repeat, "target": args.target,
             "runs": runs, "median": med}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
