"""The window-estimate check (hairjax.bench.windows) on synthetic images with known answers,
and the shadow-walk benchmark's (hairjax.bench.shadow_walk) input errors and one tiny run."""

import numpy as np
import pytest

from hairjax.bench import shadow_walk
from hairjax.bench import windows as bench_windows
from hairjax.errors import ConfigError


def test_a_uniform_error_is_estimated_exactly_by_every_layout_and_seed():
    ref = np.full((64, 64, 3), 0.25)
    test = ref + 0.1
    layouts = bench_windows.parse_layouts("16x4m2,4x8m2")
    est = bench_windows.window_estimates(ref, test, layouts, seeds=3)
    assert list(est) == ["16x4m2", "4x8m2"]
    from hairjax.experiments.metrics import error_metrics

    full = error_metrics(ref, test)
    assert full["rms"] == pytest.approx(10.0)
    for e in est.values():
        s = bench_windows.summarise(full, e)
        assert s["rms"]["mean"] == pytest.approx(10.0)
        assert s["rms"]["bias"] == pytest.approx(0.0, abs=1e-12)
        assert s["rms"]["spread"] == pytest.approx(0.0, abs=1e-12)
        # a flat image: every window's FLIP and SSIM equal the whole frame's
        for m in ("flip", "ssim"):
            assert s[m]["mean"] == pytest.approx(full[m], rel=1e-6)


def test_stratified_windows_split_a_half_frame_error_exactly():
    """The error lies in the left half only. 16 windows make a 4x4 grid whose cell boundary
    is the half's, so every sample counts as many pixels on each side: the RMS estimate is the
    whole frame's, sqrt(e^2 / 2), for every seed, although the windows move with the seed."""
    ref = np.zeros((64, 64, 3))
    test = ref.copy()
    test[:, :32] = 0.2
    est = bench_windows.window_estimates(ref, test, [(16, 4, 2)], seeds=5)["16x4m2"]
    assert np.allclose(est["rms"], 100 * np.sqrt(0.2 ** 2 / 2))
    from hairjax.experiments.windows import sample_windows

    assert not np.array_equal(sample_windows(64, 64, 16, 4, 2, 0).origins,
                              sample_windows(64, 64, 16, 4, 2, 1).origins)


def test_bad_layouts_and_jobs_are_one_line_errors(capsys):
    with pytest.raises(ConfigError, match="24y4"):
        bench_windows.parse_layouts("24y4")
    # a layout the frame cannot hold fails before any render
    assert bench_windows.main(["--quick", "--layouts", "64x8m4"]) == 2
    assert "cannot each hold" in capsys.readouterr().err
    assert shadow_walk.main(["--jobs", "default,nope"]) == 2
    assert "unknown job 'nope'" in capsys.readouterr().err


def test_shadow_walk_walk_names():
    assert shadow_walk.parse_walks("bvh, ungated,grid,grid128") == [
        ("bvh", None), ("ungated", None), ("grid", 0), ("grid128", 128)]
    for bad in ("bvh,octree", "grid0", "grid4096", "bvh,bvh", ""):
        with pytest.raises(ConfigError, match="--walks"):
            shadow_walk.parse_walks(bad)


# Compiles a trace pass, a grid build and three walks (~25 s): the walks' equivalence itself is
# checked fast, kernel against kernel, by tests/test_shadow_visits.py and test_light_grid.py.
@pytest.mark.slow
def test_shadow_walk_job_runs_every_walk_with_the_same_transmittance():
    from tests import tiny

    cfg = tiny.cfg(method="cone", rate=1)
    row = shadow_walk.run_job("tiny", cfg, repeat=1, log=lambda m: None,
                              walks=shadow_walk.parse_walks("bvh,ungated,grid32"))
    g, u, grid = (row["walks"][k] for k in ("bvh", "ungated", "grid32"))
    assert u["max_trans_diff"] == 0.0 and grid["max_trans_diff"] < 1e-6
    assert u["rays"] == g["rays"] == grid["rays"] > 0
    assert u["visits_per_ray"] == g["visits_per_ray"] > 0 == grid["visits_per_ray"]
    assert g["cylinder_tests_per_ray"] < u["cylinder_tests_per_ray"]
    assert grid["resolution"] == 32 and grid["build"] > 0 and g["build"] == 0
    assert len(u["all"]) == len(g["all"]) == 1
    md = shadow_walk.markdown({"command": "x", "commit": "c", "date": "d", "devices": 1,
                               "repeat": 1, "rows": [row]})
    assert "| tiny (20x20 cone 1x1) |" in md and "| grid32 (32x32, " in md
