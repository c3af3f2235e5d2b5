"""The once-per-render builds of the transmittance pass's input (shadow maps, light grids):
each compiled ahead of time for its shapes, kept in a small cache, and timed apart from its
compile, so a render reports the build as transmittance time and the compile as compile time.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from hairjax.errors import ConfigError
from hairjax.traverse.light_grid import auto_resolution, build_grid, count_entries, grid_capacity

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


def prepare_grid(prims, lights, r: int, budget_mb: int):
    """(LightGrid, {"compile": s, "build": s, "resolution": R}) of one render. ``r`` 0: chosen
    by ``light_grid.auto_resolution``. The entry count is read first (one small pass, build
    time like the choice of R) to size the arrays, which must fit ``budget_mb`` (MiB)."""
    t0 = time.perf_counter()
    r = r or auto_resolution(prims, lights)
    n = int(jnp.max(count_entries(prims, lights, r)))
    capacity = grid_capacity(n)
    need = lights.count * (8 * capacity + 4 * (r * r + 1)) / 2**20
    if need > budget_mb:
        raise ConfigError(f"render.light_grid: a {r} x {r} light grid needs {need:.0f} MiB "
                            f"({n:,} entries per light), over render.memory_budget_mb = "
                            f"{budget_mb}; set a smaller render.light_grid")
    t_count = time.perf_counter() - t0
    grid, times = run_build(build_grid, (prims, lights), r=r, capacity=capacity)
    return grid, {**times, "build": times["build"] + t_count, "resolution": r}
