"""hairjax.bench.profile_passes: exclusive op times from profiler events, and one real profile."""

import json

import pytest

from hairjax.bench import profile_passes as prof


def ev(name, ts, dur, tid=1, module=None):
    e = {"ph": "X", "pid": 7, "tid": tid, "ts": ts, "dur": dur, "name": name}
    if module:
        e["args"] = {"hlo_module": module, "hlo_op": name}
    return e


def test_exclusive_times_charge_each_op_its_own_span():
    events = [
        ev("ThunkExecutor::Execute", 0, 200),  # a runtime span: a parent, never charged
        ev("while.1", 10, 100, module="jit_f"),
        ev("a", 20, 20, module="jit_f"),
        ev("b", 50, 10, module="jit_f"),
        ev("a", 0, 5, tid=2, module="jit_f"),  # the other device thread
        ev("c", 300, 8, module="jit_g"),
        {"ph": "M", "pid": 7, "name": "process_name"},  # metadata: ignored
    ]
    t = prof.exclusive_times(events)
    assert t == {("jit_f", "while.1"): [1, 70.0], ("jit_f", "a"): [2, 25.0],
                 ("jit_f", "b"): [1, 10.0], ("jit_g", "c"): [1, 8.0]}
    rows = prof.summarise(t, top=2)
    assert [r["module"] for r in rows] == ["jit_f", "jit_g"]
    assert rows[0]["busy_ms"] == pytest.approx(0.105)
    assert [o["op"] for o in rows[0]["ops"]] == ["while.1", "a"]  # top 2 by exclusive time
    assert rows[0]["ops"][1]["us_per_call"] == pytest.approx(12.5)
    assert sum(o["share"] for o in prof.summarise(t, top=0)[0]["ops"]) == pytest.approx(1.0)


def test_median_times_per_op_over_runs():
    runs = [{("m", "a"): [4, 10.0], ("m", "b"): [1, 5.0]},
            {("m", "a"): [4, 30.0]},
            {("m", "a"): [5, 20.0], ("m", "b"): [1, 7.0]}]
    assert prof.median_times(runs) == {("m", "a"): [5, 20.0], ("m", "b"): [1, 5.0]}


def test_missing_passes_names_the_dropped_ones():
    rows = [{"module": "jit_ray_trace_pass"}, {"module": "jit__shade"}]
    timings = {"trace": 1.0, "transmittance": 0.5, "shading": 0.2}
    assert prof.missing_passes(rows, timings) == ["transmittance"]
    assert prof.missing_passes(rows, {**timings, "transmittance": 0.0}) == []


@pytest.mark.slow  # a profiled benchmark run; the passes it profiles are tested on their own
def test_quick_profile_finds_every_pass(tmp_path, capsys):
    out = tmp_path / "prof.json"
    assert prof.main(["--quick", "--top", "3", "--repeat", "2", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    mods = {m["module"]: m for m in data["modules"]}
    assert prof.missing_passes(data["modules"], data["timings"]) == []
    trace = next(m for name, m in mods.items() if "trace_pass" in name)
    assert trace["busy_ms"] > 0 and len(trace["ops"]) > 3
    assert all(o["calls"] > 0 and o["ms"] >= 0 for o in trace["ops"])
    printed = capsys.readouterr()
    assert "timings s: trace" in printed.out and "no events" not in printed.err


def test_bad_override_is_one_line_and_exit_2(capsys):
    assert prof.main(["--quick", "--set", "render.nope=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("profile_passes:") and "nope" in err and "\n" not in err
    assert prof.main(["--quick", "--repeat", "0"]) == 2
    assert "--repeat" in capsys.readouterr().err
