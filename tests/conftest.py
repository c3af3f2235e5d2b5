import os

# Tests run on the CPU backend, whatever the machine has.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import pytest

# Cheap shape-bug insurance for array passes (as diffrax's test suite does).
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture
def experiment_script(monkeypatch):
    """Load an ``experiments/<name>.py`` script as a module: ``experiment_script("bench_cone")``."""
    import importlib.util
    from pathlib import Path

    def load(name):
        # Its import sets XLA_FLAGS by default (host devices); keep this process's as it is.
        monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))
        path = Path(__file__).resolve().parent.parent / "experiments" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load
