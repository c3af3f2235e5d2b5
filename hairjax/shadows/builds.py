"""The once-per-render builds of the transmittance pass's input (shadow maps, light grids):
each compiled ahead of time for its shapes, kept in a small cache, and timed apart from its
compile, so a render reports the build as transmittance time and the compile as compile time.
"""

from __future__ import annotations

import time

import jax

_BUILDS: dict = {}
_MAX_BUILDS = 4


def run_build(fn, args, **static):
    """(fn(*args, **static), {"compile": s, "build": s}) for a jitted ``fn`` whose keyword
    arguments ``static`` are static; compiled on the first use of these shapes only."""
    t0 = time.perf_counter()
    sig = jax.tree_util.tree_map(lambda a: (a.shape, str(a.dtype)), args)
    key = (fn, tuple(sorted(static.items())), jax.tree_util.tree_structure(args), str(sig))
    exe = _BUILDS.get(key)
    if exe is None:
        exe = fn.lower(*args, **static).compile()
        if len(_BUILDS) >= _MAX_BUILDS:
            _BUILDS.pop(next(iter(_BUILDS)))
        _BUILDS[key] = exe
    t1 = time.perf_counter()
    out = jax.block_until_ready(exe(*args))
    return out, {"compile": t1 - t0, "build": time.perf_counter() - t1}
