"""On-disk render cache: ``KEY.exr`` (RGB, alpha, per-pixel test counts), ``KEY.png``, ``KEY.json``.

The key is a SHA-256 of everything a render's pixels and times depend on: the full resolved
render config (scene, camera, image, render settings, lights, shading), the frame index, the
content of the ``.hair`` file when there is one, a fingerprint of the renderer's source (every
``hairjax/**/*.py`` but the experiment, cluster, benchmark and CLI code, and for a ray render also but
the cone-only modules, so a changed tracer never reuses an old image while a cone-tracer edit keeps the
expensive references) and the jax backend and device kind (a GPU time never stands in for a CPU one). A re-run
therefore reuses a reference (or any other render) exactly when it would have rendered the same
thing; ``--rerender`` ignores what is stored and replaces it.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
from pathlib import Path

import numpy as np

from hairjax.paths import cache_dir
from hairjax.renderer.output import write_outputs
from hairjax.renderer.result import RenderResult

__all__ = ["RenderCache", "cache_label", "code_fingerprint", "default_cache_dir", "environment",
           "render_key"]

_PACKAGE = Path(__file__).resolve().parents[1]
# not run by a render: the gradient path (diff) records its own walk and renders nothing cached;
# provenance only reads the git commit
_NOT_RENDERER = ("experiments", "bench", "cli.py", "cluster", "diff", "provenance.py")
# Modules only the cone tracer runs: an edit to them leaves ray renders (the references) valid.
# (renderer/tiles.py reads MASK_POINTS from renderer/mask.py for a mask composite's memory only.)
CONE_ONLY = ("renderer/conetrace.py", "renderer/mask.py", "traverse/cone.py", "geometry/cone.py",
             "geometry/coverage.py")


@functools.lru_cache(maxsize=4)
def code_fingerprint(method: str = "cone") -> str:
    """Hash of the renderer source a ``method`` render runs: every hairjax/**/*.py but the
    experiment, cluster, benchmark and CLI code and, for "ray", the cone-only modules (``CONE_ONLY``)."""
    h = hashlib.sha256()
    for p in sorted(_PACKAGE.rglob("*.py")):
        rel = p.relative_to(_PACKAGE).as_posix()
        if rel.split("/")[0] in _NOT_RENDERER or (method == "ray" and rel in CONE_ONLY):
            continue
        h.update(rel.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=32)
def _file_digest(path: str, size: int, mtime: float) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def file_digest(path) -> str:
    st = os.stat(path)
    return _file_digest(str(path), st.st_size, st.st_mtime)


@functools.lru_cache(maxsize=1)
def environment() -> dict:
    import jax

    dev = jax.devices()[0]
    return {"backend": jax.default_backend(), "device": getattr(dev, "device_kind", str(dev)),
            "jax": jax.__version__, "cpus": os.cpu_count(), "machine": platform.machine(),
            "python": platform.python_version()}


def render_key(cfg, frame: int, pixels=None, env: dict | None = None) -> str:
    """The cache key of rendering ``cfg`` (a resolved Config) as repeat number ``frame``;
    ``pixels``: a JSON-able description of the pixel subset rendered (the window sample);
    ``env``: the ``environment()`` of the process that renders it (default this one's)."""
    d = cfg.to_dict()
    d.pop("name", None)
    d.pop("output", None)
    # Samples per tile never change the image (tests/test_compile_cache.py), and each table
    # sets them from its own rates (``Runner.tile_samples``): the tables still share renders.
    d["render"].pop("tile_samples", None)
    if cfg.scene.file is not None:
        d["scene"]["file_sha256"] = file_digest(cfg.scene.path())
    env = env or environment()
    payload = {"config": d, "frame": frame, "code": code_fingerprint(cfg.render.method),
               "backend": env["backend"], "device": env["device"]}
    if pixels is not None:  # absent for whole images: their keys stay as they were
        payload["pixels"] = pixels
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


CACHE_ENV = "HAIRJAX_EXPERIMENT_CACHE"


def default_cache_dir() -> Path:
    """``$HAIRJAX_EXPERIMENT_CACHE``, else ``experiments`` under the user's cache home
    (``hairjax.paths.cache_dir``)."""
    return cache_dir("experiments", CACHE_ENV)


def cache_label(root) -> str:
    """How results name the render cache in ``root`` without this machine's paths: by where
    ``default_cache_dir`` found it (``$HAIRJAX_EXPERIMENT_CACHE``,
    ``$XDG_CACHE_HOME/hairjax/experiments`` or ``~/.cache/hairjax/experiments``), as given when
    it is a relative path, else "the --cache folder"."""
    root = Path(root)
    if root == default_cache_dir():
        if os.environ.get(CACHE_ENV):
            return f"${CACHE_ENV}"
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        return ("$XDG_CACHE_HOME" if xdg and Path(xdg).is_absolute() else "~/.cache") + (
            "/hairjax/experiments")
    return root.as_posix() if not root.is_absolute() else "the --cache folder"


class RenderCache:
    """Renders by key in ``root``; ``read=False`` stores but never returns a stored render."""

    def __init__(self, root, read: bool = True):
        self.root = Path(root)
        self.read = read

    def paths(self, key: str) -> dict:
        return {ext: self.root / f"{key}.{ext}" for ext in ("exr", "png", "json")}

    def get(self, key: str) -> dict | None:
        """``{"meta": dict, "image", "alpha", "tests"}`` or None when absent or unreadable."""
        p = self.paths(key)
        if not self.read or not (p["exr"].exists() and p["json"].exists()):
            return None
        try:
            meta = json.loads(p["json"].read_text())
            arrays = read_channels(p["exr"])
        except (OSError, ValueError, KeyError):
            return None
        return {"meta": meta, **arrays}

    def put(self, key: str, result: RenderResult, meta: dict) -> Path:
        """Store ``result``'s EXR (RGB and ``result.channels()``), PNG and ``meta`` as JSON."""
        paths = write_outputs(self.root, key, result.image, meta, result.channels())
        return Path(paths["exr"])


def read_channels(path) -> dict:
    """image [H, W, 3], alpha [H, W], tests [H, W, 2] int64 of a cached EXR."""
    import OpenEXR

    ch = OpenEXR.File(str(path), separate_channels=True).channels()
    image = np.stack([ch[c].pixels for c in "RGB"], axis=-1).astype(np.float32)
    tests = np.stack([ch["node_tests"].pixels, ch["prim_tests"].pixels], axis=-1)
    return {"image": image, "alpha": np.asarray(ch["A"].pixels, np.float32),
            "tests": np.rint(tests).astype(np.int64)}
