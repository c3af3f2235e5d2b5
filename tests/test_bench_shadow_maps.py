"""bench.shadow_maps' error split: the mean difference (bias) and the RMS left after 8x8-pixel
means, on patterns with a known answer."""

import numpy as np

from hairjax.bench.shadow_maps import error_parts


def test_pixel_noise_vanishes_at_the_coarse_scale_and_a_bias_does_not():
    ref = np.full((32, 32, 3), 0.5)
    checker = (np.indices((32, 32)).sum(axis=0) % 2 * 2 - 1)[..., None] * 0.1  # +-0.1
    bias, coarse = error_parts(ref + checker, ref)
    assert abs(bias) < 1e-9 and coarse < 1e-9
    bias, coarse = error_parts(ref + 0.03, ref)
    np.testing.assert_allclose([bias, coarse], [3.0, 3.0])
    half = ref.copy()
    half[:16] += 0.1  # a misplaced shadow the size of 2 x 4 blocks: kept at the coarse scale
    bias, coarse = error_parts(half, ref)
    np.testing.assert_allclose([bias, coarse], [5.0, 100 * np.sqrt(0.5 * 0.01)])


def test_values_are_clipped_to_the_unit_range_first():
    ref = np.zeros((8, 8, 3))
    bias, coarse = error_parts(ref + 2.0, ref - 1.0)
    np.testing.assert_allclose([bias, coarse], [100.0, 100.0])
