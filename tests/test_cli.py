"""The CLI: `hairjax info` on files, scenes and configs; one-line errors; exit codes."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hairjax import cli, runtime
from hairjax.errors import ConfigError
from hairjax.hair import Hair

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "hair" / "straight.hair"
REAL = Path(os.environ["HAIRJAX_DATA"]) / "straight.hair" if "HAIRJAX_DATA" in os.environ else REAL


def small_hair() -> Hair:
    """Two strands of 3 and 4 points, per-point thickness, no colours or transparency."""
    pts = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2], [1, 0, 0], [1, 1, 0], [1, 2, 0], [1, 3, 0]],
                   np.float32)
    return Hair(points=pts, strand_offsets=np.array([0, 3, 7], np.int64),
                thickness=np.linspace(0.1, 0.2, 7).astype(np.float32), default_transparency=0.25,
                default_color=(0.5, 0.4, 0.3), info="two strands")


@pytest.fixture
def hair_path(tmp_path):
    from hairjax.hairfile import write_hair
    p = tmp_path / "small.hair"
    write_hair(p, small_hair())
    return p


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code, out, err):
    assert code == 2 and out == ""
    assert err.startswith("hairjax: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


def test_info_json_on_a_small_file(capsys, hair_path):
    code, out, err = run(capsys, "info", hair_path, "--json")
    assert code == 0 and err == ""
    rec = json.loads(out)  # exactly one JSON object
    assert (rec["strands"], rec["points"], rec["segments"]) == (2, 7, 5)
    assert rec["bbox"] == {"lo": [0.0, 0.0, 0.0], "hi": [1.0, 3.0, 2.0]}
    assert rec["arrays"]["points"] == {"present": True, "dtype": "float32", "shape": [7, 3],
                                       "bytes": 84}
    assert rec["arrays"]["thickness"]["present"] is True
    assert rec["arrays"]["colors"] == {"present": False, "default": pytest.approx([0.5, 0.4, 0.3])}
    assert rec["arrays"]["transparency"] == {"present": False, "default": 0.25}
    assert rec["bytes"] == 84 + 28 + 24  # points, thickness, strand offsets
    assert rec["kind"] == "file" and rec["info"] == "two strands"


def test_info_text_on_a_small_file(capsys, hair_path):
    code, out, _ = run(capsys, "info", hair_path)
    assert code == 0
    for line in ("strands   2", "points    7", "segments  5", "colors         absent"):
        assert line in out, out
    assert "thickness      float32 (7,)" in out


def test_info_with_scale_subsamples_a_file(capsys, hair_path):
    code, out, _ = run(capsys, "info", hair_path, "--scale", "0.5", "--json")
    assert code == 0 and json.loads(out)["strands"] == 1


def test_info_on_a_procedural_scene(capsys):
    code, out, _ = run(capsys, "info", "straight", "--scale", "0.01", "--seed", "3", "--json")
    rec = json.loads(out)
    assert code == 0 and rec["kind"] == "procedural" and rec["procedural"] == "straight"
    assert rec["strands"] == 100 and rec["segments"] == rec["points"] - rec["strands"]
    assert rec["seed"] == 3 and set(rec) >= {"strands", "points", "segments", "bbox", "arrays",
                                             "bytes"}


def test_info_on_a_config_uses_its_scene(capsys, tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[scene]\nprocedural = "wavy_thin"\nscale = 0.002\n')
    code, out, _ = run(capsys, "info", p, "--json")
    rec = json.loads(out)
    assert code == 0 and rec["kind"] == "config" and rec["procedural"] == "wavy_thin"
    assert rec["strands"] == 20


@pytest.mark.skipif(not REAL.is_file(), reason="shared straight.hair not available")
def test_info_on_the_real_straight_hair(capsys):
    code, out, _ = run(capsys, "info", REAL, "--json")
    rec = json.loads(out)
    assert code == 0
    assert (rec["strands"], rec["points"], rec["segments"]) == (10000, 160000, 150000)


def test_bad_hair_file_is_one_line_exit_2(capsys, tmp_path):
    p = tmp_path / "bad.hair"
    p.write_bytes(b"HAIX" + bytes(200))
    err = one_line_error(*run(capsys, "info", p))
    assert "bad.hair" in err


def test_missing_source_and_bad_config_are_one_line(capsys, tmp_path):
    err = one_line_error(*run(capsys, "info", "no_such_scene"))
    assert "no_such_scene" in err and "straight" in err
    one_line_error(*run(capsys, "info", tmp_path / "missing.toml"))
    p = tmp_path / "c.toml"
    p.write_text("[render]\nrate = 0\n")
    err = one_line_error(*run(capsys, "info", p))
    assert "render.rate = 0" in err
    err = one_line_error(*run(capsys, "info", "straight", "--scale", "0"))
    assert "scene.scale = 0.0" in err


def test_unknown_subcommand_and_missing_argument_exit_2(capsys):
    for argv in (["frobnicate"], [], ["info"]):
        with pytest.raises(SystemExit) as e:
            cli.main(argv)
        assert e.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_keyboard_interrupt_exits_130(capsys, monkeypatch):
    def interrupted(args):
        raise KeyboardInterrupt

    info = cli.COMMANDS["info"]
    monkeypatch.setitem(cli.COMMANDS, "info", cli.Command("info", "x", info.configure, interrupted))
    code, out, err = run(capsys, "info", "straight")
    assert code == 130 and out == "" and err == "hairjax: interrupted\n"


def test_commands_table_drives_the_parser():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == set(cli.COMMANDS)


@pytest.mark.skipif(shutil.which("hairjax") is None, reason="console script not installed")
def test_installed_console_script(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[scene]\nscale = 0.001\n[render]\nrate = 99\n")  # bad rate: exit 2
    bad = subprocess.run(["hairjax", "info", str(p)], capture_output=True, text=True,
                         timeout=120, check=False)
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.startswith("hairjax: error: ") and bad.stderr.count("\n") == 1
    good = subprocess.run(["hairjax", "info", "straight", "--scale", "0.001", "--json"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert good.returncode == 0, good.stderr
    assert json.loads(good.stdout)["strands"] == 10


def test_persistent_cache_limit_from_the_environment(monkeypatch, capsys):
    monkeypatch.delenv("HAIRJAX_XLA_CACHE_MB", raising=False)
    assert runtime.cache_limit_bytes() == runtime.CACHE_LIMIT_MB << 20
    monkeypatch.setenv("HAIRJAX_XLA_CACHE_MB", "64")
    assert runtime.cache_limit_bytes() == 64 << 20
    monkeypatch.setenv("HAIRJAX_XLA_CACHE_MB", "-1")
    assert runtime.cache_limit_bytes() == -1
    for bad in ("lots", "-5", "1.5"):
        monkeypatch.setenv("HAIRJAX_XLA_CACHE_MB", bad)
        with pytest.raises(ConfigError, match="HAIRJAX_XLA_CACHE_MB"):
            runtime.cache_limit_bytes()
    # the CLI: one line, exit 2, before any work
    monkeypatch.setenv("HAIRJAX_XLA_CACHE", "/nonexistent/never-created")
    assert cli.main(["render", "configs/default.toml"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    want = "hairjax: error: HAIRJAX_XLA_CACHE_MB = '1.5': must be an integer number of MiB"
    assert err == [want + " (-1 = no limit)"]
