"""A full frame measured on a sample of small windows (numpy only).

Rendering every pixel of a 1024x1024 frame at full hair density costs far more than a CPU run
can spend on each of a table's renders; a seeded, stratified sample of small windows estimates
the frame's error at a fraction of it. The frame is cut into a grid of ``windows`` cells (as
near square as the count's factors allow); each cell holds ONE ``size`` x ``size`` window at a
jittered position inside it, so the sample covers the whole frame evenly, hair and background
as the frame has them. Every window carries a ``margin`` of pixels on each side that is
rendered but not counted: FLIP filters over several pixels, and the margin gives its filters
real neighbours at the interior's edge. The windows depend only on (frame, count, size, margin,
seed), so every render of a scene sees the same pixels and images compare pixel for pixel.

Rendered pixels are laid out as a *mosaic* [ny * S, nx * S] (S = size + 2 margin): each window
with its margin in its cell's place in the grid, so the mosaic is a viewable image (the cache
stores it) and one FLIP call covers every window (neighbouring windows' margins abut).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Windows", "grid_shape", "sample_windows", "spec_windows"]


def grid_shape(count: int, width: int, height: int) -> tuple[int, int]:
    """(nx, ny) with nx * ny == count whose cell aspect is nearest a square on the frame."""
    best = None
    for ny in range(1, count + 1):
        if count % ny:
            continue
        nx = count // ny
        err = abs(math.log((width / nx) / (height / ny)))
        if best is None or err < best[0]:
            best = (err, nx, ny)
    return best[1], best[2]


@dataclass(frozen=True)
class Windows:
    """``count`` windows of ``size`` x ``size`` (interior) with ``margin``, in a frame."""

    width: int  # frame pixels across
    height: int  # frame pixels down
    size: int
    margin: int
    grid: tuple[int, int]  # (nx, ny) cells
    origins: np.ndarray  # [count, 2] int (x0, y0) of each interior's top-left pixel, cell order

    @property
    def count(self) -> int:
        return len(self.origins)

    @property
    def span(self) -> int:
        """Pixels across a window with its margins."""
        return self.size + 2 * self.margin

    @property
    def fraction(self) -> float:
        """Share of the frame's pixels the interiors count."""
        return self.count * self.size ** 2 / (self.width * self.height)

    @property
    def rendered_fraction(self) -> float:
        return self.count * self.span ** 2 / (self.width * self.height)

    def pixel_ids(self) -> np.ndarray:
        """int64 [ny * S * nx * S] frame pixel ids (``py * width + px``) in mosaic row-major
        order: the ``pixels`` of ``driver.render``."""
        nx, ny = self.grid
        s, m = self.span, self.margin
        x0 = self.origins[:, 0].reshape(ny, nx) - m
        y0 = self.origins[:, 1].reshape(ny, nx) - m
        d = np.arange(s)
        # [ny, s, nx, s]: cell row, row in window, cell column, column in window
        px = x0[:, None, :, None] + d[None, None, None, :]
        py = y0[:, None, :, None] + d[None, :, None, None]
        px, py = np.broadcast_arrays(px, py)
        return (py * self.width + px).reshape(-1).astype(np.int64)

    def mosaic(self, rows) -> np.ndarray:
        """[ny * S, nx * S, ...] of rows [P, ...] in ``pixel_ids`` order."""
        rows = np.asarray(rows)
        nx, ny = self.grid
        return rows.reshape((ny * self.span, nx * self.span) + rows.shape[1:])

    def interior(self) -> np.ndarray:
        """bool [ny * S, nx * S]: the mosaic's counted pixels (each window's interior)."""
        one = np.zeros((self.span, self.span), bool)
        m = self.margin
        one[m:m + self.size, m:m + self.size] = True
        return np.tile(one, (self.grid[1], self.grid[0]))

    def tiles(self, mosaic) -> np.ndarray:
        """[count, S, S, ...] the windows (with margins) of a mosaic, cell order."""
        a = np.asarray(mosaic)
        nx, ny = self.grid
        s = self.span
        a = a.reshape((ny, s, nx, s) + a.shape[2:])
        return np.moveaxis(a, 2, 1).reshape((nx * ny, s, s) + a.shape[4:])

    def describe(self) -> dict:
        return {"count": self.count, "size": self.size, "margin": self.margin,
                "grid": list(self.grid), "frame": [self.width, self.height],
                "fraction": self.fraction, "rendered_fraction": self.rendered_fraction}


def sample_windows(width: int, height: int, count: int, size: int, margin: int = 0,
                   seed: int = 0) -> Windows:
    """The stratified sample: one window per cell of ``grid_shape``'s grid, its position (with
    the margin) uniform over the places that keep it inside its cell, from ``seed``.

    Raises ValueError when a cell cannot hold a window and its margins."""
    if count < 1 or size < 1 or margin < 0:
        raise ValueError(f"windows: count {count} and size {size} must be >= 1, margin "
                         f"{margin} >= 0")
    nx, ny = grid_shape(count, width, height)
    span = size + 2 * margin
    # integer cell bounds: cell i spans [floor(i W / n), floor((i + 1) W / n))
    xs = np.arange(nx + 1) * width // nx
    ys = np.arange(ny + 1) * height // ny
    if np.diff(xs).min() < span or np.diff(ys).min() < span:
        raise ValueError(f"windows: {count} windows ({nx}x{ny} cells of about "
                         f"{width // nx}x{height // ny}) cannot each hold {size}x{size} plus a "
                         f"margin of {margin} in a {width}x{height} frame")
    rng = np.random.default_rng(seed)
    origins = np.empty((count, 2), np.int64)
    for j in range(ny):
        for i in range(nx):
            x = rng.integers(xs[i], xs[i + 1] - span + 1)
            y = rng.integers(ys[j], ys[j + 1] - span + 1)
            origins[j * nx + i] = (x + margin, y + margin)
    return Windows(width, height, size, margin, (nx, ny), origins)


def spec_windows(spec) -> Windows | None:
    """An experiment spec's window sample (``windows``, ``window``, ``window_margin``, ``seed``
    over its ``width`` x ``height`` frame), or None when it renders whole frames."""
    if not spec.windows:
        return None
    return sample_windows(spec.width, spec.height, spec.windows, spec.window,
                          spec.window_margin, spec.seed)
