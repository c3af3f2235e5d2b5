"""hairjax.peer without Mitsuba: linearcurve export, scene dict, coverage statistics."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from hairjax import peer
from hairjax.bench import cone as bench_cone
from hairjax.bench import peer as bench_peer
from hairjax.camera import make_camera
from hairjax.config import DEFAULT_LIGHTS, load_config
from hairjax.hair import Hair, segments_of

ROOT = Path(__file__).resolve().parents[1]


def _hair(thickness=True):
    # strands of 3, 1 (no segment: left out) and 2 points
    pts = np.array([[0, 0, 0], [0, 0, 1], [0.1, 0, 2], [5, 5, 5], [1, 2, 3], [1.5, 2, 3.25]],
                   np.float32)
    offsets = np.array([0, 3, 4, 6], np.int64)
    th = np.array([0.1, 0.2, 0.3, 0.4, 0.05, 0.15], np.float32) if thickness else None
    return Hair(points=pts, strand_offsets=offsets, thickness=th, default_thickness=0.25)


def test_round_trip_points_radii_and_strand_breaks(tmp_path):
    hair = _hair()
    path = tmp_path / "c.txt"
    peer.write_curves(path, hair, 0.4)
    text = path.read_text()
    assert "\n\n" in text and not text.startswith("\n") and not text.endswith("\n\n")
    strands = peer.parse_curves(text)
    assert [len(s) for s in strands] == [3, 2]  # the one-point strand has no curve
    np.testing.assert_array_equal(strands[0][:, :3], hair.points[0:3])  # exact (%.9g)
    np.testing.assert_array_equal(strands[1][:, :3], hair.points[4:6])
    np.testing.assert_allclose(strands[0][:, 3], 0.4 * hair.thickness[0:3], rtol=1e-7)
    np.testing.assert_allclose(strands[1][:, 3], 0.4 * hair.thickness[4:6], rtol=1e-7)
    # hairjax's segment radius is the mean of the two end radii Mitsuba interpolates between
    seg = segments_of(hair, 0.4)
    ends = np.concatenate([s[:, 3] for s in strands])
    pairs = [(0, 1), (1, 2), (3, 4)]
    np.testing.assert_allclose(seg.radius, [0.5 * (ends[a] + ends[b]) for a, b in pairs],
                               rtol=1e-6)
    assert len(strands[0]) + len(strands[1]) - 2 == seg.count


def test_default_thickness_radius():
    strands = peer.parse_curves(peer.curve_text(_hair(thickness=False), 0.5))
    for s in strands:
        np.testing.assert_allclose(s[:, 3], 0.125)


def test_parse_rejects_bad_lines():
    with pytest.raises(ValueError):
        peer.parse_curves("1 2 3\n")


class _FakeTransform:
    def look_at(self, origin, target, up):
        return {"origin": origin, "target": target, "up": up}


class _FakeMi:
    ScalarTransform4f = _FakeTransform


def test_scene_dict_matches_camera_and_lights():
    cam = make_camera([0, -10, 1], [0, 0, 1], [0, 0, 1], 30.0, 64, 32)
    d = peer.scene_dict(_FakeMi, "h.txt", cam, DEFAULT_LIGHTS, 16)
    s = d["sensor"]
    assert (s["fov"], s["fov_axis"]) == (30.0, "y")  # hairjax's fov is vertical
    assert (s["film"]["width"], s["film"]["height"]) == (64, 32)
    assert s["film"]["pixel_format"] == "rgba" and s["film"]["rfilter"]["type"] == "box"
    assert s["sampler"] == {"type": "independent", "sample_count": 16}
    assert d["integrator"]["type"] == "direct"
    assert d["hair"]["type"] == "linearcurve" and d["hair"]["bsdf"]["type"] == "diffuse"
    np.testing.assert_allclose(s["to_world"]["origin"], [0, -10, 1])
    for i, lc in enumerate(DEFAULT_LIGHTS):
        e = d[f"light{i}"]
        v = np.asarray(lc.direction) / np.linalg.norm(lc.direction)
        np.testing.assert_allclose(e["direction"], v)
        np.testing.assert_allclose(e["irradiance"]["value"], [lc.intensity] * 3)


def test_straight_real_is_peer_view():
    cfg = load_config(ROOT / "configs" / "scenes" / "straight_real.toml")
    c = cfg.camera
    assert c.position == (-0.7984524, 145.086549, 20.484703)
    assert c.target == (-0.7984524, -4.913451, 20.484703)
    assert (c.up, c.fov, c.auto) == ((0.0, 0.0, 1.0), 40.0, False)
    assert cfg.image.width == cfg.image.height  # a square image: the same fov along x and y
    assert cfg.scene.radius_factor == 0.5
    assert [(lc.direction, lc.intensity) for lc in cfg.lights] == [
        ((-0.4, -0.8, -0.45), 3.0), ((0.7, -0.6, 0.1), 1.0)]


def test_coverage_stats():
    a = np.zeros((4, 4))
    b = np.zeros((4, 4))
    a[:2] = 1.0
    b[1:3] = 0.8
    s = peer.coverage_stats(a, b)
    assert s["iou"] == pytest.approx(4 / 12)
    assert s["mean_abs_diff"] == pytest.approx((4 * 1.0 + 4 * 0.2 + 4 * 0.8) / 16)
    assert peer.coverage_stats(a, a)["iou"] == 1.0
    assert peer.coverage_stats(np.zeros(3), np.zeros(3))["iou"] == 1.0


def test_cap_estimate_straight_strand():
    pts = np.array([[0, 0, z] for z in range(11)], np.float32)
    hair = Hair(points=pts, strand_offsets=np.array([0, 11]), default_thickness=0.2)
    c = peer.cap_estimate(hair, 0.5)  # r = 0.1, length 10
    assert c["end_caps"] == pytest.approx(np.pi * 0.01 / (2 * 0.1 * 10), rel=1e-6)
    assert c["joints"] == pytest.approx(0.0, abs=1e-9) and c["mean_bend_deg"] < 1e-3


def test_missing_mitsuba_is_one_line(monkeypatch):
    monkeypatch.setenv(peer.LLVM_ENV, "/nonexistent/libLLVM.so")  # restored afterwards
    for name in ("mitsuba", "drjit"):  # their import raises ImportError
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(peer.PeerMissing) as e:
        peer.import_mitsuba()
    assert "\n" not in str(e.value) and "pip install" in str(e.value)


def test_mitsuba_image_orientation_matches_hairjax_camera(tmp_path):
    """Where Mitsuba draws a strand is where hairjax's camera projects it (no flip, same fov).

    Needs the peer extra (scalar_rgb: no LLVM); skipped without it."""
    pytest.importorskip("mitsuba")
    mi, _ = peer.import_mitsuba()
    peer.set_variant(mi, "scalar_rgb")
    # one vertical strand at upper right of the view, one at lower left; an eye off-axis
    pts = np.array([[2.0, 0, 1.0], [2.0, 0, 3.0], [-2.5, 0.5, -2.0], [-2.5, 0.5, -1.0]],
                   np.float32)
    hair = Hair(points=pts, strand_offsets=np.array([0, 2, 4]), default_thickness=0.6)
    peer.write_curves(tmp_path / "c.txt", hair, 0.5)
    cam = make_camera([0.3, -12.0, 0.4], [0.0, 0.0, 0.0], [0, 0, 1], 35.0, 48, 40)
    sc = mi.load_dict(peer.scene_dict(mi, tmp_path / "c.txt", cam, DEFAULT_LIGHTS, 4))
    alpha = np.array(mi.render(sc, spp=4, seed=0))[..., 3]

    def project(p):
        d = p - cam.position
        z = d @ cam.forward
        col = (d @ cam.right / z / cam.tan_half_x + 1.0) / 2.0 * cam.width
        row = (1.0 - d @ cam.up / z / cam.tan_half_y) / 2.0 * cam.height
        return col, row

    for a, b in ((0, 1), (2, 3)):
        c0, r0 = project(pts[a])
        c1, r1 = project(pts[b])
        box = alpha[int(min(r0, r1)) + 1:int(max(r0, r1)) - 1, :]
        cols = np.flatnonzero(box.max(axis=0) > 0.5)
        assert cols.size and abs(cols.mean() + 0.5 - 0.5 * (c0 + c1)) < 1.0


def test_bench_peer_cone_set_rows_take_validated_render_settings(capsys):
    cfg = load_config(ROOT / "configs" / "default.toml")
    c = bench_peer.cone_config(cfg, 2, "coverage=analytic, shadows=volume,fragments=32")
    r = c.render
    assert (r.method, r.rate, r.coverage, r.shadows, r.fragments) == ("cone", 2, "analytic",
                                                                       "volume", 32)
    assert c.scene == cfg.scene and c.camera == cfg.camera
    assert bench_peer.cone_config(cfg, 3, "").render == cfg.with_render(method="cone",
                                                                         rate=3).render
    # A bad setting fails before any rendering (or Mitsuba import), one line, exit 2.
    assert bench_peer.main(["--cone-set", "coverag=analytic"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "render.coverag: unknown key" in err


def test_bench_cone_tuned_settings_are_validated_before_any_render(capsys, monkeypatch):
    cfg = load_config(ROOT / "configs" / "default.toml")
    tuned = bench_cone.tuned_overrides(cfg, "cutoff=exact, fragments=32,shadow_min_weight=0.01")
    assert tuned == {"cutoff": "exact", "fragments": 32, "shadow_min_weight": 0.01}
    assert bench_cone.tuned_overrides(cfg, "") == {}
    # a typo is one line and exit 2, not a traceback after the references' minutes
    monkeypatch.setattr(bench_cone, "prepare", lambda *_: pytest.fail("rendered before validating"))
    assert bench_cone.main(["--quick", "--tuned", "fragmnts=32"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "render.fragmnts: unknown key" in err


def test_bench_peer_notes_rays5_rows_that_drop_most_hair():
    def stats(mine, theirs):
        return {"iou": 0.0, "mean_abs_diff": 0.0, "mean_alpha_a": mine, "mean_alpha_b": theirs}

    rows = [("hairjax ray 4x4", stats(0.01, 0.2)),  # not a cone row: never noted
            ("hairjax cone rays5 2x2", stats(0.021, 0.200)),
            ("hairjax cone analytic 2x2", stats(0.05, 0.2))]
    (line,) = bench_peer.dropped_hair_notes(rows)
    assert line.startswith("note: hairjax cone rays5 2x2 covers 0.021 of the image against "
                           "Mitsuba's 0.200") and "coverage rule" in line
    # At half Mitsuba's coverage or more (the 512x512 check: 0.99 IoU) nothing is printed.
    assert bench_peer.dropped_hair_notes([("hairjax cone rays5 2x2", stats(0.1, 0.2))]) == []
