"""Render a config: prepare the scene once, then trace -> transmittance -> shade, tile by tile.

Every tile has the same number of pixels (the last one is padded), so each pass is compiled once,
ahead of time, and the compile time is reported apart from the render time (``timings.compile``).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.bvh import build as bvh_build
from hairjax.bvh import hybrid, layout, treelets
from hairjax.camera import camera_from_config
from hairjax.config import Config, load_hair
from hairjax.hair import segments_of
from hairjax.render import at as atmod
from hairjax.render import compiled as compiled_passes
from hairjax.render.avsm import avsm_transmittance_pass, prepare_maps
from hairjax.render.mask import MASK_POINTS
from hairjax.render.passes import Lights, shading_pass, transmittance_pass
from hairjax.render.raytrace import ray_trace_pass
from hairjax.render.shade import ordered_sum
from hairjax.render.volume_shadows import prepare_volumes, volume_transmittance_pass
from hairjax.traverse.prims import Prims

# Bytes of working memory per sample ray in a tile: fragments, AT state and points (~0.3 KB)
# plus, per fragment point and light, a shadow ray's queue entry and lane state (~0.1 KB each).
BYTES_PER_SAMPLE_BASE = 320
BYTES_PER_SHADOW_RAY = 96
MAX_TILE_SAMPLES = 1 << 18


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything a render needs, on the device; built once per config by ``prepare``."""

    prims: Prims
    tree: layout.Threaded
    camera: object
    lights: Lights
    num_strands: int
    bvh: dict  # stats and build seconds


def build_tree(segments, variant: str, rounds: int, obb_factor: float, eye=None,
               obb_storage: str = "derived", prims: Prims | None = None):
    """(Threaded tree, stats dict) for ``variant`` "aabb" or "hybrid"; ``eye`` orders each
    node's children near-first for a camera at that point (``layout.near_first``).

    ``obb_storage`` ("derived" or "matrix", ``hybrid.STORAGES``): a "derived" tree references
    the segment arrays; pass the render's ``prims`` so that it shares their buffers."""
    lo, hi = segments.bounds()
    times = {}
    t0 = time.perf_counter()
    bvh = bvh_build.build(lo, hi, segments.centroids(), rounds=rounds)
    jax.block_until_ready(bvh)
    times["build"] = time.perf_counter() - t0
    obb = None
    if variant == "hybrid":
        t0 = time.perf_counter()
        src = segments if prims is None else prims
        obb = hybrid.hybrid_leaves(bvh.perm, src.p0, src.p1, src.radius, factor=obb_factor,
                                   storage=obb_storage)
        jax.block_until_ready(obb)
        times["obb"] = time.perf_counter() - t0
    tree = layout.thread(bvh, obb, eye)
    nbytes = tree.nbytes()
    stats = {
        "variant": variant,
        "obb_storage": tree.storage,
        "nodes": tree.num_nodes,
        "leaves": bvh.num_prims,
        "obb_leaves": 0 if obb is None else obb.count,
        "bytes": int(sum(nbytes.values())),
        "array_bytes": nbytes,
        "sah": float(treelets.sah_cost(bvh.children, bvh.lo, bvh.hi)),
        "build_seconds": times,
    }
    return tree, stats


def prepare(cfg: Config) -> Scene:
    hair = load_hair(cfg.scene)
    segments = segments_of(hair, cfg.scene.radius_factor)
    lo, hi = segments.bounds()
    cam = camera_from_config(cfg.camera, cfg.image.width, cfg.image.height, lo.min(0), hi.max(0))
    prims = Prims.from_segments(segments)
    tree, stats = build_tree(segments, cfg.render.bvh, cfg.render.trbvh_rounds,
                             cfg.render.obb_factor, eye=cam.position,
                             obb_storage=cfg.render.obb_storage, prims=prims)
    return Scene(
        prims=prims,
        tree=tree,
        camera=cam,
        lights=Lights.from_config(cfg.lights),
        num_strands=hair.num_strands,
        bvh=stats,
    )


TILE_ALIGN = 64


def budget_samples(cfg: Config, points_per_fragment: int, devices: int = 1) -> int:
    """Samples a tile may hold under ``render.memory_budget_mb`` (all devices together)."""
    per_sample = BYTES_PER_SAMPLE_BASE + (
        cfg.render.fragments * points_per_fragment * len(cfg.lights) * BYTES_PER_SHADOW_RAY
    )
    if cfg.render.method == "cone" and cfg.render.composite == "mask":
        per_sample += 8 * MASK_POINTS  # the mask walk's per-point transmittances and masks
    budget = cfg.render.memory_budget_mb * (1 << 20)
    return max(1, min(MAX_TILE_SAMPLES, budget // per_sample)) * devices


def tile_pixels(cfg: Config, samples_per_pixel: int, points_per_fragment: int,
                devices: int = 1, balance: bool = True, total: int | None = None) -> int:
    """Pixels per tile: the config's, or from the memory budget (and ``render.tile_samples``,
    when set: whole pixels that fit in it, rounded down); a multiple of TILE_ALIGN.

    From the budget, the image is split into as few tiles as the budget allows, and those are
    made equal: the last tile is padded with pixels rendered twice, and "as many pixels as fit"
    could leave it nearly all padding (256x256 at 3x3 on two devices: 58,368-pixel tiles, so
    two tiles for 65,536 pixels did the work of 116,736, and the cone's 3x3 took as long as its
    4x4); balanced, it is two tiles of 32,768. ``balance=False`` gives the unbalanced size.

    Why the rounding: XLA:CPU compiles a loop's vector body and its scalar remainder
    separately, and they may round differently in the last bit; with every tile a multiple of
    the vector width each pixel takes the same path whatever the tile size, so images are
    bit-identical across tile sizes. ``total``: the pixels rendered (default the whole image).
    """
    align = TILE_ALIGN * devices
    if cfg.render.tile_pixels:
        return -(-cfg.render.tile_pixels // align) * align
    samples = budget_samples(cfg, points_per_fragment, devices)
    total = cfg.image.width * cfg.image.height if total is None else total
    up = lambda n: -(-n // align) * align
    if cfg.render.tile_samples:  # rounded down: the pixels' samples must fit in the tile
        fit = min(samples, cfg.render.tile_samples) // samples_per_pixel
        pixels = min(up(total), max(align, fit // align * align))
    else:
        pixels = up(max(1, min(total, samples // samples_per_pixel)))
    if balance:  # as many tiles as at that size, made equal (never more tiles, nor larger)
        tiles = -(-total // pixels)
        pixels = up(-(-total // tiles))
    return int(pixels)


def tile_order(start: int, per_tile: int, total: int, devices: int):
    """(pixel ids [per_tile], real [per_tile] bool) of the tile that starts at pixel ``start``.

    The last tile is padded with real pixels from the image's start (``real`` False: rendered
    twice, kept once). Dealt round-robin to the devices: ``shard_map`` gives each device a
    contiguous block of the tile, and a block of whole rows would give one device the hair's
    dense middle and another the sparse top (straight.hair, cone 2x2 at 256x256 on 2 devices:
    two tiles of 32,768 pixels traced in 10.6 s against 6.7 s for one tile of 65,536). Dealt
    out, each device sees every ``devices``-th pixel of the tile, the same mix of dense and
    sparse. Each pixel's work does not depend on its device, so the image does not either.
    """
    base = np.arange(start, start + per_tile)
    if devices > 1:  # per_tile is a multiple of TILE_ALIGN * devices
        base = base.reshape(-1, devices).T.reshape(-1)
    return base % total, base < total


def tile_samples(cfg: Config, per_tile: int, samples_per_pixel: int, points_per_fragment: int,
                 devices: int = 1) -> int:
    """Samples a tile holds: its pixels x rate^2, or ``render.tile_samples`` (within the memory
    budget) when that is more; rounded up to a multiple of TILE_ALIGN x ``devices``
    (``tile_pixels``'s reason). Renders with the same value share compiled passes."""
    align = TILE_ALIGN * devices
    want = min(cfg.render.tile_samples, budget_samples(cfg, points_per_fragment, devices))
    return -(-max(per_tile * samples_per_pixel, want) // align) * align


def sample_ids(ids, samples_per_pixel: int, capacity: int, devices: int):
    """(pixel id [capacity], sub-pixel index [capacity]) of a tile's samples; padding has pixel
    id -1.

    Pixel-major within each device's block of ``tile_order``'s ids, so ``shard_map`` gives every
    device whole pixels, and each block's padding comes after its real samples (the trace
    passes trace the leading real ones only).
    """
    spp = samples_per_pixel
    blocks = np.asarray(ids).reshape(devices, -1)
    per = blocks.shape[1] * spp
    pix = np.full((devices, capacity // devices), -1, np.int64)
    sub = np.zeros((devices, capacity // devices), np.int32)
    pix[:, :per] = np.repeat(blocks, spp, axis=1)
    sub[:, :per] = np.tile(np.arange(spp, dtype=np.int32), blocks.shape[1])
    return pix.reshape(-1), sub.reshape(-1)


def pixel_rows(x, samples_per_pixel: int, devices: int, pixels: int):
    """[pixels, spp, ...] of per-sample rows [capacity, ...] laid out by ``sample_ids`` (in the
    tile's pixel order): the padding dropped."""
    x = np.asarray(x)
    per = pixels // devices * samples_per_pixel
    x = x.reshape((devices, -1) + x.shape[1:])[:, :per]
    return x.reshape((pixels, samples_per_pixel) + x.shape[2:])


def fragment_visibility(frags):
    """[S, K] visibility in front of each fragment: the coverage mask's (``frag_vis``, composite
    "mask") or the AT curve's at the fragment's depth."""
    if "frag_vis" in frags:
        return frags["frag_vis"]
    return jax.vmap(jax.vmap(atmod.at_visibility, in_axes=(None, 0)))(frags["at"], frags["frag_t"])


def shadow_points(frags, min_weight):
    """Points [S, K, Q] that need shadow rays: real ones whose fragment adds more than
    ``min_weight`` to its pixel (coverage x (1 - transparency) x the visibility in front,
    ``fragment_visibility``).

    Why this is exact at 0: shading multiplies a fragment's colour by exactly that product, so a
    hidden fragment (behind an opaque one, where the visibility is exactly 0) contributes 0
    whatever its transmittance; its shadow rays were pure cost (most of them for opaque hair).
    Above 0 the image changes by at most ``min_weight`` x colour per skipped fragment.
    ``min_weight=None`` keeps every real point (the paper's: the reference in tests).
    """
    if min_weight is None:
        return frags["point_ok"]
    vis = fragment_visibility(frags)
    adds = frags["frag_weight"] * vis  # [S, K]
    return frags["point_ok"] & (adds > min_weight)[:, :, None]


@functools.partial(jax.jit, static_argnames=("threshold", "lanes", "refill_every",
                                             "min_weight"))
def _transmittance(tree, prims, lights, frags, *, threshold, lanes, refill_every, min_weight=0.0):
    return transmittance_pass(tree, prims, lights, frags["points"], jnp.maximum(
        frags["frag_prim"], 0), shadow_points(frags, min_weight), threshold=threshold,
        lanes=lanes, refill_every=refill_every)


@jax.jit
def _volume_transmittance(volumes, prims, lights, frags):
    """shadows = "volume": the shadow-map lookup in place of the shadow rays (same outputs)."""
    del lights  # the light frames are in the maps
    return volume_transmittance_pass(volumes, prims, frags["points"], jnp.maximum(
        frags["frag_prim"], 0), frags["point_ok"])


@jax.jit
def _avsm_transmittance(maps, prims, lights, frags):
    """shadows = "avsm": the adaptive shadow-map lookup in place of the shadow rays."""
    del lights  # the light frames are in the maps
    return avsm_transmittance_pass(maps, prims, frags["points"], jnp.maximum(
        frags["frag_prim"], 0), frags["point_ok"])


@functools.partial(jax.jit, static_argnames=("shading",))
def _shade(prims, lights, frags, trans, background, *, shading):
    """Per-sample colour [S, 3] and alpha [S]: the pixel means are taken on the host
    (``pixel_mean``), so that the pass does not depend on the rate."""
    return shading_pass(prims, lights, shading, frags["dirs"], jnp.maximum(
        frags["frag_prim"], 0), frags["frag_weight"], frags["frag_t"], frags["at"],
        frags["points"], frags["point_ok"], trans, background, frags.get("frag_vis"))


def pixel_mean(rows):
    """[P, ...] mean of per-pixel sample rows [P, spp, ...] (``pixel_rows``), summed in
    ``ordered_sum``'s fixed order: the same bits whatever the tile."""
    spp = rows.shape[1]
    return ordered_sum(rows, axis=1, xp=np) / np.float32(spp)


def _trace_fn(cfg: Config, plain: bool):
    r = cfg.render
    if r.method == "ray":
        return functools.partial(
            ray_trace_pass, k=r.fragments, at_nodes=r.at_nodes, cutoff=r.cutoff,
            factor=r.cutoff_factor, lanes=r.lanes, refill_every=r.refill_every, plain=plain,
        ), 1
    from hairjax.render.conetrace import cone_trace_fn  # the cone tracer (issue 5)

    return cone_trace_fn(cfg, plain), r.shading_points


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
    (``hairjax.render.compiled``: an LRU of ``compiled.CAPACITY`` executables)."""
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
           pixels=None) -> dict:
    """Render ``cfg``; returns image [H, W, 3] linear, alpha [H, W], per-pixel test counts
    [H, W, 2] (node box tests, primitive tests of the primary samples), timings and status.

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
    trace, points_per_fragment = _trace_fn(cfg, plain)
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
    transmit = functools.partial(_transmittance, threshold=r.shadow_threshold, lanes=r.lanes,
                                 refill_every=r.refill_every, min_weight=r.shadow_min_weight)
    # The transmittance pass's first input: the BVH for shadow rays, or the shadow maps, built
    # here once per render (not per tile); their build counts as transmittance time.
    shadow_src, vol_times = scene.tree, {"compile": 0.0, "build": 0.0}
    if r.shadows == "volume":
        transmit = _volume_transmittance
        shadow_src, vol_times = prepare_volumes(scene.prims, scene.lights, r.shadow_grid)
    elif r.shadows == "avsm":
        transmit = _avsm_transmittance
        shadow_src, vol_times = prepare_maps(scene.tree, scene.prims, scene.lights,
                                             r.avsm_resolution, r.avsm_nodes)
    # the pass cache lowers the transmittance pass on ``scene.tree``: hand it the source instead
    lowered_scene = dataclasses.replace(scene, tree=shadow_src)
    shade = functools.partial(_shade, shading=cfg.shading)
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
        tests[sl] = rows(frags["tests"]).sum(axis=1)[real]
        overflow += int((rows(frags["overflow"])[real] > 0).sum())
        culled += int((rows(frags["culled_full"])[real] > 0).sum())
        # (padded pixels of the last tile count twice here: negligible for a total)
        shadow_tests += np.asarray(stests).reshape(-1, 3).sum(axis=0)
        bar.update(1)
    bar.close()
    seconds = sum(clock.times.values())
    samples = total * spp
    shape = (height, width) if frame_ids is None else (total,)
    return {
        "image": image.reshape(*shape, 3),
        "alpha": alpha.reshape(shape),
        "tests": tests.reshape(*shape, 2),
        # prepare: the scene set-up and BVH build when no scene was given (else 0); wall: all
        "timings": {**clock.times, "total": seconds, "compile": t_compile, "prepare": t_prepare,
                    "wall": time.perf_counter() - t_start, "cpu": clock.cpu},
        "counters": {
            "node_tests_per_pixel": float(tests[:, 0].mean()),
            "prim_tests_per_pixel": float(tests[:, 1].mean()),
            "shadow_node_tests": int(shadow_tests[0]),
            "shadow_prim_tests": int(shadow_tests[1]),
            "shadow_rays": int(shadow_tests[2]),
        },
        # overflow: a hit found the k-list full (it reached AT only); culled: the exact cut-off
        # culled a node entered beyond the k-th hit (its hits, if any, reached neither)
        "status": {"fragment_overflow_samples": overflow, "culled_beyond_k_samples": culled,
                   "samples": samples},
        "rays_per_second": samples / max(clock.times["trace"], 1e-9),
        "total_rays_per_second": (samples + int(shadow_tests[2]))
        / max(clock.times["trace"] + clock.times["transmittance"], 1e-9),
        "tiles": len(starts),
        "shadow_volume": {**vol_times, "bytes": 0 if r.shadows == "rays" else
                          shadow_src.nbytes()},  # seconds: inside timings' compile/transmittance
        "devices": len(devices),
        "tile_pixels": per_tile,
        "tile_samples": capacity,
        "bvh": scene.bvh,
        "strands": scene.num_strands,
    }


def _progress(total, enabled, desc):
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, desc=desc, unit="tile", leave=False)
