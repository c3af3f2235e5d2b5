"""Tiles: how many pixels and samples a tile holds, and the order its samples are laid out in.

Every tile of a render has the same shape (the last one is padded with pixels rendered twice and
kept once), so each pass compiles once per render; the sizes follow ``render.memory_budget_mb``
(or ``render.tile_pixels`` / ``render.tile_samples``) and are multiples of ``TILE_ALIGN`` x the
device count so that images are bit-identical across tile sizes (``tile_pixels``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from hairjax.config import Config
from hairjax.renderer.mask import MASK_POINTS
from hairjax.renderer.shade import ordered_sum

__all__ = ["MAX_TILE_SAMPLES", "TILE_ALIGN", "TILE_QUANTUM", "Tile", "TilePlan", "budget_samples", "pixel_mean",
           "pixel_rows", "plan_tiles", "sample_ids", "tile_order", "tile_pixels", "tile_samples",
           "tiles"]

# Bytes of working memory per sample ray in a tile: fragments, AT state and points (~0.3 KB)
# plus, per fragment point and light, a shadow ray's queue entry and lane state (~0.1 KB each).
BYTES_PER_SAMPLE_BASE = 320
BYTES_PER_SHADOW_RAY = 96
MAX_TILE_SAMPLES = 1 << 18
TILE_ALIGN = 64
TILE_QUANTUM = 4096  # tile sizes are whole multiples of this many samples (within budget)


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
    (``tile_pixels``'s reason), then to whole multiples of TILE_QUANTUM, unless that passes
    the budget. Renders with the same value share compiled passes."""
    align = TILE_ALIGN * devices
    budget = budget_samples(cfg, points_per_fragment, devices)
    want = min(cfg.render.tile_samples, budget)
    need = -(-max(per_tile * samples_per_pixel, want) // align) * align
    # Rounded up to whole quanta of TILE_QUANTUM samples, within the budget: small renders of
    # other sizes then share the compiled passes (a camera's size is an input, the tile's shape
    # is not), and a large tile grows by at most one quantum. A padding sample is never traced.
    quantum = -(-TILE_QUANTUM // align) * align
    size = -(-need // quantum) * quantum
    return max(need, min(size, budget // align * align))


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


def pixel_mean(rows):
    """[P, ...] mean of per-pixel sample rows [P, spp, ...] (``pixel_rows``), summed in
    ``ordered_sum``'s fixed order: the same bits whatever the tile."""
    spp = rows.shape[1]
    return ordered_sum(rows, axis=1, xp=np) / np.float32(spp)


@dataclasses.dataclass(frozen=True)
class TilePlan:
    """How one render's pixels are cut into tiles of one shape (``plan_tiles``)."""

    total: int  # pixels rendered: the frame's, or the ``pixels`` asked for
    per_tile: int  # pixels per tile, a multiple of TILE_ALIGN x devices
    capacity: int  # samples per tile (the passes' compiled size)
    devices: int
    samples_per_pixel: int
    width: int  # the frame's width (pixel id = py * width + px)
    frame_ids: np.ndarray | None = None  # [total] int64 frame pixel ids, None: the whole frame

    @property
    def starts(self) -> range:
        return range(0, self.total, self.per_tile)

    def __len__(self) -> int:
        return len(self.starts)


def plan_tiles(cfg: Config, points_per_fragment: int, devices: int = 1,
               pixels=None) -> TilePlan:
    """The tiles of ``cfg``'s render over ``devices`` devices: the whole frame, or only the
    frame pixel ids ``pixels`` (int [P], ``py * width + px``; a ValueError unless a non-empty
    array of ids inside the frame)."""
    width, height = cfg.image.width, cfg.image.height
    frame_ids = None if pixels is None else np.asarray(pixels, np.int64).reshape(-1)
    if frame_ids is not None and (frame_ids.size == 0 or frame_ids.min() < 0
                                  or frame_ids.max() >= width * height):
        raise ValueError(f"render: pixels must be a non-empty array of ids in [0, "
                         f"{width * height})")
    total = width * height if frame_ids is None else frame_ids.size
    spp = cfg.render.rate * cfg.render.rate
    per_tile = tile_pixels(cfg, spp, points_per_fragment, devices, total=total)
    capacity = tile_samples(cfg, per_tile, spp, points_per_fragment, devices)
    return TilePlan(total, per_tile, capacity, devices, spp, width, frame_ids)


class Tile(NamedTuple):
    """One tile's pixels and the trace pass's sample inputs."""

    ids: np.ndarray  # [per_tile] int64 rows of the render (frame pixels, or entries of pixels)
    real: np.ndarray  # [per_tile] bool: False for the last tile's padding (rendered twice)
    px: jnp.ndarray  # [capacity] int32 sample pixel column, -1 for padding samples
    py: jnp.ndarray  # [capacity] int32 sample pixel row
    sub: jnp.ndarray  # [capacity] int32 sub-pixel index


def tiles(plan: TilePlan) -> Iterator[Tile]:
    """The tiles of ``plan`` in render order: the one tile loop of the driver and of every
    benchmark that runs a render's passes on their own."""
    for start in plan.starts:
        ids, real = tile_order(start, plan.per_tile, plan.total, plan.devices)
        frame = ids if plan.frame_ids is None else plan.frame_ids[ids]
        pix, sub = sample_ids(frame, plan.samples_per_pixel, plan.capacity, plan.devices)
        yield Tile(ids, real, jnp.asarray(np.where(pix >= 0, pix % plan.width, -1), jnp.int32),
                   jnp.asarray(np.maximum(pix, 0) // plan.width, jnp.int32), jnp.asarray(sub))
