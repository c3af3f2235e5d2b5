"""Render a config: trace -> transmittance -> shade, tile by tile, on every device.

:func:`render` is the entry point. The scene comes from :func:`~hairjax.renderer.prepare.prepare`
(built here when not given), the tile sizes and sample layout from :mod:`hairjax.renderer.tiles`,
the three per-tile stages from :mod:`hairjax.renderer.stages`. Every tile has the same shape, so
each stage is compiled once, ahead of time (``hairjax.renderer.compiled``), and the compile time
is reported apart from the render time (``timings.compile``).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.config import Config
from hairjax.renderer import compiled as compiled_passes
from hairjax.renderer import stages
from hairjax.renderer.avsm_build import prepare_maps
from hairjax.renderer.builds import prepare_grid
from hairjax.renderer.fragments import Capacities
from hairjax.renderer.prepare import Scene, prepare
from hairjax.renderer.result import RenderResult, Status
from hairjax.renderer.tiles import (
    pixel_mean,
    pixel_rows,
    sample_ids,
    tile_order,
    tile_pixels,
    tile_samples,
)
from hairjax.renderer.volume_shadows import prepare_volumes

# prepare and Scene are part of the entry point (prepare once, render many configs of it),
# RenderResult and Status what it returns.
__all__ = ["RenderResult", "Scene", "Status", "compile_stats", "prepare", "render"]


def _spread(trace, transmit, shade, devices):
    """The three passes split over ``devices`` by pixel (``shard_map``), the scene replicated.

    On a CPU, XLA runs one computation of this kind on one core; one host device per core
    (``--xla_force_host_platform_device_count``, set by the CLI) each with its own lane pool
    uses them all, and the same code spreads a tile over several GPUs or TPUs.
    """
    if len(devices) == 1:
        return trace, transmit, shade
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(devices), ("d",))
    rep, split = P(), P("d")

    def spread(fn, ins, outs):
        return jax.shard_map(fn, mesh=mesh, in_specs=ins, out_specs=outs, check_vma=False)

    return (
        spread(trace, (rep, rep, rep, split, split, split, rep, rep), split),
        spread(transmit, (rep, rep, rep, split), (split, split)),
        spread(shade, (rep, rep, split, split, rep), (split, split)),
    )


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
    spp = r.rate * r.rate
    trace, points_per_fragment = stages.trace_fn(cfg, plain)
    width, height = cfg.image.width, cfg.image.height
    frame_ids = None if pixels is None else np.asarray(pixels, np.int64).reshape(-1)
    if frame_ids is not None and (frame_ids.size == 0 or frame_ids.min() < 0
                                  or frame_ids.max() >= width * height):
        raise ValueError(f"render: pixels must be a non-empty array of ids in [0, "
                         f"{width * height})")
    total = width * height if frame_ids is None else frame_ids.size
    devices = jax.devices()
    per_tile = tile_pixels(cfg, spp, points_per_fragment, len(devices), total=total)
    capacity = tile_samples(cfg, per_tile, spp, points_per_fragment, len(devices))
    starts = list(range(0, total, per_tile))
    background = jnp.asarray(cfg.image.background, jnp.float32)
    cap = Capacities.of(cfg)
    transmit = functools.partial(stages.transmit, threshold=r.shadow_threshold, lanes=cap.lanes,
                                 refill_every=cap.refill_every, min_weight=r.shadow_min_weight)
    # The transmittance pass's first input: the BVH for shadow rays, or a light grid for them,
    # or the shadow maps, built here once per render (not per tile); their build counts as
    # transmittance time.
    shadow_src, vol_times = scene.tree, {"compile": 0.0, "build": 0.0}
    if r.shadows == "volume":
        transmit = stages.volume_transmit
        shadow_src, vol_times = prepare_volumes(scene.prims, scene.lights, r.shadow_grid)
    elif r.shadows == "rays" and r.shadow_rays == "grid":  # the same hits, found by a grid
        shadow_src, vol_times = prepare_grid(scene.prims, scene.lights, r.light_grid,
                                             r.memory_budget_mb)
    elif r.shadows == "avsm":
        transmit = functools.partial(stages.avsm_transmit, min_weight=r.shadow_min_weight)
        shadow_src, vol_times = prepare_maps(scene.prims, scene.lights,
                                             r.avsm_resolution, r.avsm_nodes)
    # the pass cache lowers the transmittance pass on ``scene.tree``: hand it the source instead
    lowered_scene = dataclasses.replace(scene, tree=shadow_src)
    shade = functools.partial(stages.shade, shading=cfg.shading)
    keys = tuple(compiled_passes.pass_key(f) for f in (trace, transmit, shade))
    trace, transmit, shade = _spread(trace, transmit, shade, devices)

    image = np.zeros((total, 3), np.float32)
    alpha = np.zeros((total,), np.float32)
    tests = np.zeros((total, 2), np.int64)
    shadow_tests = np.zeros((3,), np.int64)
    overflow = 0
    culled = 0
    clock = _Clock()
    clock.times["transmittance"] += vol_times["build"]
    compiled = None
    t_compile = vol_times["compile"]
    rows = functools.partial(pixel_rows, samples_per_pixel=spp, devices=len(devices),
                             pixels=per_tile)
    bar = _progress(len(starts), progress, f"{cfg.name} {r.method} {r.rate}x{r.rate}")
    for start in starts:
        ids, real = tile_order(start, per_tile, total, len(devices))
        pix, sub = sample_ids(ids if frame_ids is None else frame_ids[ids], spp, capacity,
                              len(devices))
        px = jnp.asarray(np.where(pix >= 0, pix % width, -1), jnp.int32)
        py = jnp.asarray(np.maximum(pix, 0) // width, jnp.int32)
        args = (scene.tree, scene.prims, scene.camera, px, py, jnp.asarray(sub), jnp.int32(r.rate),
                jnp.int32(r.seed))
        if compiled is None:
            t0 = time.perf_counter()
            compiled = compiled_passes.CACHE.passes((trace, transmit, shade), keys, devices,
                                                    args, lowered_scene, background)
            t_compile += time.perf_counter() - t0
        frags = clock.run("trace", compiled["trace"], *args)
        trans, stests = clock.run("transmittance", compiled["transmittance"], shadow_src,
                                  scene.prims, scene.lights, frags)
        rgb, a = clock.run("shading", compiled["shading"], scene.prims, scene.lights, frags,
                           trans, background)
        sl = ids[real]
        image[sl] = pixel_mean(rows(rgb))[real]
        alpha[sl] = pixel_mean(rows(a))[real]
        tests[sl] = rows(frags.tests).sum(axis=1)[real]
        overflow += int((rows(frags.overflow)[real] > 0).sum())
        culled += int((rows(frags.culled_full)[real] > 0).sum())
        # (padded pixels of the last tile count twice here: negligible for a total)
        shadow_tests += np.asarray(stests).reshape(-1, 3).sum(axis=0)
        bar.update(1)
    bar.close()
    seconds = sum(clock.times.values())
    samples = total * spp
    shape = (height, width) if frame_ids is None else (total,)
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
        tiles=len(starts),
        shadow_volume={**vol_times,
                       "bytes": 0 if shadow_src is scene.tree else shadow_src.nbytes()},
        devices=len(devices),
        tile_pixels=per_tile,
        tile_samples=capacity,
        bvh=scene.bvh,
        strands=scene.num_strands,
    )


def _progress(total, enabled, desc):
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, desc=desc, unit="tile", leave=False)
