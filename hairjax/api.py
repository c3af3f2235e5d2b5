"""The Python entry points a notebook uses: ``hairjax.render`` and ``hairjax.prepare``.

    import hairjax
    cfg = hairjax.load_config("configs/default.toml")
    result = hairjax.render(cfg)  # result.image: [H, W, 3] float32 linear RGB

A config is a :class:`hairjax.config.Config` or the path of a TOML file (with ``overrides`` in
``--set`` form). For a scene rendered many times (a rate sweep, several cameras of one groom),
``prepare`` once and hand the scene to every ``render``: the hair, its BVH and the lights stay
on the device.
"""

from __future__ import annotations

import os

from hairjax.config import Config, load_config
from hairjax.renderer.driver import RenderResult, Scene
from hairjax.renderer.driver import prepare as _prepare
from hairjax.renderer.driver import render as _render

__all__ = ["prepare", "render"]


def _config(config, overrides) -> Config:
    if isinstance(config, Config):
        if overrides:
            from hairjax.config import config_from_dict

            return config_from_dict(config.to_dict(), overrides=list(overrides))
        return config
    if isinstance(config, (str, os.PathLike)):
        return load_config(config, list(overrides or ()))
    raise TypeError(f"hairjax: a config is a hairjax.config.Config or a TOML file's path, not "
                    f"{type(config).__name__}")


def prepare(config, overrides=()) -> Scene:
    """The device-side scene of ``config``: its hair's segments, the camera, the lights and the
    BVH (``render.bvh``), built once for any number of renders of it."""
    return _prepare(_config(config, overrides))


def render(config, scene: Scene | None = None, *, overrides=(), pixels=None,
           progress: bool = False) -> RenderResult:
    """Render ``config`` (a ``Config`` or a TOML path; ``overrides`` as ``--set`` takes them,
    e.g. ``["render.rate=2"]``): a :class:`~hairjax.renderer.result.RenderResult` whose
    ``image`` is [H, W, 3] float32 linear RGB, ``alpha`` [H, W], with the render's timings,
    counters and status. ``scene`` from :func:`prepare` skips the scene set-up; ``pixels``
    renders only those frame pixel ids (rows of the arrays in their order); ``progress`` shows
    a bar over the tiles."""
    return _render(_config(config, overrides), scene, pixels=pixels, progress=progress)
