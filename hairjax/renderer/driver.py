"""Render a config: trace -> transmittance -> shade, tile by tile, on every device.

:func:`render` is the entry point. The scene comes from :func:`~hairjax.renderer.prepare.prepare`
(built here when not given), the tile sizes and sample layout from :mod:`hairjax.renderer.tiles`,
the three per-tile stages from :mod:`hairjax.renderer.stages`. Every tile has the same shape, so
each stage is compiled once, ahead of time (``hairjax.renderer.compiled``), and the compile time
is reported apart from the render time (``timings.compile``).
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from hairjax import shadows
from hairjax.config import Config
from hairjax.renderer import compiled as compiled_passes
from hairjax.renderer import stages
from hairjax.renderer.prepare import Scene, prepare
from hairjax.renderer.result import RenderResult, Status
from hairjax.renderer.tiles import Tile, pixel_mean, pixel_rows, plan_tiles, tiles

# prepare and Scene are part of the entry point (prepare once, render many configs of it),
# RenderResult and Status what it returns.
__all__ = ["RenderResult", "Scene", "Status", "compile_stats", "prepare", "render",
           "spread_pass", "trace_args"]


# Each pass's (in_specs, out_specs) over the device axis "d": the scene replicated, the samples
# (the tile's pixel ids and everything per sample) split.
_REP, _SPLIT = P(), P("d")
_SPECS = {"trace": ((_REP, _REP, _REP, _SPLIT, _SPLIT, _SPLIT, _REP, _REP), _SPLIT),
          "transmittance": ((_REP, _REP, _REP, _SPLIT), (_SPLIT, _SPLIT)),
          "shading": ((_REP, _REP, _SPLIT, _SPLIT, _REP), (_SPLIT, _SPLIT))}


def spread_pass(name, fn, devices):
    """Pass ``name`` ("trace", "transmittance" or "shading") split over ``devices`` by sample
    (``shard_map``), the scene replicated.

    On a CPU, XLA runs one computation of this kind on one core; one host device per core
    (``--xla_force_host_platform_device_count``, set by the CLI) each with its own lane pool
    uses them all, and the same code spreads a tile over several GPUs or TPUs.
    """
    if len(devices) == 1:
        return fn
    ins, outs = _SPECS[name]
    mesh = Mesh(np.array(devices), ("d",))
    return jax.shard_map(fn, mesh=mesh, in_specs=ins, out_specs=outs, check_vma=False)


def compile_stats() -> dict:
    """Hits, misses (= compiles) and seconds per pass of the compiled-pass cache
    (``hairjax.renderer.compiled``: an LRU of ``compiled.CAPACITY`` executables)."""
    return compiled_passes.compile_stats()


class _Clock:
    """Per-phase wall time, each phase synchronised so the times do not bleed into each other."""

    def __init__(self):
        self.times = {"trace": 0.0, "transmittance": 0.0, "shading": 0.0}
        # CPU seconds of this process (all threads) in the phases: on a shared machine they
        # move much less with the other load than wall time does.
        self.cpu = 0.0

    def run(self, name, fn, *args):
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(fn(*args))
        self.times[name] += time.perf_counter() - t0
        self.cpu += time.process_time() - c0
        return out


def trace_args(scene: Scene, tile: Tile, cfg: Config) -> tuple:
    """The trace pass's inputs for one tile: (tree, prims, camera, px, py, sub, rate, seed)."""
    return (scene.tree, scene.prims, scene.camera, tile.px, tile.py, tile.sub,
            jnp.int32(cfg.render.rate), jnp.int32(cfg.render.seed))


def render(cfg: Config, scene: Scene | None = None, *, progress=False, plain=False,
           pixels=None) -> RenderResult:
    """Render ``cfg``: the image [H, W, 3] linear, alpha [H, W], per-pixel test counts
    [H, W, 2] (node box tests, primitive tests of the primary samples), timings, counters and
    status, as a :class:`~hairjax.renderer.result.RenderResult`.

    ``pixels`` (int [P], frame pixel ids ``py * width + px``): render only those pixels of the
    frame; image, alpha and tests are then rows [P, 3], [P], [P, 2] in that order. A pixel's
    samples depend only on its id and the seed (``camera.sample_rays``), so each row is
    bit-identical to that pixel of the whole-frame render (``tests/test_windows.py``)."""
    t_start = time.perf_counter()
    t_prepare = 0.0
    if scene is None:
        scene = prepare(cfg)
        t_prepare = time.perf_counter() - t_start
    r = cfg.render
    trace, points_per_fragment = stages.trace_fn(cfg, plain)
    devices = jax.devices()
    plan = plan_tiles(cfg, points_per_fragment, len(devices), pixels)
    background = jnp.asarray(cfg.image.background, jnp.float32)
    # The transmittance pass's source (the BVH, a light grid or a shadow map), built here once
    # per render, not per tile: its build counts as transmittance time.
    source, info = shadows.prepare(cfg.shadow_source, scene.tree, scene.prims, scene.lights, r)
    transmit = functools.partial(stages.transmit, opts=shadows.options(info.kind, r))
    shade = functools.partial(stages.shade, shading=cfg.shading)
    keys = tuple(compiled_passes.pass_key(f) for f in (trace, transmit, shade))
    trace, transmit, shade = (spread_pass(n, f, devices) for n, f in (
        ("trace", trace), ("transmittance", transmit), ("shading", shade)))

    total, spp = plan.total, plan.samples_per_pixel
    image = np.zeros((total, 3), np.float32)
    alpha = np.zeros((total,), np.float32)
    tests = np.zeros((total, 2), np.int64)
    shadow_tests = np.zeros((len(shadows.COUNTS),), np.int64)
    overflow = 0
    culled = 0
    clock = _Clock()
    clock.times["transmittance"] += info.build
    compiled = None
    t_compile = info.compile
    rows = functools.partial(pixel_rows, samples_per_pixel=spp, devices=len(devices),
                             pixels=plan.per_tile)
    bar = _progress(len(plan), progress, f"{cfg.name} {r.method} {r.rate}x{r.rate}")
    for tile in tiles(plan):
        args = trace_args(scene, tile, cfg)
        if compiled is None:
            t0 = time.perf_counter()
            compiled = compiled_passes.CACHE.passes((trace, transmit, shade), keys, devices,
                                                    args, scene, source, background)
            t_compile += time.perf_counter() - t0
        frags = clock.run("trace", compiled["trace"], *args)
        trans, stests = clock.run("transmittance", compiled["transmittance"], source,
                                  scene.prims, scene.lights, frags)
        rgb, a = clock.run("shading", compiled["shading"], scene.prims, scene.lights, frags,
                           trans, background)
        sl = tile.ids[tile.real]
        image[sl] = pixel_mean(rows(rgb))[tile.real]
        alpha[sl] = pixel_mean(rows(a))[tile.real]
        tests[sl] = rows(frags.tests).sum(axis=1)[tile.real]
        overflow += int((rows(frags.overflow)[tile.real] > 0).sum())
        culled += int((rows(frags.culled_full)[tile.real] > 0).sum())
        # (padded pixels of the last tile count twice here: negligible for a total)
        shadow_tests += np.asarray(stests).reshape(-1, len(shadows.COUNTS)).sum(axis=0)
        bar.update(1)
    bar.close()
    seconds = sum(clock.times.values())
    samples = total * spp
    shape = (cfg.image.height, cfg.image.width) if pixels is None else (total,)
    return RenderResult(
        image=image.reshape(*shape, 3),
        alpha=alpha.reshape(shape),
        tests=tests.reshape(*shape, 2),
        timings={**clock.times, "total": seconds, "compile": t_compile, "prepare": t_prepare,
                 "wall": time.perf_counter() - t_start, "cpu": clock.cpu},
        counters={
            "node_tests_per_pixel": float(tests[:, 0].mean()),
            "prim_tests_per_pixel": float(tests[:, 1].mean()),
            "shadow_node_tests": int(shadow_tests[0]),
            "shadow_prim_tests": int(shadow_tests[1]),
            "shadow_rays": int(shadow_tests[2]),
        },
        status=Status(fragment_overflow_samples=overflow, culled_beyond_k_samples=culled,
                      samples=samples),
        rays_per_second=samples / max(clock.times["trace"], 1e-9),
        total_rays_per_second=(samples + int(shadow_tests[2]))
        / max(clock.times["trace"] + clock.times["transmittance"], 1e-9),
        tiles=len(plan),
        shadows=info.to_dict(),
        devices=len(devices),
        tile_pixels=plan.per_tile,
        tile_samples=plan.capacity,
        bvh=scene.bvh,
        strands=scene.num_strands,
    )


def _progress(total, enabled, desc):
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, desc=desc, unit="tile", leave=False)
