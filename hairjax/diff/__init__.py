"""Gradients of the cone-traced image (``docs/gradients.md``).

``differentiable(config)`` returns ``(f, params)``: ``f(params)`` is the image as a pure
function of the ``Params`` pytree (colours, shading weights, lights, radii, control points),
with the forward walk's visibility and shadow transmittance held fixed; ``jax.grad`` and
``jax.vjp`` of any loss of it work.
"""

from hairjax.diff.api import Differentiable, differentiable, gradient_config
from hairjax.diff.params import GROUPS, Params

__all__ = ["GROUPS", "Differentiable", "Params", "differentiable", "gradient_config"]
