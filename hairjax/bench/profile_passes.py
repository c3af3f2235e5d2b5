"""Where a render's time goes, XLA op by XLA op: jax's profiler over one render, after a compiling one.

    python -m hairjax.bench.profile_passes                          # configs/default.toml
    python -m hairjax.bench.profile_passes configs/scenes/straight_real.toml \
        --set image.width=256 --set image.height=256 --set render.method=ray --set render.rate=1
    python -m hairjax.bench.profile_passes --quick                  # a tiny groom, seconds

Each XLA:CPU thunk (a fusion, a while loop, a gather) is a profiler event carrying its executable
(``hlo_module``: ``jit_ray_trace_pass``, ``jit_transmit``, ...) and its HLO op name. The
events of one thread nest (a while loop holds its body's fusions), so each op is charged its
exclusive time: its own span less its children's. Printed per executable: its busy time, summed
over the device threads, and the ops with the most exclusive time, with calls and microseconds
per call; ``--json`` writes them all. A render whose walks take millions of steps overflows the
profiler's event buffer; passes it dropped are named on stderr (profile a smaller render). Op names are XLA's (``select_select_fusion``): read them
beside the optimised HLO (``jax.jit(f).lower(...).compile().as_text()``) to see what each
computes. Each op's figure is its median over ``--repeat`` profiled renders (3): on this shared
2-core host one op's time moved 2-4x between two profiles of the same render.

Why it exists: to measure, not guess, what a traversal step costs. On the 2-core CPU the walks'
time is spent in their per-visit fusions (gathers of the node's box, skip and segment, and the
box test, which XLA recomputes in each fusion that reads it), not in per-step or pool overhead.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import sys
import tempfile
from pathlib import Path

import jax

from hairjax.bench import ROOT, host_devices
from hairjax.config import load_config
from hairjax.errors import HairjaxError
from hairjax.renderer import driver

QUICK = ["scene.scale=0.01", "image.width=32", "image.height=32"]
# A render pass (its ``timings`` key) and a piece of the name of the executable that runs it.
PASS_MODULES = {"trace": "trace_pass", "transmittance": "transmit", "shading": "shade"}


def exclusive_times(events) -> dict:
    """{(module, op): [calls, exclusive us]} of the XLA thunk events (``args.hlo_module``).

    Events of one thread nest properly (a span lies inside its parent's), so a stack per
    thread gives each event's children; an event's exclusive time is its span less theirs.
    Events without a module (the runtime's own spans) are parents only: their time is not
    charged, but a thunk inside one is still charged to its own op.
    """
    by_tid = collections.defaultdict(list)
    for e in events:
        if e.get("ph") == "X" and "dur" in e:
            by_tid[(e.get("pid"), e.get("tid"))].append(e)
    out = collections.defaultdict(lambda: [0, 0.0])
    for evs in by_tid.values():
        evs.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack = []  # open spans: [end, event, time of its children]
        for e in evs:
            while stack and stack[-1][0] <= e["ts"]:
                _close(stack, out)
            stack.append([e["ts"] + e["dur"], e, 0.0])
        while stack:
            _close(stack, out)
    return dict(out)


def _close(stack, out):
    """Pop the innermost open span: charge its op, add its span to its parent's children."""
    _, e, child = stack.pop()
    args = e.get("args") or {}
    if "hlo_module" in args:
        rec = out[(args["hlo_module"], args.get("hlo_op", e["name"]))]
        rec[0] += 1
        rec[1] += max(e["dur"] - child, 0.0)
    if stack:
        stack[-1][2] += e["dur"]


def summarise(times: dict, top: int) -> list[dict]:
    """Per module, busiest first: {"module", "busy_ms", "ops": [{"op", "ms", "calls",
    "us_per_call", "share"}]} with the ``top`` ops by exclusive time (all ops if top <= 0)."""
    mods = collections.defaultdict(list)
    for (mod, op), (calls, us) in times.items():
        mods[mod].append((op, calls, us))
    rows = []
    for mod, ops in mods.items():
        busy = sum(us for _, _, us in ops)
        ops.sort(key=lambda o: -o[2])
        keep = ops if top <= 0 else ops[:top]
        rows.append({"module": mod, "busy_ms": busy / 1e3, "ops": [
            {"op": op, "ms": us / 1e3, "calls": calls, "us_per_call": us / max(calls, 1),
             "share": us / busy if busy else 0.0} for op, calls, us in keep]})
    rows.sort(key=lambda r: -r["busy_ms"])
    return rows


def missing_passes(rows: list[dict], timings: dict) -> list[str]:
    """The passes that took time but left no op events: the profiler keeps a bounded number of
    events and drops the rest, and a long walk makes millions (one per fusion per step)."""
    names = [r["module"] for r in rows]
    return [p for p, part in PASS_MODULES.items()
            if timings.get(p, 0) > 0 and not any(part in n for n in names)]


def median_times(runs: list[dict]) -> dict:
    """Per (module, op), the median over ``runs`` of its exclusive time (0 in a run without
    it), and its calls in the run of that median; the host is noisy, one profile is not a
    figure."""
    out = {}
    for key in set().union(*runs):
        recs = sorted((r.get(key, [0, 0.0]) for r in runs), key=lambda c: c[1])
        out[key] = list(recs[(len(recs) - 1) // 2])
    return out


def profile_render(cfg, repeat: int = 3) -> tuple[dict, dict]:
    """(median exclusive times over ``repeat`` profiled renders, the last one's timings), after
    a compiling render."""
    scene = driver.prepare(cfg)
    driver.render(cfg, scene)
    runs = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory(prefix="hairjax-prof-") as tmp:
            jax.profiler.start_trace(tmp, create_perfetto_trace=True)
            try:
                out = driver.render(cfg, scene)
            finally:
                jax.profiler.stop_trace()
            (trace,) = Path(tmp).rglob("perfetto_trace.json.gz")
            with gzip.open(trace, "rt") as f:
                runs.append(exclusive_times(json.load(f)["traceEvents"]))
    return median_times(runs), out.timings


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("config", nargs="?", default=str(ROOT / "configs" / "default.toml"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override (repeatable)")
    p.add_argument("--quick", action="store_true", help="a tiny groom at 32x32 (seconds)")
    p.add_argument("--top", type=int, default=12, help="ops listed per executable (0: all)")
    p.add_argument("--repeat", type=int, default=3, help="profiled renders; per-op medians")
    p.add_argument("--json", type=Path, help="also write every op's figures here")
    args = p.parse_args(argv)
    try:
        cfg = load_config(args.config, (QUICK if args.quick else []) + args.set)
    except HairjaxError as e:
        print(f"profile_passes: {e}", file=sys.stderr)
        return 2
    if args.repeat < 1:
        print(f"profile_passes: --repeat must be >= 1, not {args.repeat}", file=sys.stderr)
        return 2
    host_devices()
    times, timings = profile_render(cfg, args.repeat)
    rows = summarise(times, args.top)
    print(f"median of {args.repeat} profiled renders; the last one's timings s: " + ", ".join(f"{k} {v:.3f}" for k, v in timings.items()
                                           if isinstance(v, (int, float))))
    for r in rows:
        print(f"\n{r['module']}: busy {r['busy_ms']:.1f} ms (summed over device threads)")
        print(f"  {'op':<44} {'ms':>9} {'calls':>8} {'us/call':>9} {'share':>6}")
        for o in r["ops"]:
            print(f"  {o['op'][:44]:<44} {o['ms']:9.2f} {o['calls']:8d} {o['us_per_call']:9.2f} "
                  f"{o['share']:6.1%}")
    lost = missing_passes(rows, timings)
    if lost:
        print(f"\nprofile_passes: no events for the {', '.join(lost)} pass(es): the profiler "
              "dropped them (its buffer fills on long walks); profile a smaller render",
              file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps({"config": args.config, "sets": args.set,
                                         "repeat": args.repeat, "timings": timings, "modules": summarise(times, 0)},
                                        indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
