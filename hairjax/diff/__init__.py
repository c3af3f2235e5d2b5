"""Gradients of the cone-traced image (``docs/gradients.md``).

``differentiable(config)`` returns ``(f, params)``: ``f(params)`` is the image as a pure
function of the ``Params`` pytree (colours, shading weights, lights, radii, control points),
with the forward walk's visibility and shadow transmittance held fixed; ``jax.grad`` and
``jax.vjp`` of any loss of it work.

The names load lazily, so that the CLI's parser (``diff.fit.add_fit_parser``) imports no jax.
"""

from hairjax.diff.groups import GROUPS

__all__ = ["GROUPS", "Differentiable", "Params", "differentiable", "gradient_config"]


def __getattr__(name):
    if name in ("Differentiable", "differentiable", "gradient_config"):
        from hairjax.diff import api

        return getattr(api, name)
    if name == "Params":
        from hairjax.diff.params import Params

        return Params
    raise AttributeError(f"module 'hairjax.diff' has no attribute {name!r}")
