"""What a preset costs: its renders, priced by per-sample times of results already measured.

    python -m hairjax.cluster.estimate --preset paper --times experiments/results/cpu

The renders are the ones ``--cluster`` would submit in its first round on an empty cache
(``experiments.ClusterRunner``: every table's own code, nothing rendered); a sweep that goes
further with real images adds a few. Each is priced at the median seconds per sample
(``timings.total`` / (pixels x rate^2)) of the stored renders of the same scene and method at
the nearest rate: the renders' times where they ran, so the estimate is for that device.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import statistics
import tempfile
from pathlib import Path

import numpy as np

from hairjax.cluster.experiments import ClusterRunner, Made, SessionCache
from hairjax.cluster.session import Session, WorkerInfo, parse_address
from hairjax.experiments import tables
from hairjax.experiments.spec import load_spec

__all__ = ["per_sample_seconds", "planned_renders"]

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "experiments"


def per_sample_seconds(results: Path) -> dict:
    """(scene, method) -> {rate: median seconds per sample} of ``results``/table*.json."""
    found = collections.defaultdict(lambda: collections.defaultdict(list))
    for path in sorted(Path(results).glob("table*.json")):
        res = json.loads(path.read_text())
        wins = res["scaled"].get("windows")
        w, h = res["scaled"]["image"]
        pixels = w * h if not wins else wins["count"] * (wins["size"] + 2 * wins["margin"]) ** 2
        for r in res["renders"]:
            if r.get("coverage") in (None, res["spec"]["coverage"][0]):
                found[(r["scene"], r["method"])][r["rate"]].append(
                    r["timings"]["total"] / (pixels * r["rate"] ** 2))
    return {k: {rate: statistics.median(v) for rate, v in d.items()} for k, d in found.items()}


@contextlib.contextmanager
def _rms_only():
    """Only the render set matters here: FLIP and SSIM of placeholders (seconds each at
    1024x1024) would not change it (a placeholder copies the reference: every rule passes)."""
    real = tables.error_metrics

    def rms(a, b, windows=None):
        d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
        return {"rms": float(np.sqrt(np.mean(d * d)) * 100.0), "flip": 0.0, "ssim": 1.0}

    tables.error_metrics = rms
    try:
        yield
    finally:
        tables.error_metrics = real


def planned_renders(preset: str, names=("table2", "table3", "table4", "table5", "table6")):
    """{cache key: RenderTask} of the tables' first round on an empty cache."""
    me = WorkerInfo("", "", 0, "cpu", "cpu", 1, 1, "", "")
    session = Session(parse_address("tcp://127.0.0.1:1"), None, None, (me,))
    planned: dict = {}
    with tempfile.TemporaryDirectory() as empty, _rms_only():
        for name in names:
            run = ClusterRunner(load_spec(CONFIGS / f"{name}.toml", preset),
                                SessionCache(empty), session, Made())
            tables.run_table(run)
            planned.update(run.pending)
    return planned


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="paper")
    p.add_argument("--times", default="experiments/results/cpu",
                   help="results folder whose renders' times price the samples")
    args = p.parse_args(argv)
    prices = per_sample_seconds(Path(args.times))
    cost = collections.Counter()
    tasks = planned_renders(args.preset)
    for t in tasks.values():
        c = t.cfg
        table = prices.get((c.name, c.render.method)) or prices[("straight_real", c.render.method)]
        rate = min(table, key=lambda r: abs(r - c.render.rate))
        samples = c.image.width * c.image.height * c.render.rate ** 2
        cost[(c.render.method, c.render.rate)] += samples * table[rate]
    print(f"--preset {args.preset}: {len(tasks)} renders, {sum(cost.values()) / 3600:.0f} "
          f"device-hours at the per-sample times of {args.times}")
    for (method, rate), s in sorted(cost.items(), key=lambda kv: -kv[1]):
        print(f"  {method} {rate}x{rate}: {s / 3600:.1f} h")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
