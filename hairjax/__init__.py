"""hairjax: cone tracing and hybrid AABB/OBB BVHs for hair rendering, in JAX.

    import hairjax
    result = hairjax.render(hairjax.load_config("configs/default.toml"))
    result.image  # [H, W, 3] float32, linear RGB

The rendering names (``render``, ``prepare``, ``load_config``, ``RenderResult``, ``Scene``,
and ``differentiable``: the cone-traced image as a function of its parameters,
``docs/gradients.md``) load on first use, so ``import hairjax`` does not start jax: the CLI
still sets the host device count before jax does (``hairjax.runtime``).
"""

from hairjax.errors import ConfigError, HairFileError, HairjaxError, StatusError
from hairjax.hair import Hair, Segments, segments_of

# name -> (module, attribute), imported when first asked for
_LAZY = {
    "load_config": ("hairjax.config", "load_config"),
    "Config": ("hairjax.config", "Config"),
    "render": ("hairjax.api", "render"),
    "prepare": ("hairjax.api", "prepare"),
    "differentiable": ("hairjax.diff", "differentiable"),
    "RenderResult": ("hairjax.renderer.result", "RenderResult"),
    "Scene": ("hairjax.renderer.prepare", "Scene"),
}

__all__ = [
    "Config",
    "ConfigError",
    "Hair",
    "HairFileError",
    "HairjaxError",
    "RenderResult",
    "Scene",
    "Segments",
    "StatusError",
    "differentiable",
    "load_config",
    "prepare",
    "render",
    "segments_of",
]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hairjax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
