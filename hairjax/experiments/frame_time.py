"""The whole frame's render time, estimated from a render of a pixel sample spread over it.

A table's errors come from a window sample (``windows``), a few thousand pixels; its times must
be what rendering every pixel of the frame takes. A window sample's own time is mostly per-render
cost: its 1,536 pixels at 1x1 are 768 samples per device for a lane pool of 2,048 lanes, so the
pool runs as long as its slowest cone and its padding is paid for. The estimate renders instead
a strided sample of the frame (``sample_pixels``): blocks of up to 8 x 8 pixels, one at a
jittered place in each cell of a grid over the whole frame, at least ``MIN_BLOCKS`` of them and
at least ``MIN_SAMPLES`` samples, so that every device's pool fills many times over and the
hair's dense and sparse parts are sampled as the frame has them.
It is then

    whole-frame seconds = per-frame work + (the sample's pass seconds - its per-frame work)
                          x frame pixels / sample pixels

where the per-frame work is what a render builds once whatever its pixels: the transmittance
source (a light grid, a shadow map; ``RenderResult.shadows["build"]``). The BVH build stays
outside render times, as in the paper. ``hairjax.bench.frame_time`` checks the estimate
against renders of every pixel (``experiments/results/bench/frame_time.md``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["BLOCK", "METHOD", "MIN_BLOCKS", "MIN_SAMPLES", "FrameTime", "estimate", "sample_pixels"]

# At 1x1 on a 1024x1024 frame: 262,144 pixels, every 2nd each way; at 4x4 every 8th; at
# 16x16 every 32nd. A pool of 2,048 lanes per device then refills > 60 times per device.
MIN_SAMPLES = 1 << 18
BLOCK = 8  # the largest block, in pixels per side: neighbours share the hair they cross
# At least this many blocks: with fewer, each stands for a large part of the frame, and the
# hair's dense middle or sparse rim decides the estimate. Measured on straight.hair (bench
# frame_time): 16 centred 8x8 blocks of a 512x512 frame put its 16x16 rays at 1.52x the whole
# frame's time, 256 blocks its analytic 4x4 cones at 1.22x.
MIN_BLOCKS = 1024
SEED = 0  # the blocks' jitter within their cells: fixed, so a spec's sample is reproducible
# what the sample is, in words: in the render cache's keys and the tables' headers
METHOD = f"blocks of up to {BLOCK}x{BLOCK} pixels, at least {MIN_BLOCKS:,}, jittered in their cells"


def sample_pixels(width: int, height: int, rate: int, *, min_samples: int = MIN_SAMPLES,
                  block: int | None = None, seed: int = SEED) -> np.ndarray:
    """Frame pixel ids (``py * width + px``, int64, sorted) of the strided sample for a render
    at ``rate`` x ``rate``: one ``block`` x ``block`` block in each cell of ``stride`` x
    ``block`` pixels (``stride`` the largest integer keeping at least ``min_samples``
    samples), at a jittered place in its cell (stratified: unbiased for any hair layout); the
    whole frame when no stride above 1 keeps enough. ``block`` (default): the largest power of
    two up to ``BLOCK`` that still gives ``MIN_BLOCKS`` blocks."""
    need = -(-min_samples // (rate * rate)) if rate >= 1 and min_samples >= 1 else 0
    if block is None:
        block = BLOCK
        while block > 1 and need // (block * block) < MIN_BLOCKS:
            block //= 2
    if width < 1 or height < 1 or rate < 1 or block < 1 or min_samples < 1:
        raise ValueError(f"sample_pixels: width {width}, height {height}, rate {rate}, block "
                         f"{block} and min_samples {min_samples} must be >= 1")
    stride = max(1, math.isqrt(width * height // need))
    while stride > 1 and len(_grid(width, height, stride, block, seed)) < need:
        stride -= 1
    return _grid(width, height, stride, block, seed)


def _grid(width, height, stride, block, seed):
    if stride == 1:
        return np.arange(width * height, dtype=np.int64)
    cell = stride * block
    ny, nx = -(-height // cell), -(-width // cell)
    rng = np.random.default_rng(seed)
    off = rng.integers(0, cell - block + 1, (2, ny, nx))  # each block's corner in its cell
    y0 = np.arange(ny)[:, None] * cell + off[0]
    x0 = np.arange(nx)[None, :] * cell + off[1]
    d = np.arange(block)
    shape = (ny, nx, block, block)
    ys = np.broadcast_to(y0[..., None, None] + d[:, None], shape).reshape(-1)
    xs = np.broadcast_to(x0[..., None, None] + d[None, :], shape).reshape(-1)
    keep = (ys < height) & (xs < width)
    return np.unique(ys[keep] * width + xs[keep]).astype(np.int64)


@dataclasses.dataclass(frozen=True)
class FrameTime:
    """A whole-frame time estimate and what it is made of (seconds)."""

    seconds: float  # the estimate: per_frame + scaled
    per_frame: float  # work done once per frame (the transmittance source's build)
    scaled: float  # the sample's remaining pass seconds x frame pixels / sample pixels
    sample_seconds: float  # the sample render's pass seconds (build included)
    sample_pixels: int
    frame_pixels: int
    phases: dict  # trace / transmittance / shading, each scaled (transmittance with the build)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def estimate(timings: dict, shadows: dict, sample: int, frame: int) -> FrameTime:
    """The whole-frame time of a render whose ``sample`` pixels (of ``frame``) took ``timings``
    (a ``RenderResult.timings``: trace, transmittance, shading and their total) with the
    transmittance source ``shadows`` (``RenderResult.shadows``: its ``build`` is per frame)."""
    if not 0 < sample <= frame:
        raise ValueError(f"frame_time.estimate: sample pixels {sample} must be in 1..{frame}")
    scale = frame / sample
    build = float(shadows.get("build", 0.0))
    phases = {p: float(timings[p]) * scale for p in ("trace", "shading")}
    phases["transmittance"] = build + (float(timings["transmittance"]) - build) * scale
    total = float(timings["total"])
    return FrameTime(seconds=build + (total - build) * scale, per_frame=build,
                     scaled=(total - build) * scale, sample_seconds=total, sample_pixels=sample,
                     frame_pixels=frame, phases=phases)
