"""``run_experiment``: one experiment config + preset -> ``TABLE.json`` and ``TABLE.md``."""

from __future__ import annotations

import json
import time
from pathlib import Path

from hairjax.experiments import paper_numbers as paper
from hairjax.experiments.cache import (
    RenderCache,
    cache_label,
    code_fingerprint,
    default_cache_dir,
    environment,
)
from hairjax.experiments.markdown import markdown
from hairjax.experiments.runner import Runner
from hairjax.experiments.spec import load_spec
from hairjax.experiments.tables import equivalence_rule, run_table
from hairjax.provenance import git_commit
from hairjax.renderer.output import to_json_data

__all__ = ["default_out_dir", "run_experiment", "serial"]

PAPER_TABLES = {
    "table2": {"cone": paper.CONE, "equivalent_rate": paper.EQUIVALENT_RATE},
    "table3": {"cone": paper.CONE, "equivalent_rate": paper.EQUIVALENT_RATE,
               "reference": paper.REFERENCE},
    "table4": {"ray": paper.PHASES_RAY, "cone": paper.PHASES_CONE,
               "equivalent_rate": paper.EQUIVALENT_RATE},
    "table5": {"bvh": paper.BVH},
    "table6": {"test_reduction": paper.TEST_REDUCTION},
}


def default_out_dir(preset: str) -> Path:
    return Path("experiments") / "results" / preset


def serial(spec, cache, *, progress=False, log=None) -> tuple[Runner, dict]:
    """The table's renders, one after the other in this process: (runner, table)."""
    run = Runner(spec, cache, progress=progress, log=log)
    return run, run_table(run)


def run_experiment(config, preset: str = "cpu", out=None, *, cache_dir=None, rerender=False,
                   progress=False, log=None, command=None, execute=serial) -> dict:
    """Run one table; returns the results dict (also written to ``out/TABLE.json`` and
    ``out/TABLE.md``; the paths are under ``"files"``). ``execute``: how the renders are made,
    ``serial`` or one with the same signature (``hairjax.cluster``: tasks on dask workers)."""
    t0 = time.perf_counter()
    spec = load_spec(config, preset)
    command = command or f"hairjax experiment {config} --preset {preset}" + (
        "" if out is None else f" --out {out}")
    out = Path(out) if out is not None else default_out_dir(preset)
    cache = RenderCache(cache_dir or default_cache_dir(), read=not rerender)
    run, table = execute(spec, cache, progress=progress, log=log)
    scenes = []
    for name in spec.scenes:
        info = dict(run.scene_info(name))
        row = info.get("paper_row")
        info["paper_strands"], info["paper_segments"] = paper.TABLE1.get(row, (None, None))
        scenes.append(info)
    res = {
        "table": spec.table,
        "preset": preset,
        "config": str(config),
        "command": command,
        "git": git_commit(),
        "created": time.strftime("%Y-%m-%d %H:%M"),
        "environment": environment(),
        "code": code_fingerprint("cone"),
        "code_ray": code_fingerprint("ray"),
        "spec": spec.to_dict(),
        "spec_sweep": list(spec.sweep_rates),
        "equivalence_rule": equivalence_rule(spec),
        "scaled": {"image": [spec.width, spec.height], "frame": spec.frame or spec.height,
                   "pixel_footprint_vs_paper": 1024 / (spec.frame or spec.height),
                   "reference_rate": spec.reference_rate, "paper_reference_rate": 16,
                   "repeats": spec.repeats, "paper_repeats": 10,
                   "windows": None if run.windows is None else run.windows.describe(),
                   "scales": {s["scene"]: s["scale"] for s in scenes}},
        "scenes": scenes,
        **table,
        "points": table.get("points", []),
        "renders": run.records(),
        "counts": run.counts,
        "render_wall_seconds": run.render_seconds,
        "wall_seconds": time.perf_counter() - t0,
        "cache_dir": cache_label(cache.root),  # renders' "exr" paths are relative to it
        "paper": PAPER_TABLES[spec.table],
    }
    if (where := run.execution()) is not None:
        res["cluster"] = where
    res["notes"] = _notes(res)
    out.mkdir(parents=True, exist_ok=True)
    stem = spec.table
    json_path, md_path = out / f"{stem}.json", out / f"{stem}.md"
    data = to_json_data(res)
    _write(json_path, json.dumps(data, indent=1, allow_nan=False) + "\n")
    _write(md_path, markdown(data))
    res["files"] = {"json": str(json_path), "md": str(md_path)}
    return res


def _notes(res: dict) -> list[str]:
    notes = []
    for s in res["scenes"]:
        if s.get("note"):
            notes.append(f"{s['scene']}: {s['note']}.")
    c = res["counts"]
    notes.append(f"{c['rendered']} renders made, {c['cached']} taken from the cache "
                 f"({res['cache_dir']}), {c['prepared']} BVH builds; wall "
                 f"{res['wall_seconds']:.0f} s.")
    if res.get("cluster"):
        notes.append(res["cluster"]["summary"])
    over = [r for r in res["renders"] if r["status"].get("fragment_overflow_samples")]
    if over:
        worst = max(over, key=lambda r: r["status"]["fragment_overflow_samples"])
        notes.append(f"{len(over)} renders had samples with more hits than the fragment list "
                     f"(worst: {worst['scene']} {worst['method']} {worst['rate']}x"
                     f"{worst['rate']}, {worst['status']['fragment_overflow_samples']} of "
                     f"{worst['status']['samples']}); those hits count in AT only.")
    return notes


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
