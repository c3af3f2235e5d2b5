"""The bias of holding visibility fixed (``hairjax.diff.bias``): the fixed-fragment gradient
against finite differences that re-trace the walk, on the tiny scene of test_grad.py."""

import jax
import jax.numpy as jnp
import pytest
from test_grad import tiny_config

from hairjax.diff import differentiable
from hairjax.diff.bias import group_components, visibility_bias

MIN_COSINE = {"appearance": 0.99, "radius": 0.99, "points": 0.95}


@pytest.fixture(scope="module")
def walk():
    return differentiable(tiny_config(), dtype=jnp.float64)


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


@pytest.mark.parametrize("group", list(MIN_COSINE))
def test_fixed_visibility_gradient_follows_the_retraced_one(walk, group):
    f, params = walk
    comps = group_components(params, f, points_of=1)[group][:8]
    b = visibility_bias(f, params, comps)
    print(f"{group}: cosine {b.cosine:.4f}, norm ratio {b.ratio:.3f}, "
          f"fragment set changes on {100 * b.changed:.2f}% of pixels")
    assert b.cosine >= MIN_COSINE[group], b


@pytest.mark.slow
@pytest.mark.parametrize("group", list(MIN_COSINE))
def test_fixed_visibility_gradient_follows_the_retraced_one_all_components(walk, group):
    f, params = walk
    b = visibility_bias(f, params, group_components(params, f, points_of=4)[group])
    assert b.cosine >= MIN_COSINE[group], b
