"""hairjax.bench.first_render: `hairjax render` timed in fresh processes, cold and warm.

One quick pair (two tiny renders in subprocesses, ~20 s): the benchmark's parts add up, and the
warm process reuses what the cold one compiled through XLA's persistent cache, which nothing
else in the suite checks across processes.
"""

from __future__ import annotations

import json

import pytest

from hairjax.bench import first_render as bench


@pytest.mark.slow  # two subprocess renders; test_runtime checks the cache's set-up
def test_a_warm_process_compiles_from_the_cache_the_cold_one_filled(tmp_path, capsys):
    out = tmp_path / "first.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "cold" in table and "warm" in table and "target" in table
    d = json.loads(out.read_text())
    assert d["repeat"] == 1 and len(d["runs"]["cold"]) == len(d["runs"]["warm"]) == 1
    cold, warm = d["median"]["cold"], d["median"]["warm"]
    for m in (cold, warm):
        # the render's own parts are disjoint spans of its wall time, inside the process's
        assert 0 < m["prepare"] + m["compile"] + m["passes"] <= m["wall"] < m["process"]
    assert warm["compile"] < 0.6 * cold["compile"], (cold, warm)
    assert warm["prepare"] < cold["prepare"]  # the BVH build's executables are cached too


def test_bad_arguments_and_failed_renders_are_one_line(tmp_path, capsys):
    assert bench.main(["--repeat", "0"]) == 2
    assert capsys.readouterr().err.strip() == (
        "bench_first_render: --repeat = 0: must be at least 1")
    with pytest.raises(SystemExit, match=r"^bench_first_render: hairjax render failed \(2\): "
                       r"hairjax: error: .*render\.rate = 0"):
        bench.run_cli("straight", ["render.rate=0"], tmp_path / "xla", tmp_path / "out")
