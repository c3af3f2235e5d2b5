"""The whole frame's render time, estimated from a render of a pixel sample spread over it.

A table's errors come from a window sample (``windows``), a few thousand pixels; its times must
be what rendering every pixel of the frame takes. A window sample's own time is mostly per-render
cost: its 1,536 pixels at 1x1 are 768 samples per device for a lane pool of 2,048 lanes, so the
pool runs as long as its slowest cone and its padding is paid for. The estimate renders instead
a strided sample of the frame (``sample_pixels``): blocks of ``block`` x ``block`` pixels on a
grid over the whole frame, holding at least ``MIN_SAMPLES`` samples, so that every device's pool
fills many times over and the hair's dense and sparse parts are sampled as the frame has them.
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

__all__ = ["BLOCK", "MIN_SAMPLES", "FrameTime", "estimate", "sample_pixels"]

# At 1x1 on a 1024x1024 frame: 262,144 pixels, every 2nd each way; at 4x4 every 8th; at
# 16x16 every 32nd. A pool of 2,048 lanes per device then refills > 60 times per device.
MIN_SAMPLES = 1 << 18
BLOCK = 8  # pixels per side of a sampled block: neighbours share the hair they cross


def sample_pixels(width: int, height: int, rate: int, *, min_samples: int = MIN_SAMPLES,
                  block: int = BLOCK) -> np.ndarray:
    """Frame pixel ids (``py * width + px``, int64, sorted) of the strided sample for a render
    at ``rate`` x ``rate``: ``block`` x ``block`` blocks every ``stride`` x ``block`` pixels
    each way (``stride`` the largest integer keeping at least ``min_samples`` samples), each
    block placed at its cell's centre; the whole frame when no stride above 1 keeps enough."""
    if width < 1 or height < 1 or rate < 1 or block < 1 or min_samples < 1:
        raise ValueError(f"sample_pixels: width {width}, height {height}, rate {rate}, block "
                         f"{block} and min_samples {min_samples} must be >= 1")
    need = -(-min_samples // (rate * rate))  # pixels
    stride = max(1, math.isqrt(width * height // need))
    while stride > 1 and len(_grid(width, height, stride, block)) < need:
        stride -= 1
    return _grid(width, height, stride, block)


def _grid(width, height, stride, block):
    if stride == 1:
        return np.arange(width * height, dtype=np.int64)
    cell = stride * block

    def axis(n):
        starts = np.arange(0, n, cell) + (cell - block) // 2
        px = (starts[:, None] + np.arange(block)[None]).reshape(-1)
        return px[px < n]

    xs, ys = axis(width), axis(height)
    return (ys[:, None] * width + xs[None, :]).reshape(-1).astype(np.int64)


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
