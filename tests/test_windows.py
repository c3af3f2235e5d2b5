"""The window sample of a frame (deterministic, stratified, inside the frame), the render of a
pixel subset (the same bits as those pixels of the whole frame) and the metrics over windows
(FLIP per window alone, SSIM and RMS over the interiors)."""

import numpy as np
import pytest
import tiny

from hairjax.experiments import metrics
from hairjax.experiments.windows import grid_shape, sample_windows
from hairjax.renderer import driver


def test_windows_are_deterministic_stratified_and_inside_the_frame():
    w = sample_windows(300, 200, 24, 6, margin=3, seed=7)
    assert w.grid == grid_shape(24, 300, 200) == (6, 4)
    np.testing.assert_array_equal(w.origins, sample_windows(300, 200, 24, 6, 3, 7).origins)
    assert not np.array_equal(w.origins, sample_windows(300, 200, 24, 6, 3, 8).origins)
    nx, ny = w.grid
    xs, ys = np.arange(nx + 1) * 300 // nx, np.arange(ny + 1) * 200 // ny
    for k, (x, y) in enumerate(w.origins):  # one per cell, margins inside the cell
        i, j = k % nx, k // nx
        assert xs[i] <= x - 3 and x + 6 + 3 <= xs[i + 1]
        assert ys[j] <= y - 3 and y + 6 + 3 <= ys[j + 1]
    ids = w.pixel_ids()
    assert ids.size == 24 * 12 * 12 == np.unique(ids).size  # no window overlaps another
    assert ids.min() >= 0 and ids.max() < 300 * 200
    # the mosaic puts frame pixels back in place, the interior is what is counted
    frame = np.arange(300 * 200).reshape(200, 300)
    tiles = w.tiles(w.mosaic(frame.reshape(-1)[ids]))
    x0, y0 = w.origins[5]
    np.testing.assert_array_equal(tiles[5], frame[y0 - 3:y0 + 9, x0 - 3:x0 + 9])
    inner = w.mosaic(frame.reshape(-1)[ids])[w.interior()]
    assert inner.size == 24 * 36 and w.fraction == pytest.approx(24 * 36 / 60000)
    counted = np.zeros((200, 300), bool)
    for x, y in w.origins:
        counted[y:y + 6, x:x + 6] = True
    assert set(inner) == set(frame[counted])


def test_windows_that_do_not_fit_are_an_error():
    with pytest.raises(ValueError, match="cannot each hold 8x8 plus a margin of 2"):
        sample_windows(64, 64, 64, 8, margin=2)  # 8x8 cells of 8 pixels
    sample_windows(64, 64, 16, 8, margin=4)  # 16-pixel cells hold 8 + 2 x 4 exactly


def test_a_pixel_subset_renders_the_same_bits_as_the_whole_frame():
    # the shared tiny scene (20x20), whose whole-frame render test_render compiles too; the
    # subset in that render's tile shape, padded: no compile of its own
    cfg = tiny.cfg(seed=3)
    scene = driver.prepare(cfg)
    full = driver.render(cfg, scene)
    cfg = tiny.cfg(seed=3, tile_samples=full.tile_samples)
    ids = sample_windows(20, 20, 4, 3, margin=1, seed=1).pixel_ids()
    part = driver.render(cfg, scene, pixels=ids)
    assert part.image.shape == (ids.size, 3) and part.tests.shape == (ids.size, 2)
    np.testing.assert_array_equal(part.image, full.image.reshape(-1, 3)[ids])
    np.testing.assert_array_equal(part.alpha, full.alpha.reshape(-1)[ids])
    np.testing.assert_array_equal(part.tests, full.tests.reshape(-1, 2)[ids])
    assert full.image[..., 0].max() > 0  # hair in view: the check compares something
    with pytest.raises(ValueError, match="pixels must be"):
        driver.render(cfg, scene, pixels=[20 * 20])


def test_metrics_count_only_window_interiors_and_flip_each_window_alone():
    rng = np.random.default_rng(0)
    w = sample_windows(96, 96, 9, 4, margin=2, seed=0)
    ref = rng.random((w.grid[1] * w.span, w.grid[0] * w.span, 3)) * 0.8
    test = np.clip(ref + rng.normal(0, 0.05, ref.shape), 0, 1)
    test_margin = test.copy()
    test_margin[~w.interior()] = 1.0  # a difference in the margins only
    assert metrics.rms_percent(test_margin, ref, w.interior()) == pytest.approx(
        metrics.rms_percent(test, ref, w.interior()))
    assert metrics.rms_percent(ref, ref, w.interior()) == 0.0
    fmap = metrics.flip_map(ref, test, w)
    for k in (0, 4, 8):  # each window's map is its own evaluation, window and margin alone
        alone = metrics._flip(w.tiles(ref)[k], w.tiles(test)[k], metrics.FLIP_PPD)
        np.testing.assert_allclose(w.tiles(fmap)[k], alone, atol=1e-6)
    same = metrics.error_metrics(ref, ref, w)
    assert same["flip"] == 0.0 and same["ssim"] == pytest.approx(1.0) and same["rms"] == 0.0
    worse = metrics.error_metrics(ref, np.clip(ref + rng.normal(0, 0.2, ref.shape), 0, 1), w)
    e = metrics.error_metrics(ref, test, w)
    assert 0 < e["flip"] < worse["flip"] and worse["ssim"] < e["ssim"] < 1.0
    assert e["rms"] < worse["rms"]


def test_flip_pad_covers_flips_filters():
    assert metrics.flip_pad(67.0) == 10
