"""The whole-frame time estimate (``experiments/frame_time.py``): the strided pixel sample and
the scaling, with per-frame work counted once; and the validation benchmark's rows."""

from __future__ import annotations

import numpy as np
import pytest

from hairjax.bench import frame_time as bench
from hairjax.experiments import frame_time as ft


@pytest.mark.parametrize("rate, stride, block", [(1, 2, 8), (2, 4, 8), (4, 8, 4), (16, 32, 1)])
def test_the_sample_holds_enough_samples_spread_over_the_whole_frame(rate, stride, block):
    ids = ft.sample_pixels(1024, 1024, rate)
    # the strides at 1024x1024: every 2nd pixel each way at 1x1 ... every 32nd at 16x16
    assert len(ids) == (1024 // stride) ** 2
    assert len(ids) * rate * rate >= ft.MIN_SAMPLES
    assert len(np.unique(ids)) == len(ids) and ids.min() >= 0 and ids.max() < 1024 * 1024
    px, py = ids % 1024, ids // 1024
    # every cell of the grid holds one block, and there are at least MIN_BLOCKS of them: the
    # sample reaches every part of the frame, none standing for much of it
    cell = stride * block
    cells = (py // cell) * (1024 // cell) + px // cell
    counts = np.bincount(cells)
    assert (counts == block ** 2).all() and len(counts) == (1024 // cell) ** 2 >= ft.MIN_BLOCKS
    # ... a block is a contiguous square (the largest of up to 8x8 that keeps MIN_BLOCKS) ...
    first = cells == cells[0]
    assert px[first].max() - px[first].min() == py[first].max() - py[first].min() == block - 1
    # ... at a jittered place in its cell, not at the same place in every cell
    corners = {(int(x), int(y)) for x, y in zip(px % cell, py % cell) if block > 1}
    assert block == 1 or len(corners) > block * block
    # the same sample every time (a spec's renders are reproducible)
    np.testing.assert_array_equal(ids, ft.sample_pixels(1024, 1024, rate))


def test_the_largest_stride_that_keeps_enough_samples_and_the_whole_frame_when_none_does():
    ids = ft.sample_pixels(100, 60, 1, min_samples=1000, block=4)
    (stride,) = [k for k in range(1, 20) if np.array_equal(ids, ft._grid(100, 60, k, 4, ft.SEED))]
    assert stride > 1 and len(ids) >= 1000 > len(ft._grid(100, 60, stride + 1, 4, ft.SEED))
    np.testing.assert_array_equal(ft.sample_pixels(32, 32, 4), np.arange(32 * 32))
    assert len(ft.sample_pixels(300, 200, 1, min_samples=5000, block=3)) >= 5000
    with pytest.raises(ValueError, match="must be >= 1"):
        ft.sample_pixels(32, 32, 0)


def test_per_frame_work_is_counted_once_and_the_passes_scale_with_the_pixels():
    timings = {"trace": 2.0, "transmittance": 1.5, "shading": 0.5, "total": 4.0}
    e = ft.estimate(timings, {"build": 0.5}, sample=1000, frame=4000)
    assert e.per_frame == 0.5 and e.scaled == pytest.approx(3.5 * 4)
    assert e.seconds == pytest.approx(0.5 + 14.0)
    assert e.phases == pytest.approx({"trace": 8.0, "transmittance": 0.5 + 4.0,
                                      "shading": 2.0})
    assert sum(e.phases.values()) == pytest.approx(e.seconds)
    # no build (the BVH's shadow rays): a plain scaling; the whole frame: the render itself
    assert ft.estimate(timings, {"kind": "bvh"}, 10, 40).seconds == pytest.approx(16.0)
    assert ft.estimate(timings, {"build": 0.5}, 4000, 4000).seconds == pytest.approx(4.0)
    with pytest.raises(ValueError, match="sample pixels"):
        ft.estimate(timings, {}, 0, 10)


def test_the_benchmark_row_compares_the_estimate_with_the_whole_frame(monkeypatch):
    cfg = bench.job_config(bench.ROOT / "configs/default.toml", 64, "cone", 1, "analytic")
    seen = []

    class Fake:
        def __init__(self, total, build):
            self.timings = {"trace": total - build, "transmittance": build, "shading": 0.0,
                            "total": total, "cpu": 2 * (total - build)}
            self.shadows = {"kind": "grid", "build": build}

    def render(c, scene, pixels=None):
        seen.append(None if pixels is None else len(pixels))
        return Fake(1.1, 0.1) if pixels is not None else Fake(4.2, 0.1)

    monkeypatch.setattr(bench.driver, "render", render)
    row = bench.run_job("j", cfg, None, min_samples=1024, block=4, log=lambda m: None)
    # the sample (32x32 of 64x64 at 1x1) twice, the first discarded, then the whole frame
    assert seen == [1024, 1024, None]
    assert row["estimate"]["seconds"] == pytest.approx(0.1 + 1.0 * 4)
    assert row["ratio"] == pytest.approx(4.1 / 4.2) and row["within"]
    assert row["cpu_ratio"] == pytest.approx(2.0 * 4 / 8.2)  # CPU seconds: no build term
    assert row["coverage"] == "analytic" and row["shadows"] == "grid"
    md = bench.markdown({"command": "c", "commit": "x", "date": "d", "devices": 2,
                         "scene": "s", "block": 4, "min_samples": 1024, "rows": [row]})
    assert "| j | 64x64 | grid | 1,024 |" in md and "| yes | 0.976 |" in md
    seen.clear()
    bench.run_job("j", cfg, None, min_samples=1024, block=4, log=lambda m: None, warm_up=False)
    assert seen == [1024, None]


def test_figures_widen_a_speedup_by_the_estimates_largest_measured_error(tmp_path):
    from hairjax.experiments import figures

    check = tmp_path / "frame_time.json"
    check.write_text('{"rows": [{"ratio": 0.95}, {"ratio": 1.1}, {"ratio": 1.02}]}')
    spec = {"windows": 64, "frame_samples": 1 << 18}
    assert figures.estimate_band(spec, check) == pytest.approx(0.1)
    assert figures.estimate_band({"windows": 0, "frame_samples": 1 << 18}, check) is None
    assert figures.estimate_band(spec, tmp_path / "missing.json") is None
    lo, hi = figures._banded(2.0, 3.0, 0.1)  # both times may be 10% off, either way
    assert (lo, hi) == pytest.approx((2.0 * 0.9 / 1.1, 3.0 * 1.1 / 0.9))
    assert figures._banded(2.0, 3.0, None) == (2.0, 3.0)
