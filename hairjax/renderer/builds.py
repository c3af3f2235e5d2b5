"""The once-per-render builds of the transmittance pass's input (shadow maps, light grids):
each compiled ahead of time for its shapes, kept in a small cache, and timed apart from its
compile, so a render reports the build as transmittance time and the compile as compile time.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.errors import ConfigError
from hairjax.traverse.light_grid import (
    RESOLUTIONS,
    auto_resolution,
    build_grid,
    count_entries_at,
    grid_capacity,
)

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
    by ``light_grid.auto_resolution``. The entry counts are read first (one small pass, build
    time like the choice of R) to size the arrays, which must fit ``budget_mb`` (MiB)."""
    rs = RESOLUTIONS if r == 0 else (r,)
    counts, t_count = run_build(count_entries_at, (prims, lights, jnp.asarray(rs, jnp.int32)))
    t0 = time.perf_counter()
    counts = np.asarray(counts)
    r = r or auto_resolution(counts, prims.p0.shape[0])
    n = int(counts[rs.index(r)].max())
    capacity = grid_capacity(n)
    need = lights.count * (8 * capacity + 4 * (r * r + 1)) / 2**20
    if need > budget_mb:
        raise ConfigError(f"render.light_grid: a {r} x {r} light grid needs {need:.0f} MiB "
                          f"({n:,} entries per light), over render.memory_budget_mb = "
                          f"{budget_mb}; set a smaller render.light_grid")
    t_pick = time.perf_counter() - t0
    grid, times = run_build(build_grid, (prims, lights), r=r, capacity=capacity)
    return grid, {"compile": times["compile"] + t_count["compile"],
                  "build": times["build"] + t_count["build"] + t_pick, "resolution": r}
