"""Render outputs: ``NAME.exr`` (linear float32), ``NAME.png`` (sRGB 8-bit), ``NAME.json``.

Guarantee of :func:`write_outputs`: when it returns, all three files are complete and new; when
it raises (any exception, KeyboardInterrupt included), every ``NAME.exr/png/json`` is as it was
before the call (absent if it was absent, the old file if there was one) and no temporary file
is left. All three are first written to hidden temporaries in ``out_dir`` (same filesystem, so
``os.replace`` is atomic); an existing target is hard-linked (or copied) to a backup before it is
replaced, and a failure while replacing puts the backups back. A reader never sees a partial
file. Only a hard kill (SIGKILL, power loss) or a second interrupt during the cleanup can leave
``.NAME.*.tmp.*``/``.bak.*`` files behind or a mix of old and new outputs; never a truncated
one. ``out_dir`` is created if needed and stays (empty) after a failure.

JSON: numpy/jax scalars and arrays become numbers and lists; NaN and +-inf become ``null`` (so
the file is always valid JSON, and a bad timing shows as ``null`` rather than breaking readers).
"""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
from pathlib import Path

import numpy as np

__all__ = ["read_exr", "srgb_encode", "to_json_data", "write_outputs"]


def srgb_encode(linear):
    """IEC 61966-2-1 encoding of linear values, clamped to [0, 1] (NaN -> 0), float64 out."""
    x = np.clip(np.nan_to_num(np.asarray(linear, np.float64), nan=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def to_json_data(v, where: str = "meta"):
    """``v`` as plain JSON data (module docstring); TypeError naming the key for anything else."""
    if hasattr(v, "__jax_array__") or type(v).__module__.startswith("jax"):
        v = np.asarray(v)
    if isinstance(v, np.ndarray):
        v = v.tolist()
    elif isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, dict):
        return {str(k): to_json_data(x, f"{where}.{k}") for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [to_json_data(x, f"{where}[{i}]") for i, x in enumerate(v)]
    if v is None or isinstance(v, (bool, int, str)):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"{where}: cannot write a value of type {type(v).__name__} to JSON")


def _write_exr(path: str, rgb: np.ndarray, extra: dict[str, np.ndarray]) -> None:
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGB": rgb, **extra}).write(path)


def _write_png(path: str, rgb8: np.ndarray) -> None:
    import matplotlib.image

    # matplotlib (Pillow) takes uint8 data as is: no rescaling, no contrast warning
    matplotlib.image.imsave(path, rgb8, format="png")


def _write_json(path: str, data) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write(json.dumps(data, indent=2, allow_nan=False) + "\n")


def read_exr(path) -> np.ndarray:
    """The RGB pixels ``[H, W, 3]`` float32 of an EXR file (as written by :func:`write_outputs`)."""
    import OpenEXR

    channels = OpenEXR.File(str(path), separate_channels=True).channels()
    try:
        rgb = [channels[c].pixels for c in "RGB"]
    except KeyError:
        raise ValueError(f"{path}: no R, G, B channels (has {sorted(channels)})") from None
    return np.stack(rgb, axis=-1).astype(np.float32, copy=False)


def _check(rgb, extra):
    rgb = np.ascontiguousarray(np.asarray(rgb, np.float32))
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise ValueError(f"rgb must be [H, W, 3], got shape {rgb.shape}")
    out = {}
    for k, v in (extra or {}).items():
        v = np.ascontiguousarray(np.asarray(v, np.float32))
        if k in ("R", "G", "B", "RGB") or not k or v.shape != rgb.shape[:2]:
            raise ValueError(f"extra EXR channel {k!r}: needs a new name and shape "
                             f"{rgb.shape[:2]}, got {v.shape}")
        out[k] = v
    return rgb, out


def write_outputs(out_dir, name: str, rgb, meta: dict, extra_exr_channels=None) -> dict:
    """Write ``NAME.exr``, ``NAME.png``, ``NAME.json`` in ``out_dir`` all-or-nothing (module
    docstring); returns ``{"exr": path, "png": path, "json": path}``."""
    if not name or set(name) & set("/\\") or name in (".", ".."):
        raise ValueError(f"output name {name!r} must be a file name")
    rgb, extra = _check(rgb, extra_exr_channels)
    data = to_json_data(meta)  # before touching the disk: a bad meta fails cheaply
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rgb8 = np.round(srgb_encode(rgb) * 255.0).astype(np.uint8)
    writers = {"exr": lambda p: _write_exr(p, rgb, extra), "png": lambda p: _write_png(p, rgb8),
               "json": lambda p: _write_json(p, data)}
    targets = {ext: str(out_dir / f"{name}.{ext}") for ext in writers}
    temps: dict[str, str] = {}
    backups: dict[str, str] = {}
    replaced: list[str] = []
    try:
        for ext, write in writers.items():
            temps[ext] = _new_file(out_dir, name, "tmp", ext)
            write(temps[ext])
        for ext in writers:
            if os.path.exists(targets[ext]):
                backups[ext] = _new_file(out_dir, name, "bak", ext)
                _backup(targets[ext], backups[ext])
        for ext in writers:
            replaced.append(ext)  # first: an interrupt right after the replace must undo it
            os.replace(temps[ext], targets[ext])
    except BaseException:
        for ext in replaced:  # put the old files back, or remove the new ones
            if ext in backups:
                # a no-op when the target is still the old file (a hard link of the backup);
                # the finally clause then removes the backup's name
                _quiet(os.replace, backups[ext], targets[ext])
            else:
                _quiet(os.unlink, targets[ext])
        raise
    finally:
        for p in (*temps.values(), *backups.values()):
            _quiet(os.unlink, p)
    return targets


def _new_file(out_dir: Path, name: str, kind: str, ext: str) -> str:
    # open(..., "x") rather than mkstemp: mkstemp's mode 0600 would survive os.replace
    for _ in range(100):
        path = str(out_dir / f".{name}.{secrets.token_hex(6)}.{kind}.{ext}")
        try:
            open(path, "x").close()
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"{out_dir}: cannot create a temporary file for {name}.{ext}")


def _backup(target: str, path: str) -> None:
    try:
        os.unlink(path)
        os.link(target, path)  # no copy, and the target stays in place meanwhile
    except OSError:
        shutil.copy2(target, path)


def _quiet(fn, *args) -> None:
    # cleanup must not replace the error that caused it
    try:
        fn(*args)
    except OSError:
        pass
