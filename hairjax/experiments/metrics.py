"""Image error metrics over the counted pixels: RMS, FLIP and SSIM (numpy, scikit-image, flip).

All three take linear images [H, W, 3] clipped to [0, 1]. On a window sample
(``windows.Windows``) they are computed on each window with its margin and averaged over the
interiors only; without windows (``wins=None``) over the whole image.

- RMS: over pixels and channels, percent of [0, 1] (the paper's measure).
- FLIP (LDR, ``flip_evaluator``, default 67 pixels per degree): the mean of the FLIP error map.
  FLIP is evaluated per window, window and margin alone. One call covers all windows: each is
  edge-padded by ``flip_pad`` pixels (the reach of FLIP's filters, which pad by repeating the
  edge) and the padded windows are laid side by side, so no window's filters see another's
  pixels and every window's map equals its own evaluation (``tests/test_windows.py``).
- SSIM (``skimage.metrics.structural_similarity``, 7x7 uniform windows, data range 1)
  of the sRGB-encoded images (what a viewer compares), per window, its map averaged over the
  interior.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["error_metrics", "flip_map", "flip_pad", "rms_percent", "srgb", "ssim_mean"]

FLIP_PPD = 67.0


def _clip(a) -> np.ndarray:
    return np.clip(np.asarray(a, np.float64), 0.0, 1.0)


def srgb(linear) -> np.ndarray:
    """sRGB encoding of linear values in [0, 1]."""
    x = _clip(linear)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def rms_percent(a, b, mask=None) -> float:
    """RMS difference in percent of [0, 1] over pixels (``mask`` True) and channels."""
    d = (_clip(a) - _clip(b)) ** 2
    if mask is not None:
        d = d[np.asarray(mask, bool)]
    return float(np.sqrt(np.mean(d)) * 100.0)


def flip_pad(ppd: float = FLIP_PPD) -> int:
    """Pixels FLIP's filters reach from a pixel: its spatial (CSF) filter's radius
    ceil(3 sqrt(0.04 / (2 pi^2)) ppd), which exceeds its feature filter's (3 x 0.5 x 0.082 ppd)."""
    return math.ceil(3.0 * math.sqrt(0.04 / (2.0 * math.pi ** 2)) * ppd)


def _flip(ref, test, ppd) -> np.ndarray:
    import flip_evaluator

    emap, _, _ = flip_evaluator.evaluate(
        np.ascontiguousarray(ref, np.float32), np.ascontiguousarray(test, np.float32), "LDR",
        inputsRGB=False, applyMagma=False, computeMeanError=False, parameters={"ppd": ppd})
    return np.asarray(emap)[..., 0]


def flip_map(ref, test, wins=None, ppd: float = FLIP_PPD) -> np.ndarray:
    """FLIP error map [H, W] of ``test`` against ``ref`` (linear): of the whole image, or of
    each window of a mosaic evaluated alone (see the module docstring)."""
    ref, test = _clip(ref), _clip(test)
    if wins is None:
        return _flip(ref, test, ppd)
    p, s = flip_pad(ppd), wins.span
    pad = lambda t: np.pad(t, ((0, 0), (p, p), (p, p), (0, 0)), mode="edge")
    tr, tt = pad(wins.tiles(ref)), pad(wins.tiles(test))  # [n, S + 2p, S + 2p, 3]
    n, q = tr.shape[0], s + 2 * p
    strip = lambda t: np.moveaxis(t, 0, 1).reshape(q, n * q, 3)  # windows side by side
    emap = _flip(strip(tr), strip(tt), ppd).reshape(q, n, q)
    tiles = np.moveaxis(emap, 1, 0)[:, p:p + s, p:p + s]  # [n, S, S]
    nx, ny = wins.grid
    return np.moveaxis(tiles.reshape(ny, nx, s, s), 2, 1).reshape(ny * s, nx * s)


def ssim_map(ref, test, wins=None) -> np.ndarray:
    """SSIM map [H, W] of the sRGB-encoded images (mean over channels), per window."""
    from skimage.metrics import structural_similarity

    ref, test = srgb(ref), srgb(test)

    def one(a, b):
        _, m = structural_similarity(a, b, data_range=1.0, channel_axis=-1, full=True,
                                     win_size=min(7, (min(a.shape[:2]) - 1) // 2 * 2 + 1))
        return m.mean(axis=-1)

    if wins is None:
        return one(ref, test)
    tiles = np.stack([one(a, b) for a, b in zip(wins.tiles(ref), wins.tiles(test))])
    nx, ny = wins.grid
    s = wins.span
    return np.moveaxis(tiles.reshape(ny, nx, s, s), 2, 1).reshape(ny * s, nx * s)


def ssim_mean(ref, test, wins=None) -> float:
    m = ssim_map(ref, test, wins)
    return float(m[wins.interior()].mean() if wins is not None else m.mean())


def error_metrics(ref, test, wins=None, flip=True) -> dict:
    """{"rms": percent, "flip": mean FLIP, "ssim": mean SSIM} over the counted pixels."""
    mask = None if wins is None else wins.interior()
    out = {"rms": rms_percent(test, ref, mask), "ssim": ssim_mean(ref, test, wins)}
    if flip:
        fm = flip_map(ref, test, wins)
        out["flip"] = float(fm[mask].mean() if mask is not None else fm.mean())
    return out
