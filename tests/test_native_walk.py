"""experiments/ceiling_native_walk.py: its numba walks against the float64 oracle."""

import numpy as np
import pytest
from test_traverse import E, R
from test_traverse import scene as traverse_scene

from hairjax.oracle import all_hits_np


@pytest.fixture(scope="module")
def mod():
    """The script, loaded once: numba compiles its walks per loaded module (~10 s each)."""
    import importlib.util
    import os
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "experiments" / "ceiling_native_walk.py"
    with pytest.MonkeyPatch.context() as mp:
        # Its import sets XLA_FLAGS by default (host devices); keep this process's as it is.
        mp.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))
        spec = importlib.util.spec_from_file_location("ceiling_native_walk", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module


def arrays():
    """test_traverse's AABB tree and segments, host side, with its rays."""
    trees, _, (p0, p1, r, _), o, d = traverse_scene()
    t = trees["aabb"]
    tree = [np.ascontiguousarray(np.asarray(a)) for a in (t.lo, t.hi, t.skip, t.prim)]
    return tree + [p0, p1, r], np.ascontiguousarray(o), np.ascontiguousarray(d)


@pytest.mark.parametrize("walk", ["threaded_walk", "ordered_walk"])
def test_native_walks_find_the_oracles_nearest_hit(mod, walk):
    arr, o, d = arrays()
    t, prim, visits = getattr(mod, walk)(o, d, *arr)[:3]
    p0, p1, r = arr[4:]
    hits = 0
    for i in range(R):
        ts, idx = all_hits_np(o[i], d[i], p0, p1, r)
        if len(ts) == 0:
            assert prim[i] == -1 and t[i] == mod.FAR
            continue
        hits += 1
        assert prim[i] == idx[0], i
        np.testing.assert_allclose(t[i], ts[0], rtol=1e-5, atol=1e-6)
    assert hits > R // 4  # the rays aim into the hair: most of them must hit
    assert (visits >= 1).all() and visits.max() < 2 * (2 * E - 1)


def test_a_tiny_stack_counts_its_overflow(mod):
    arr, o, d = arrays()
    assert mod.ordered_walk(o, d, *arr)[3].sum() == 0
    assert mod.ordered_walk(o, d, *arr, 1)[3].sum() > 0


def test_quick_run_prints_the_table_and_bad_arguments_exit_2(mod, capsys):
    assert mod.main(["--quick", "--size", "16", "--repeat", "1", "--no-peer"]) == 0
    out = capsys.readouterr().out
    assert "numba threaded walk" in out and "hairjax trace pass" in out
    assert "same nearest segment as hairjax's walk: threaded 1.00000, ordered 1.00000" in out
    assert mod.main(["--quick", "--repeat", "0"]) == 2
    assert "must be >= 1" in capsys.readouterr().err
