"""Experiments: the ci preset of every table runs and writes its JSON and markdown; renders are
shared and cached; figures are drawn; experiment configs fail in one line."""

import json
from pathlib import Path

import numpy as np
import pytest

from hairjax import cli
from hairjax.errors import ConfigError
from hairjax.experiments import paper_numbers as paper
from hairjax.experiments import tables
from hairjax.experiments.runner import error_parts, rms_percent
from hairjax.experiments.spec import spec_from_dict
from hairjax.renderer import driver, tiles

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "experiments"
TABLES = ("table2", "table3", "table4", "table5", "table6")


class Counter:
    """Wraps driver.prepare / driver.render and counts the calls."""

    def __init__(self, mp):
        self.calls = {"prepare": 0, "render": 0}
        for name in self.calls:
            real = getattr(driver, name)

            def wrapped(*a, _real=real, _name=name, **k):
                self.calls[_name] += 1
                return _real(*a, **k)

            mp.setattr(driver, name, wrapped)


@pytest.fixture(scope="module")
def ci(tmp_path_factory):
    """All five tables at --preset ci, in table order, one results folder and one cache."""
    root = tmp_path_factory.mktemp("experiments")
    out, cache = root / "results", root / "cache"
    argv = ["experiment", *[str(CONFIGS / f"{t}.toml") for t in TABLES], "--preset", "ci",
            "--out", str(out), "--cache", str(cache), "--quiet", "--figures",
            "--figures-dir", str(root / "figures")]
    with pytest.MonkeyPatch.context() as mp:
        counter = Counter(mp)
        assert cli.main(argv) == 0
    res = {t: json.loads((out / f"{t}.json").read_text()) for t in TABLES}
    md = {t: (out / f"{t}.md").read_text() for t in TABLES}
    return {"root": root, "out": out, "cache": cache, "res": res, "md": md,
            "calls": counter.calls}


def _md_rows(text: str, first: str) -> list[list[str]]:
    """The rows of the markdown table whose header starts with ``| first |``."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"| {first} |"))
    rows = []
    for ln in lines[start:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip("|").split("|")])
    return [rows[0]] + rows[2:]


def test_every_table_states_its_preset_and_scaling(ci):
    for t in TABLES:
        res, md = ci["res"][t], ci["md"][t]
        assert res["table"] == t and res["preset"] == "ci"
        assert res["scaled"]["image"] == [512, 512] and res["scaled"]["frame"] == 512
        assert res["scaled"]["windows"]["count"] == 16 and res["git"] != "unknown"
        assert res["scaled"]["scales"] == {"straight": 0.02}
        assert res["scenes"][0]["strands"] == 200 and res["scenes"][0]["paper_strands"] == 10_000
        assert "Preset **`ci`**" in md and ("512x512 frame at full density, measured on 16 "
                                           "stratified windows of 4x4 (margin 2): 0.10%") in md
        assert f"renderer git {res['git']}" in md and res["command"] in md
        assert "| straight | straight | 200 (10,000) |" in md
        # The cache by how it was given (the command keeps the path typed), the renders' EXRs
        # relative to it: no path of this machine elsewhere.
        assert res["cache_dir"] == "the --cache folder"
        assert "taken from the cache (the --cache folder)" in md
        assert all((ci["cache"] / r["exr"]).is_file() and not Path(r["exr"]).is_absolute()
                   for r in res["renders"])


def test_table2_and_3_layout_and_values(ci):
    r2 = ci["res"]["table2"]
    (row,) = r2["rows"]
    ref = row["reference"]
    assert ref["frames"] == 2 and len(ref["seed_rms"]) == 1 and ref["mean_seconds"] > 0
    assert ref["min_seconds"] <= ref["median_seconds"] <= ref["max_seconds"]
    cones = {c["rate"]: c for c in row["cones"]}
    assert sorted(cones) == [1, 2]
    for c in cones.values():
        assert c["median_seconds"] > 0 and 0 < c["rms"] < 100
        assert 0 < c["flip"] < 1 and 0 < c["ssim"] <= 1
        assert c["equivalent"] == (c["rms"] <= 1.5)  # the paper rule, the configs' choice
    eq = row["equivalent_rate"]
    assert eq == next((r for r in (1, 2) if cones[r]["equivalent"]), None)
    assert row["rules"]["paper"]["rate"] == eq
    assert set(row["rules"]) == {"paper", "strict", "equal_error"}
    assert {p["rate"] for p in r2["points"] if p["method"] == "ray"} == {1, 2}
    head, ours, theirs = _md_rows(ci["md"]["table2"], "Scene")
    assert head[:6] == ["Scene", "", "1x1 time", "1x1 RMS", "1x1 FLIP", "1x1 SSIM"]
    assert head[10:] == ["Ref. median time", "Ref. avg time", "Ref. variation", "Equiv. rate",
                         "Speedup"]
    assert ours[:2] == ["straight", "ours"] and theirs[:2] == ["Straight", "paper"]
    assert theirs[3] == "6.45%" and theirs[7] == "2.93%" and theirs[11] == "311 s"
    assert ours[3].endswith(f"{cones[1]['rms']:.2f}%") and ours[4] == f"{cones[1]['flip']:.4f}"
    assert ("* " in ours[3] or "* " in ours[7]) == (eq is not None)
    rules = _md_rows(ci["md"]["table2"], "Scene")  # the first table; the rules' is next
    assert rules and "(a) paper: RMS against reference frame 0 <= 1.5%" in ci["md"]["table2"]
    head_r = _md_rows(ci["md"]["table2"].split("(c) equal error")[1], "Scene")[0]
    assert head_r[:3] == ["Scene", "(a) paper", "(b) strict"]
    head3, _, *more = _md_rows(ci["md"]["table3"], "Scene")
    assert head3[2:4] == ["2x2 time", "2x2 RMS"]
    # the second cone variant: its own row, its own equivalence by every rule
    (row3,) = ci["res"]["table3"]["rows"]
    v = row3["variants"]["analytic"]
    assert [c["coverage"] for c in v["cones"]] == ["analytic"] and v["cones"][0]["rate"] == 2
    assert set(v["rules"]) == {"paper", "strict", "equal_error"}
    assert v["equivalent_rate"] == (2 if v["cones"][0]["equivalent"] else None)
    (vrow,) = [r for r in more if r[1] == "ours (analytic)"]
    assert vrow[3].endswith(f"{v['cones'][0]['rms']:.2f}%")
    assert v["cones"][0]["rms"] != row3["cones"][-1]["rms"]  # a different cone, not a copy
    assert ci["res"]["table3"]["spec_sweep"] == [1, 2]


def test_times_are_the_whole_frames_estimated_from_a_strided_sample(ci):
    from hairjax.experiments import frame_time

    r2 = ci["res"]["table2"]
    recs = {r["key"]: r for r in r2["renders"]}
    for rec in recs.values():
        ft = rec["frame_time"]  # every window render is also timed on the frame's sample
        assert ft["frame_pixels"] == 512 * 512
        spp = rec["rate"] ** 2
        assert ft["sample_pixels"] == len(frame_time.sample_pixels(512, 512, rec["rate"],
                                                                   min_samples=4096))
        assert ft["sample_pixels"] * spp >= 4096
        assert ft["seconds"] == pytest.approx(
            ft["per_frame"] + (ft["sample_seconds"] - ft["per_frame"]) * 512 * 512
            / ft["sample_pixels"])
        assert rec["config"]["render"]["rate"] == rec["rate"]  # the resolved config rides along
        assert rec["timings"]["total"] > 0  # the window sample's own time, kept apart
    (row,) = r2["rows"]
    refs = [recs[k] for k in row["reference"]["keys"]]
    assert row["reference"]["mean_seconds"] == pytest.approx(
        sum(r["frame_time"]["seconds"] for r in refs) / len(refs))
    assert "Times are the whole 512x512 frame's, estimated from a render of a strided " \
        "sample" in ci["md"]["table2"]


def test_table4_shares_add_up(ci):
    (row,) = ci["res"]["table4"]["rows"]
    assert sum(row["ray_percent"].values()) == pytest.approx(100.0)
    assert sum(row["cone_percent"].values()) == pytest.approx(100.0)
    assert row["cone_rate"] in (1, 2)
    head, _, theirs = _md_rows(ci["md"]["table4"], "Scene")
    assert head[2:5] == ["Ray Shading", "Ray Light transmittance", "Ray Tracing"]
    assert theirs[2:5] == ["35.00%", "46.70%", "18.30%"]


def test_table5_bvh_memory_transfer_and_speedup(ci):
    (row,) = ci["res"]["table5"]["rows"]
    assert row["hybrid"]["bytes"] > row["aabb"]["bytes"] > 0
    assert row["hybrid"]["obb_storage"] == "derived"
    assert row["hybrid_matrix"]["obb_storage"] == "matrix"
    assert row["hybrid_matrix"]["bytes"] > row["hybrid"]["bytes"]
    assert row["aabb"]["transfer_seconds"] is None and row["hybrid"]["obb_leaves"] > 0
    for m in ("ray", "cone"):
        assert row[m]["speedup"] == pytest.approx(row[m]["aabb_seconds"] / row[m]["hybrid_seconds"])
    assert row["ray"]["rate"] == 4 and row["ray"]["frames"] == 2 and row["cone"]["rate"] == 1
    head = _md_rows(ci["md"]["table5"], "Scene")[0]
    # the paper's matrix layout leads; on the CPU backend no transfer column (it measures none)
    assert head[2:7] == ["AABB size", "Hybrid (matrix) size", "Memory (matrix)",
                         "Hybrid (derived) size", "Memory (derived)"]
    assert not any("transfer" in h or "copy" in h for h in head)


def test_table6_reduction_matches_the_per_pixel_counts(ci):
    (row,) = ci["res"]["table6"]["rows"]
    recs = {r["key"]: r for r in ci["res"]["table6"]["renders"]}
    for m in ("ray", "cone"):
        p = row[m]["prim"]
        a, h = (recs[row[m]["keys"][v]] for v in ("aabb", "hybrid"))
        assert p["aabb_per_sample"] == pytest.approx(a["prim_tests_per_sample"])
        assert p["reduction_percent"] == pytest.approx(
            100 * (1 - h["prim_tests_per_sample"] / a["prim_tests_per_sample"]))
    ours = _md_rows(ci["md"]["table6"], "Scene")[1]
    assert ours[2] == f"{row['ray']['prim']['reduction_percent']:.0f}%"
    # its header names what it renders (per BVH), not a reference it never renders
    (ref,) = [r for r in _md_rows(ci["md"]["table6"], "quantity") if r[0] == "reference"]
    assert ref[1].startswith("none rendered: per BVH, stochastic 4x4, 1 frame(s) and cone")
    (ref2,) = [r for r in _md_rows(ci["md"]["table2"], "quantity") if r[0] == "reference"]
    assert ref2[1].startswith("stochastic ")


def test_renders_only_what_each_table_needs(ci):
    counts = {t: ci["res"][t]["counts"] for t in TABLES}
    # table2: two reference frames, the two cone rates, two ray points, an AABB BVH only
    assert counts["table2"] == {"rendered": 6, "cached": 0, "prepared": 1}
    assert {r["bvh"] for r in ci["res"]["table2"]["renders"]} == {"aabb"}
    # table3 and 4 search the same renders, table3 adds its second cone variant (analytic at
    # its one rate); table6 uses table5's
    assert counts["table3"] == {"rendered": 1, "cached": 4, "prepared": 1}
    for t in ("table4", "table6"):
        assert counts[t]["rendered"] == 0 and counts[t]["prepared"] == 0
    # table5: the hybrid ray frames and the hybrid cone; the BVHs (the hybrid in both OBB
    # layouts) built for their sizes
    assert counts["table5"] == {"rendered": 3, "cached": 3, "prepared": 3}
    # and --figures: Figure 1's whole frame of the scene at its cone rate, and the detail
    # sheet's centred crop of the frame (a window sample is no contiguous image) at both cone
    # rates and the reference, each a scene of its own prepared
    # table3's analytic variant (one more scene prepared); each of the 10 window renders also
    # renders the frame's strided sample for its time, and the reference's frame 0 a discarded
    # warm-up before it; Figures 9-10's centred crop, per BVH (two more scenes) and tracer
    assert ci["calls"] == {"prepare": 6 + 1 + 2, "render": 13 + 1 + 10 + 1 + 4}


def test_rerun_takes_every_render_from_the_cache(ci, monkeypatch, tmp_path, capsys):
    counter = Counter(monkeypatch)
    code = cli.main(["experiment", str(CONFIGS / "table2.toml"), "--preset", "ci", "--out",
                     str(tmp_path), "--cache", str(ci["cache"]), "--quiet"])
    assert code == 0 and counter.calls == {"prepare": 0, "render": 0}
    again = json.loads((tmp_path / "table2.json").read_text())
    assert again["counts"] == {"rendered": 0, "cached": 6, "prepared": 0}
    assert again["rows"][0]["cones"] == ci["res"]["table2"]["rows"][0]["cones"]
    assert again["rows"][0]["rules"] == ci["res"]["table2"]["rows"][0]["rules"]
    assert "0 rendered, 6 cached" in capsys.readouterr().out


def test_results_name_the_render_cache_by_where_it_is_found(monkeypatch, tmp_path):
    from hairjax.experiments.cache import cache_label, default_cache_dir

    monkeypatch.delenv("HAIRJAX_EXPERIMENT_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_label(default_cache_dir()) == "$XDG_CACHE_HOME/hairjax/experiments"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_label(default_cache_dir()) == "~/.cache/hairjax/experiments"
    monkeypatch.setenv("HAIRJAX_EXPERIMENT_CACHE", str(tmp_path / "c"))
    assert cache_label(tmp_path / "c") == "$HAIRJAX_EXPERIMENT_CACHE"
    assert cache_label(tmp_path / "elsewhere") == "the --cache folder"
    assert cache_label(Path("renders")) == "renders"


def test_figures_are_written(ci):
    names = {p.name for p in (ci["root"] / "figures").iterdir()}
    for stem in ("fig6_rms_vs_rate", "fig7_speedup_vs_spp", "fig8_speedup_at_equivalence",
                 "error_vs_time", "fig10_tests", "detail_straight", "fig1_scenes"):
        assert {f"{stem}.png", f"{stem}.pdf"} <= names, stem
    assert "fig9_tests.png" not in names  # no Figure-9 scene in the ci preset


def _one_line_error(capsys, argv, *needles):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert err.startswith("hairjax: error: ") and "Traceback" not in err
    for n in needles:
        assert n in err, err
    return err


@pytest.mark.parametrize("text, needles", [
    ('table = "table2"\nrate = [1]\n', ["rate: unknown key", "did you mean rates?"]),
    ('table = "table2"\n[presets.ci]\nscenes = ["nope"]\n', ['presets.ci.scenes = ["nope"]']),
    ('table = "table2"\n[presets.ci]\nrates = [0]\n', ["presets.ci.rates = [0]", "1..8"]),
    ('table = "table2"\n[presets.ci]\ntable = "table3"\n', ["presets.ci.table: unknown key"]),
    ('table = "table5"\nbvh = ["aabb"]\n[presets.ci]\n', ['bvh = ["aabb"]', "compares both"]),
    ('table = "table9"\n[presets.ci]\n', ['table = "table9"']),
    ('scenes = ["curly"]\n', ["table: required"]),
    ('table = "table2"\n[presets.gpu]\n', ["presets.gpu: unknown key"]),
    ('table = "table2"\n[presets.cpu]\n', ["--preset ci: no [presets.ci] (has cpu)"]),
])
def test_config_errors_are_one_line(capsys, tmp_path, text, needles):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    _one_line_error(capsys, ["experiment", str(path), "--preset", "ci", "--out",
                             str(tmp_path / "out"), "--cache", str(tmp_path / "c"), "--quiet"],
                    str(path), *needles)
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


def test_no_config_is_an_error(capsys):
    _one_line_error(capsys, ["experiment"], "give at least one CONFIG")


def test_shipped_configs_and_presets_validate():
    for t in TABLES:
        for preset in ("ci", "cpu", "paper"):
            spec = spec_from_dict(_toml(CONFIGS / f"{t}.toml"), preset, t)
            assert spec.table == t
        paper_spec = spec_from_dict(_toml(CONFIGS / f"{t}.toml"), "paper", t)
        assert (paper_spec.width, paper_spec.height, paper_spec.frame) == (1024, 1024, 0)
        assert paper_spec.scale == 1.0 and not paper_spec.scales
        if t in ("table2", "table3", "table4"):
            assert paper_spec.reference_rate == 16 and paper_spec.repeats == 10


def _toml(path):
    import tomllib

    return tomllib.loads(Path(path).read_text())


def test_preset_overrides_and_defaults():
    raw = {"table": "table3", "rates": [5, 6], "presets": {"ci": {"rates": [2], "scale": 0.5}}}
    top, ci = spec_from_dict(raw), spec_from_dict(raw, "ci")
    assert top.rates == (5, 6) and top.sweep_rates == (1, 2, 3, 4, 5, 6) and top.scale == 1.0
    assert ci.rates == (2,) and ci.sweep_rates == (1, 2) and ci.scale_of("curly") == 0.5
    with pytest.raises(ConfigError, match=r"presets.ci.scale = 2: must be a finite number"):
        spec_from_dict({"table": "table2", "presets": {"ci": {"scale": 2}}}, "ci")


def test_error_parts_tell_bias_from_noise():
    rng = np.random.default_rng(3)
    img = np.full((64, 64, 3), 0.5)
    noisy = img + rng.normal(0, 0.05, img.shape)  # zero-mean noise: RMS ~5%, low-pass small
    darker = img - 0.02  # a uniform bias: RMS = low-pass = 2%, mean -2 per channel
    n, d = error_parts(noisy, img), error_parts(darker, img)
    assert rms_percent(noisy, img) == pytest.approx(5.0, rel=0.05)
    # white noise keeps ~1 / (2 sqrt(pi) sigma) ~ 7% of its RMS through the blur
    assert n["lowpass"] < 0.15 * rms_percent(noisy, img)
    assert max(abs(m) for m in n["mean"]) < 0.3
    assert d["lowpass"] == pytest.approx(2.0, rel=1e-6)
    np.testing.assert_allclose(d["mean"], [-2.0] * 3, rtol=1e-9)
    # a bias in one half only: the low-pass keeps it (the blur spreads only the edge)
    half = img.copy()
    half[:, :32] += 0.04
    h = error_parts(half, img)
    assert rms_percent(half, img) * 0.9 < h["lowpass"] <= rms_percent(half, img)
    np.testing.assert_allclose(h["mean"], [2.0] * 3, rtol=1e-9)


def test_rms_percent_clips_to_unit_range():
    a = np.zeros((4, 4, 3), np.float32)
    assert rms_percent(a, a + 0.5) == pytest.approx(50.0)
    assert rms_percent(a - 3.0, a + 7.0) == pytest.approx(100.0)  # clipped to 0 and 1
    b = a.copy()
    b[0, 0, 0] = 1.0
    assert rms_percent(a, b) == pytest.approx(100 * np.sqrt(1 / 48))


def test_lowest_equivalent_renders_upward_and_stops(monkeypatch):
    asked = []

    def point(run, scene, bvh, rate, ref, coverage=None):
        asked.append(rate)
        return {"rate": rate, "equivalent": rate >= 3}

    monkeypatch.setattr(tables, "cone_point", point)
    known = {5: {"rate": 5, "equivalent": True}}
    assert tables.lowest_equivalent(None, "s", "aabb", {}, (5, 1, 2, 3, 4), known) == 3
    assert asked == [1, 2, 3] and sorted(known) == [1, 2, 3, 5]
    asked.clear()
    assert tables.lowest_equivalent(None, "s", "aabb", {}, (1, 2), {}) is None
    assert asked == [1, 2]


def test_paper_numbers_match_the_text():
    assert paper.speedup_at_equivalence("Natural") == pytest.approx(562 / 140)
    assert min(paper.speedup_at_equivalence(r) for r in paper.ROWS) == pytest.approx(716 / 426)
    # the paper: "speedups ranging from 1.68 up to 4.01"
    assert [round(paper.speedup_at_equivalence(r), 2) for r in ("Dark Straight", "Natural")] == [
        1.68, 4.01]
    for row in paper.ROWS:
        assert sum(paper.PHASES_RAY[row]) == pytest.approx(100, abs=0.02)
        assert sum(paper.PHASES_CONE[row]) == pytest.approx(100, abs=0.02)
    # "an average intersection test reduction of 63% for the ray tracing ... and 53% for cone"
    ray, cone = zip(*paper.TEST_REDUCTION.values())
    assert round(sum(ray) / 6) == 63 and round(sum(cone) / 6) == 53


def test_docs_experiments_md_is_generated_from_the_current_spec():
    from hairjax.experiments.spec import DOC_COMMAND, experiments_doc

    root = Path(__file__).resolve().parents[1]
    doc = (root / "docs" / "experiments.md").read_text()
    assert doc == experiments_doc(), f"docs/experiments.md is stale: run {DOC_COMMAND}"
    assert "docs/experiments.md" in (root / "README.md").read_text()


def test_renders_of_a_method_share_the_tile_of_its_highest_rate_where_little_is_padding():
    # so that its rates share compiled passes (tests/test_compile_cache.py), without padding
    # that would show in a small render's time unless the spec asks for it
    from hairjax.experiments.cache import RenderCache, render_key
    from hairjax.experiments.runner import PAD_LIMIT, Runner

    raw = _toml(CONFIGS / "table2.toml")
    raw["presets"]["cpu"]["share_tiles"] = False
    spec = spec_from_dict(raw, "cpu", "table2")
    run = Runner(spec, RenderCache("/nonexistent", read=False))
    px = run.rendered_pixels
    cone = px * max(spec.sweep_rates) ** 2
    sizes = {r: run.config("straight", "aabb", "cone", r).render.tile_samples for r in (1, 4, 6)}
    assert sizes == {1: 0, 4: 0, 6: cone}  # 4x4 would be 56% padding in the 6x6's tile
    assert 16 < 36 * (1 - PAD_LIMIT)
    ref = run.config("straight", "aabb", "ray", spec.reference_rate).render.tile_samples
    # the reference takes its own top-rate tile, here capped by the memory budget
    assert ref == min(px * spec.reference_rate ** 2, tiles.MAX_TILE_SAMPLES) > 0
    raw["presets"]["cpu"]["share_tiles"] = True
    shared = Runner(spec_from_dict(raw, "cpu", "table2"), RenderCache("/nonexistent"))
    assert {shared.config("straight", "aabb", "cone", r).render.tile_samples
            for r in (1, 2, 3, 4, 5, 6)} == {cone}
    # The tiling is not part of a render's cache key: another table's tiles share its renders.
    one = shared.config("straight", "aabb", "cone", 1)
    assert render_key(one.with_render(tile_samples=0), 0) == render_key(one, 0)
    assert render_key(one.with_render(rate=2), 0) != render_key(one, 0)


def test_table4_shadow_option_compares_the_same_render_with_other_shadows():
    """``shadow_option``: per method, the option's shares and transmittance speedup over the
    first option's render of the same method and rate, and its error against that render."""
    from types import SimpleNamespace

    from hairjax.experiments import markdown

    def frame(trans, value):
        return SimpleNamespace(phases={"shading": 1.0, "transmittance": trans, "trace": 2.0},
                               seconds=3.0 + trans, image=np.full((4, 4, 3), value))

    asked = []

    class Fake:
        spec = SimpleNamespace(reference_rate=16, timing_repeats=2)
        windows = None

        def frames(self, scene, bvh, method, rate, count, coverage=None, shadows=None):
            asked.append((method, rate, count, shadows))
            if shadows is None:
                return [frame(8.0, 0.5) for _ in range(count)]
            return [frame(2.0, 0.48) for _ in range(count)]

    got = tables.shadow_option(Fake(), "s", "aabb", 3, "avsm")
    assert asked == [("ray", 16, 1, None), ("ray", 16, 1, "avsm"), ("cone", 3, 2, None),
                     ("cone", 3, 2, "avsm")]
    for method, rate in (("ray", 16), ("cone", 3)):
        m = got[method]
        assert m["rate"] == rate
        assert m["transmittance_speedup"] == pytest.approx(4.0)
        assert m["percent"] == pytest.approx({"shading": 20.0, "transmittance": 40.0,
                                              "trace": 40.0})
        assert m["rms_vs_base"] == pytest.approx(2.0)
    row = {"scene": "s", "shadow_options": {"avsm": got}}
    text = markdown.shadow_options({"rows": [row]}, ["rays", "avsm"])
    lines = [ln for ln in text.splitlines() if ln.startswith("| s |")]
    assert lines[0].startswith("| s | ray 16x16 | rays | 9.09% | 72.73% | 18.18% | 8 s | 1 |")
    assert lines[1].startswith("| s | ray 16x16 | avsm | 20.00% | 40.00% | 40.00% | 2 s | 4.00x "
                               "| 2.00% |")
    assert len(lines) == 4


def test_the_ray_fingerprint_ignores_code_no_ray_render_runs(monkeypatch, tmp_path):
    """The references stay cached across edits of cone-only modules and of the gradient path;
    any other renderer module changes both fingerprints, a non-renderer one neither."""
    from hairjax.experiments import cache

    for rel in ("renderer/raytrace.py", "renderer/mask.py", "geometry/coverage.py",
                "diff/bias.py", "bench/cone.py", "provenance.py"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x = 1\n")
    monkeypatch.setattr(cache, "_PACKAGE", tmp_path)

    def prints():
        cache.code_fingerprint.cache_clear()
        return cache.code_fingerprint("ray"), cache.code_fingerprint("cone")

    try:
        ray0, cone0 = prints()
        for rel in ("renderer/mask.py", "geometry/coverage.py"):
            (tmp_path / rel).write_text("x = 2\n")
            ray, cone = prints()
            assert ray == ray0 and cone != cone0, rel
            cone0 = cone
        for rel in ("diff/bias.py", "bench/cone.py", "provenance.py"):
            (tmp_path / rel).write_text("x = 2\n")
            assert prints() == (ray0, cone0), rel
        (tmp_path / "renderer/raytrace.py").write_text("x = 2\n")
        ray, cone = prints()
        assert ray != ray0 and cone != cone0
    finally:
        cache.code_fingerprint.cache_clear()

