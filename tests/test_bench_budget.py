"""The cone's error-budget and padding benchmarks: their arithmetic and their bad-input errors
(the renders they make are the renderer's own, tested elsewhere)."""

import pytest

from hairjax.bench import cone_budget, tile_padding
from hairjax.errors import ConfigError


def _row(scene, rate, setting, rms, flip, seconds):
    return {"scene": scene, "rate": rate, "setting": setting,
            "errors": {"rms": rms, "flip": flip, "ssim": 0.9}, "seconds": seconds}


def test_a_share_is_the_error_a_swap_removes_over_the_paper_cones_error_above_the_floor():
    rows = [_row("s", None, "reference frame 1 (floor)", 1.0, 0.02, 10.0),
            _row("s", 1, "paper cone (rays5)", 3.0, 0.06, 4.0),
            _row("s", 1, "coverage exact", 2.0, 0.05, 6.0),
            _row("s", 1, "all exact", 1.5, 0.03, 8.0),
            _row("s", 1, "visibility exact", 3.5, 0.06, None)]  # a swap that makes it worse
    got = {s["setting"]: s for s in cone_budget.shares(rows)}
    assert set(got) == {"coverage exact", "all exact", "visibility exact"}
    assert got["coverage exact"]["share"] == pytest.approx({"rms": 0.5, "flip": 0.25})
    assert got["coverage exact"]["cost"] == pytest.approx(1.5)
    assert got["all exact"]["share"] == pytest.approx({"rms": 0.75, "flip": 0.75})
    assert got["visibility exact"]["share"]["rms"] == pytest.approx(-0.25)
    assert got["visibility exact"]["cost"] is None  # untimed
    md = cone_budget.markdown({"command": "c", "commit": "x", "date": "d", "devices": 2,
                               "spec": "t.toml", "preset": "cpu", "rows": rows,
                               "shares": cone_budget.shares(rows)})
    assert "| s | 1x1 | coverage exact | 2.000 | 0.0500 | 50% | 25% | 6.0 | 1.50x |" in md
    assert "| s | — | reference frame 1 (floor) |" in md
    # the swaps are settings the renderer has, and "all exact" holds every one of them
    assert cone_budget.EXACT == {"coverage": "analytic", "coverage_rule": False,
                                 "composite": "mask", "cutoff": "exact", "fragments": 32,
                                 "at_nodes": 32, "cone_points": "chord"}


@pytest.mark.parametrize(("bench", "argv", "msg"), [
    (cone_budget, ["--rates", "0"], "--rates '0': each in 1..16"),
    (cone_budget, ["--rates", "x"], "--rates 'x': comma-separated integers"),
    (cone_budget, ["--scenes", "nope"], "nope"),
    (tile_padding, ["--repeats", "0"], "--repeats 0: must be >= 1"),
    (tile_padding, ["--scene", "nope"], "--scene nope: not a scene of"),
])
def test_bad_arguments_are_one_line_and_exit_2(capsys, bench, argv, msg):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and msg in err and "\n" not in err


def test_a_swap_that_needs_another_is_measured_from_that_swaps_render():
    names = dict(cone_budget.settings())
    # the chord exists only with the analytic coverage: its render has both, its share is
    # measured from the analytic coverage's render, and "all but coverage" leaves it out
    assert names["shading points exact"] == {"coverage": "analytic", "cone_points": "chord"}
    assert cone_budget.baseline("shading points exact") == "coverage exact"
    assert cone_budget.baseline("coverage exact") == "paper cone (rays5)"
    assert "cone_points" not in names["all exact but coverage"]
    assert "coverage" not in names["all exact but coverage"]
    assert names["all exact but shading points"]["coverage"] == "analytic"
    assert len(names) == 1 + 2 * len(cone_budget.SWAPS) + 1
    rows = [_row("s", None, "reference frame 1 (floor)", 1.0, 0.02, None),
            _row("s", 2, "paper cone (rays5)", 3.0, 0.06, None),
            _row("s", 2, "coverage exact", 2.0, 0.05, None),
            _row("s", 2, "shading points exact", 1.5, 0.05, None)]
    got = {s["setting"]: s for s in cone_budget.shares(rows)}
    assert got["shading points exact"]["share"] == pytest.approx({"rms": 0.25, "flip": 0.0})


def test_an_all_but_rows_share_is_the_error_its_component_adds_to_all_exact():
    rows = [_row("s", None, "reference frame 1 (floor)", 1.0, 0.02, None),
            _row("s", 1, "paper cone (rays5)", 3.0, 0.06, None),
            _row("s", 1, "all exact", 1.5, 0.03, None),
            _row("s", 1, "all exact but visibility", 2.5, 0.04, None)]
    got = {s["setting"]: s for s in cone_budget.shares(rows)}
    assert got["all exact but visibility"]["share"] == pytest.approx({"rms": 0.5, "flip": 0.25})


def test_draw_maps_puts_each_settings_flip_map_beside_the_reference(tmp_path):
    """A synthetic mosaic: the paper cone differs from the reference on one window, the exact
    setting nowhere, so its FLIP map is 0 and the paper cone's is not, on that window only."""
    import numpy as np

    from hairjax.experiments.metrics import flip_map
    from hairjax.experiments.windows import sample_windows

    wins = sample_windows(64, 64, 4, 4, 2)
    rng = np.random.default_rng(0)
    ref = rng.uniform(0.1, 0.6, (wins.grid[1] * wins.span, wins.grid[0] * wins.span, 3))
    bad = ref.copy()
    bad[: wins.span, : wins.span] *= 1.8
    images = {"s/0/reference frame 0": ref, "s/2/paper cone (rays5)": bad, "s/2/all exact": ref}
    m_bad, m_ok = flip_map(ref, bad, wins), flip_map(ref, ref, wins)
    assert m_ok.max() == 0 and m_bad[: wins.span, : wins.span].min() > 0
    assert m_bad[wins.span:].max() == 0
    out = cone_budget.draw_maps(images, wins, "s", 2, tmp_path / "f.png",
                                settings=("paper cone (rays5)", "all exact"))
    assert out.is_file() and out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ConfigError, match="no render 's/2/coverage exact'"):
        cone_budget.draw_maps(images, wins, "s", 2, tmp_path / "g.png",
                              settings=("coverage exact",))


def test_draw_of_an_unreadable_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "maps.npz"
    bad.write_text("not an npz")
    assert cone_budget.main(["--draw", str(bad), "--out", str(tmp_path / "o.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --draw {bad}: cannot read") and err.count("\n") == 1
    assert not (tmp_path / "o.png").exists()


def _ray(rate, rms, flip, seconds):
    return {"scene": "s", "method": "ray", "setting": "stochastic rays", "rate": rate,
            "errors": {"rms": rms, "flip": flip}, "seconds": seconds}


def test_equal_error_interpolates_the_rays_time_log_log_and_marks_extrapolation():
    """On rays whose time is a power of their error (t = 100 e^-2) the log-log interpolation is
    exact, between rates and beyond them; beyond them it says so."""
    from hairjax.bench import equal_error

    rays = [_ray(n, 4.0 / n, 0.08 / n, 100.0 / (4.0 / n) ** 2) for n in (1, 2, 3, 4)]
    t, extra = equal_error.ray_time_at(rays, "rms", 1.5)  # between 3x3 and 2x2
    assert t == pytest.approx(100.0 / 1.5**2) and not extra
    t, extra = equal_error.ray_time_at(rays, "rms", 0.5)  # below 4x4's 1.0
    assert t == pytest.approx(100.0 / 0.25) and extra
    t, extra = equal_error.ray_time_at(rays, "rms", 8.0)  # above 1x1's 4.0
    assert t == pytest.approx(100.0 / 64.0) and extra
    cone = {"scene": "s", "method": "cone", "setting": "c", "rate": 1,
            "errors": {"rms": 2.0, "flip": 0.04}, "seconds": 10.0}
    (got,) = equal_error.ratios(rays + [cone])
    # the rays need 100 / 2^2 = 25 s for RMS 2.0: 2.5x the cone's 10 s
    assert got["rule_c"]["rms"] == (pytest.approx(2.5), False)
    # FLIP 0.04 = 0.08 / 2: the 2x2 rays exactly, 25 s
    assert got["rule_c"]["flip"] == (pytest.approx(2.5), False)
    md = equal_error.markdown({"command": "c", "commit": "x", "date": "d", "devices": 2,
                               "spec": "t.toml", "preset": "cpu", "repeats": 2,
                               "rows": rays + [cone], "ratios": [got]})
    assert "| s | c | 1x1 | 2.000 | 0.0400 | 10.0 | — | 2.50 | 2.50 |" in md
    assert "| s | stochastic rays | 4x4 | 1.000 | 0.0200 | 100.0 | — | — | — |" in md


@pytest.mark.parametrize(("argv", "msg"), [
    (["--rates", "9"], "--rates '9': each in 1..8"),
    (["--rates", "a"], "--rates 'a': comma-separated integers"),
    (["--repeats", "0"], "--repeats 0: must be at least 1"),
    (["--scenes", "nope"], "--scenes: unknown scene 'nope'"),
    (["--cones", "paper,nope"], "--cones: unknown cone 'nope' (known: paper, analytic,"),
    (["--ray-rates", "2,0"], "--ray-rates '2,0': each in 1..16"),
])
def test_equal_error_bad_arguments_are_one_line(argv, msg, capsys):
    from hairjax.bench import equal_error

    assert equal_error.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and msg in err and err.count("\n") == 1, err


def test_equal_error_measures_the_chosen_cones_with_each_phases_median(monkeypatch):
    """measure() renders the rays at 1-4 and only the --cones settings over the paper cone's,
    and keeps the median of each phase of the timed renders beside the median seconds."""
    import types

    from hairjax.bench import equal_error
    from hairjax.experiments import runner as runner_mod
    from hairjax.renderer import driver

    class Cfg(types.SimpleNamespace):
        def with_render(self, **kw):
            return Cfg(method=self.method, rate=self.rate, render={**self.render, **kw})

    class FakeRunner:
        spec = types.SimpleNamespace(bvh=["aabb"], reference_rate=16, width=10, height=10)
        windows = types.SimpleNamespace(pixel_ids=lambda: [0, 1])

        def render(self, *a, **k):
            return types.SimpleNamespace(image="ref")

        def prepared(self, scene, bvh):
            return "scene"

        def config(self, scene, bvh, method, rate, coverage=None, seed=0):
            return Cfg(method=method, rate=rate, render={"seed": seed})

        def release(self, scene):
            pass

    rendered, timed = [], iter(range(100))
    counters = {"node_tests_per_pixel": 40.0, "prim_tests_per_pixel": 8.0, "shadow_rays": 6,
                "shadow_node_tests": 0, "shadow_prim_tests": 24}
    monkeypatch.setattr(driver, "render", lambda cfg, scene, pixels: rendered.append(cfg) or
                        types.SimpleNamespace(image=cfg, counters=counters))
    monkeypatch.setattr(equal_error, "window_errors",
                        lambda ref, img, wins: {"rms": 1.0 + img.rate, "flip": 0.1})

    def fake_timed(cfg, scene, samples, warm_up):
        k = next(timed)  # each call slower: the median is the middle one
        return {"seconds": 10.0 + k, "phases": {"trace": 1.0 + k, "transmittance": 2.0,
                                                  "shading": 3.0 * k}}

    monkeypatch.setattr(runner_mod, "timed_frame", fake_timed)
    rows = equal_error.measure(FakeRunner(), "s", [2], repeats=3, frame_samples=8,
                               log=lambda m: None, cones=("paper", "skip"))
    assert [(r["method"], r["rate"], r["setting"]) for r in rows] == [
        *[("ray", n, "stochastic rays") for n in (1, 2, 3, 4)],
        ("cone", 2, "paper cone (rays5)"),
        ("cone", 2, "analytic + chord + mask, shadow_min_weight 0.01")]
    assert all(c.render["seed"] == equal_error.RAY_SEED for c in rendered[:4])
    assert rendered[4].render == {"seed": 0}
    assert rendered[5].render == {"seed": 0, **equal_error.CONES["skip"][1]}
    first = rows[0]  # timed calls 0, 1, 2
    assert first["seconds"] == 11.0 and first["all_seconds"] == [10.0, 11.0, 12.0]
    assert first["phases"] == {"trace": 2.0, "transmittance": 2.0, "shading": 3.0}
    md = equal_error.markdown({"command": "c", "commit": "x", "date": "d", "devices": 2,
                               "spec": "t.toml", "preset": "cpu", "repeats": 3, "rows": rows,
                               "ratios": []})
    assert "| s | stochastic rays | 1x1 | 2.000 | 0.1000 | 11.0 | 2.0 / 2.0 / 3.0 | — | — |" in md
    # work per sample: per pixel over the rate's samples, the shadow rays' over the window's
    # 2 pixels' samples, the trace's microseconds over the 10 x 10 frame's samples
    assert rows[4]["per_sample"] == {"node_tests": 10.0, "prim_tests": 2.0, "shadow_rays": 0.75,
                                     "shadow_node_tests": 0.0, "shadow_prim_tests": 3.0,
                                     "trace_us": pytest.approx((1.0 + 13) / 400 * 1e6)}
    assert "| s | stochastic rays | 1x1 | 40.0 | 8.0 | 3.00 | 12.0 | 20000.0 |" in md
    # --ray-rates: only those rays are rendered
    rendered.clear()
    few = equal_error.measure(FakeRunner(), "s", [1], repeats=1, frame_samples=8,
                              log=lambda m: None, cones=("mask16",), ray_rates=(2, 3))
    assert [(r["method"], r["rate"]) for r in few] == [("ray", 2), ("ray", 3), ("cone", 1)]
    assert rendered[2].render == {"seed": 0, **equal_error.CONES["mask16"][1]}
