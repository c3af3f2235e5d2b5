"""Scene loading: the shared hair-data folder and a config's ``Hair``, grown or read."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hairjax.errors import ConfigError

__all__ = ["data_dir", "load_hair", "subsample_strands"]


def data_dir() -> Path:
    """The shared hair-data folder: ``$HAIRJAX_DATA``, else the first ``shared/data/hair`` found
    in the working directory, the package's folder, or any folder above them."""
    env = os.environ.get("HAIRJAX_DATA")
    if env:
        return Path(env).expanduser()
    for start in (Path.cwd(), Path(__file__).resolve().parent):
        for d in (start, *start.parents):
            if (d / "shared" / "data" / "hair").is_dir():
                return d / "shared" / "data" / "hair"
    raise ConfigError("no hair data folder: set HAIRJAX_DATA or provide ../shared/data/hair")


def load_hair(scene):
    """A ``SceneConfig``'s ``Hair``: grown procedurally, or read from its file (and
    strand-subsampled); ``scene.transparency`` replaces every segment's when given."""
    if scene.file is None:
        from hairjax.scenes import make_scene
        hair = make_scene(scene.procedural or "straight", scale=scene.scale, seed=scene.seed)
    else:
        from hairjax.hairfile import read_hair
        hair = read_hair(scene.path())
        if scene.scale < 1.0:
            hair = subsample_strands(hair, scene.scale, scene.seed)
    if scene.transparency is not None:  # one value for all: no per-point array is kept
        hair = hair.replace(transparency=None, default_transparency=scene.transparency)
    return hair


def subsample_strands(hair, scale: float, seed: int):
    """A seeded random ``scale`` fraction of the strands (at least one), in their file order."""
    s = hair.num_strands
    keep = np.sort(np.random.default_rng(seed).choice(s, max(1, round(scale * s)), replace=False))
    counts = np.diff(hair.strand_offsets)[keep]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(hair.strand_offsets.dtype)
    idx = np.repeat(hair.strand_offsets[keep] - offsets[:-1], counts) + np.arange(offsets[-1])
    pick = {n: getattr(hair, n)[idx] for n in ("thickness", "transparency", "colors")
            if getattr(hair, n) is not None}
    return hair.replace(points=hair.points[idx], strand_offsets=offsets, **pick)

