"""The bias of holding visibility fixed (``hairjax.diff.bias``): the fixed-fragment gradient
against finite differences that re-trace the walk, on the tiny scene of test_grad.py."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_grad import tiny_config

from hairjax.diff import differentiable
from hairjax.diff.api import Differentiable
from hairjax.diff.bias import group_components, held_shadows, visibility_bias

# against the re-traced differences (new fragments, new shadow rays); the light's shadows jump
# as it turns (measured 0.85 here), which no fixed record follows: no bound
MIN_COSINE = {"appearance": 0.99, "radius": 0.99, "points": 0.95, "light": None}
# against the same differences with the recorded shadows held on the fragments they share:
# what is left is the bias of holding visibility fixed alone (measured: appearance, radius and
# light 1 - 1e-12, points 0.9991)
MIN_HELD = {"appearance": 0.9999, "radius": 0.9999, "points": 0.999, "light": 0.9999}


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
    assert MIN_COSINE[group] is None or b.cosine >= MIN_COSINE[group], b
    assert b.held_cosine >= MIN_HELD[group], b
    if group == "light":  # the shadows are the whole of its bias
        assert b.cosine < 0.99 and abs(b.held_ratio - 1.0) < 1e-3, b


@pytest.mark.slow
@pytest.mark.parametrize("group", list(MIN_COSINE))
def test_fixed_visibility_gradient_follows_the_retraced_one_all_components(walk, group):
    f, params = walk
    b = visibility_bias(f, params, group_components(params, f, points_of=4)[group])
    assert MIN_COSINE[group] is None or b.cosine >= MIN_COSINE[group], b
    assert b.held_cosine >= MIN_HELD[group], b


def test_held_shadows_puts_the_recorded_transmittance_on_the_shared_fragments_only(walk):
    f, params = walk
    ft = f.retrace(params)  # the same walk: every fragment shared
    rec = ft.record
    n = rec.fragments
    zero = Differentiable(ft.static, ft.consts,
                          dataclasses.replace(rec, shadow=jnp.zeros_like(rec.shadow)))
    got = np.asarray(held_shadows(zero, f).record.shadow)
    np.testing.assert_array_equal(got[:n], np.asarray(f.record.shadow)[:n])
    assert np.asarray(f.record.shadow)[:n].max() > 0
    # a fragment the base walk lacks (its slot moved to one no fragment has) keeps its own
    slots = np.asarray(f.record.frag_slot).copy()
    slots[0] = f.record.height * f.record.width * f.record.spp * f.record.k + 7
    base = Differentiable(f.static, f.consts,
                          dataclasses.replace(f.record, frag_slot=jnp.asarray(slots)))
    got = np.asarray(held_shadows(zero, base).record.shadow)
    np.testing.assert_array_equal(got[0], 0.0)
    np.testing.assert_array_equal(got[1:n], np.asarray(f.record.shadow)[1:n])
