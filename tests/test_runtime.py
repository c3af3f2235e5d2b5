"""Process set-up: where the caches live (XDG_CACHE_HOME, explicit variables) and the XLA cache."""

from pathlib import Path

import jax
import pytest

from hairjax import runtime
from hairjax.experiments.cache import default_cache_dir
from hairjax.paths import cache_dir

VARS = ("XDG_CACHE_HOME", "HAIRJAX_XLA_CACHE", "HAIRJAX_EXPERIMENT_CACHE", "HAIRJAX_XLA_CACHE_MB")


@pytest.fixture
def env(monkeypatch, tmp_path):
    for v in VARS:
        monkeypatch.delenv(v, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    return monkeypatch


def test_caches_default_to_the_home_cache_folder(env, tmp_path):
    home = tmp_path / "home" / ".cache" / "hairjax"
    assert runtime.xla_cache_dir() == str(home / "xla-lru")
    assert default_cache_dir() == home / "experiments"


def test_caches_follow_xdg_cache_home(env, tmp_path):
    env.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert runtime.xla_cache_dir() == str(tmp_path / "xdg" / "hairjax" / "xla-lru")
    assert default_cache_dir() == tmp_path / "xdg" / "hairjax" / "experiments"


def test_a_relative_or_empty_xdg_cache_home_is_ignored(env, tmp_path):
    # the XDG spec: a relative path in the variable is invalid and is to be ignored
    for value in ("relative/cache", ""):
        env.setenv("XDG_CACHE_HOME", value)
        assert cache_dir("x") == tmp_path / "home" / ".cache" / "hairjax" / "x"


def test_explicit_cache_variables_win_over_xdg(env, tmp_path):
    env.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    env.setenv("HAIRJAX_XLA_CACHE", str(tmp_path / "mine"))
    env.setenv("HAIRJAX_EXPERIMENT_CACHE", "~/renders")
    assert runtime.xla_cache_dir() == str(tmp_path / "mine")
    assert default_cache_dir() == tmp_path / "home" / "renders"
    for off in ("off", "0", "no", "OFF", ""):
        env.setenv("HAIRJAX_XLA_CACHE", off)
        assert runtime.xla_cache_dir() is None


def test_enable_compilation_cache_configures_jax_with_the_resolved_folder(env, tmp_path):
    calls = {}
    env.setattr(jax.config, "update", lambda name, value: calls.__setitem__(name, value))
    env.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    env.setenv("HAIRJAX_XLA_CACHE_MB", "64")
    runtime.enable_compilation_cache()
    assert Path(calls["jax_compilation_cache_dir"]) == tmp_path / "xdg" / "hairjax" / "xla-lru"
    assert calls["jax_compilation_cache_max_size"] == 64 << 20
    assert calls["jax_persistent_cache_min_compile_time_secs"] == 0.0
    calls.clear()
    env.setenv("HAIRJAX_XLA_CACHE", "off")
    runtime.enable_compilation_cache()
    assert calls == {}
