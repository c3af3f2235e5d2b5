"""hairjax.renderer.output: EXR/PNG/JSON contents, and all-or-nothing writes."""

import json
import os
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from hairjax.renderer import output
from hairjax.renderer.output import read_exr, srgb_encode, write_outputs


def _image(h=5, w=7, seed=0):
    rgb = np.random.default_rng(seed).random((h, w, 3), dtype=np.float32) * 2.0  # some > 1
    rgb[0, 0] = [0.5, 0.0, 1.0]
    return rgb


META = {"timings": {"total": np.float64(1.5), "trace": np.float32(0.25)}, "count": np.int64(3),
        "arr": np.arange(3), "flag": np.bool_(True), "nested": [(1, 2.0), {"x": None}]}


def test_round_trip(tmp_path):
    rgb = _image()
    extra = {"node_tests": np.arange(35, dtype=np.float32).reshape(5, 7)}
    paths = write_outputs(tmp_path, "img", rgb, META, extra)
    assert paths == {e: str(tmp_path / f"img.{e}") for e in ("exr", "png", "json")}
    back = read_exr(paths["exr"])
    assert back.dtype == np.float32 and back.shape == rgb.shape
    np.testing.assert_array_equal(back, rgb)  # bit-exact float32
    import OpenEXR
    ch = OpenEXR.File(paths["exr"], separate_channels=True).channels()
    np.testing.assert_array_equal(ch["node_tests"].pixels, extra["node_tests"])

    png = matplotlib.image.imread(paths["png"])  # float in [0, 1] for PNG
    assert png.shape[:2] == (5, 7) and png.shape[2] in (3, 4)
    png8 = np.round(png[..., :3] * 255).astype(np.uint8)
    assert tuple(png8[0, 0]) == (188, 0, 255)  # sRGB(0.5) = 0.7354 -> 188
    np.testing.assert_array_equal(png8, np.round(srgb_encode(rgb) * 255).astype(np.uint8))

    meta = json.loads(Path(paths["json"]).read_text())
    assert meta == {"timings": {"total": 1.5, "trace": 0.25}, "count": 3, "arr": [0, 1, 2],
                    "flag": True, "nested": [[1, 2.0], {"x": None}]}
    assert sorted(os.listdir(tmp_path)) == ["img.exr", "img.json", "img.png"]


def test_srgb_encode():
    np.testing.assert_allclose(srgb_encode([0.0, 0.0031308, 0.5, 1.0, 2.0, -1.0, np.nan]),
                               [0.0, 0.04045, 0.735357, 1.0, 1.0, 0.0, 0.0], atol=1e-5)


def test_nan_in_meta_becomes_null(tmp_path):
    meta = {"a": float("nan"), "b": [np.float32(np.inf), -np.inf], "c": np.array([1.0, np.nan])}
    paths = write_outputs(tmp_path, "n", np.zeros((2, 2, 3), np.float32), meta)
    text = Path(paths["json"]).read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, None], "c": [1.0, None]}


def test_bad_meta_is_a_clear_error_and_writes_nothing(tmp_path):
    with pytest.raises(TypeError, match=r"meta\.obj: cannot write a value of type object"):
        write_outputs(tmp_path, "x", np.zeros((2, 2, 3), np.float32), {"obj": object()})
    assert os.listdir(tmp_path) == []


def _boom(*a, **k):
    raise RuntimeError("disk on fire")


def _boom_os(*a, **k):
    raise OSError("no hard links here")


def _interrupt(*a, **k):
    raise KeyboardInterrupt


@pytest.mark.parametrize("writer", ["_write_exr", "_write_png", "_write_json"])
@pytest.mark.parametrize("exc", [_boom, _interrupt])
def test_failure_mid_write_leaves_nothing(tmp_path, monkeypatch, writer, exc):
    monkeypatch.setattr(output, writer, exc)
    with pytest.raises((RuntimeError, KeyboardInterrupt)):
        write_outputs(tmp_path, "img", _image(), META)
    assert os.listdir(tmp_path) == []  # no NAME.* and no temporary files


@pytest.mark.parametrize("fail_at", [0, 1, 2])
@pytest.mark.parametrize("existing", [False, True, "no-hard-links"])
def test_failure_while_replacing_restores(tmp_path, monkeypatch, fail_at, existing):
    if existing == "no-hard-links":  # backups by copy instead
        monkeypatch.setattr(output.os, "link", _boom_os)
    if existing:
        old = write_outputs(tmp_path, "img", _image(seed=1), {"old": True})
        before = {p: Path(p).read_bytes() for p in old.values()}
    real, calls = os.replace, []

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == fail_at + 1:
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(output.os, "replace", flaky)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(tmp_path, "img", _image(seed=2), {"new": True})
    monkeypatch.setattr(output.os, "replace", real)
    if existing:
        assert sorted(os.listdir(tmp_path)) == ["img.exr", "img.json", "img.png"]
        assert {p: Path(p).read_bytes() for p in before} == before  # the old outputs, intact
    else:
        assert os.listdir(tmp_path) == []


def test_overwrite_and_bad_arguments(tmp_path):
    write_outputs(tmp_path, "img", _image(seed=1), {"v": 1})
    paths = write_outputs(tmp_path, "img", _image(seed=2), {"v": 2})
    np.testing.assert_array_equal(read_exr(paths["exr"]), _image(seed=2))
    assert json.loads(Path(paths["json"]).read_text()) == {"v": 2}
    assert sorted(os.listdir(tmp_path)) == ["img.exr", "img.json", "img.png"]
    for rgb, extra, name in [(np.zeros((2, 2)), None, "a"), (np.zeros((2, 2, 3)), {"R": 0}, "a"),
                             (np.zeros((2, 2, 3)), {"z": np.zeros((3, 2))}, "a"),
                             (np.zeros((2, 2, 3)), None, "../a")]:
        with pytest.raises(ValueError):
            write_outputs(tmp_path / "sub", name, rgb, {}, extra)
    assert not (tmp_path / "sub").exists()
