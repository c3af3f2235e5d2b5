"""Tiles sized from the memory budget: smaller budgets give smaller tiles, never a different image."""

import json

import numpy as np
import pytest

from hairjax.config import config_from_dict
from hairjax.renderer import driver, tiles

BASE = {
    "name": "tiles",
    "scene": {"procedural": "straight", "scale": 0.02},
    "image": {"width": 24, "height": 20},
    "render": {"method": "ray", "rate": 2, "cutoff": "exact", "lanes": 128},
}


def cfg(image=None, **render):
    raw = json.loads(json.dumps(BASE))
    raw["render"].update(render)
    raw["image"].update(image or {})
    return config_from_dict(raw)


@pytest.mark.parametrize("devices", [1, 2])
def test_tile_pixels_follow_the_budget(devices):
    big = {"width": 1024, "height": 1024}
    sizes = [tiles.tile_pixels(cfg(big, memory_budget_mb=mb), 4, 1, devices)
             for mb in (1, 4, 16, 64, 256)]
    align = tiles.TILE_ALIGN * devices
    assert all(s % align == 0 and s >= align for s in sizes)
    assert sizes == sorted(sizes) and sizes[0] < sizes[-1]
    # 4x the budget gives about 4x the pixels (up to the rounding to whole aligned blocks)
    assert 3.5 < sizes[3] / sizes[2] < 4.5
    # more samples per pixel, more fragments or points: fewer pixels for the same budget
    base = tiles.tile_pixels(cfg(big, memory_budget_mb=64), 4, 1, devices)
    assert tiles.tile_pixels(cfg(big, memory_budget_mb=64), 16, 1, devices) < base
    assert tiles.tile_pixels(cfg(big, memory_budget_mb=64, fragments=16), 4, 1, devices) < base
    assert tiles.tile_pixels(cfg(big, memory_budget_mb=64), 4, 4, devices) < base
    # never more than the image (rounded up to one aligned block), whatever the budget
    small = tiles.tile_pixels(cfg(memory_budget_mb=1 << 20), 4, 1, devices)
    assert small == -(-24 * 20 // align) * align
    # an explicit tile size wins over the budget
    assert tiles.tile_pixels(cfg(big, tile_pixels=100), 4, 1, devices) == -(-100 // align) * align


@pytest.mark.parametrize("devices", [1, 2])
def test_budget_tiles_are_balanced(devices):
    # As few tiles as the budget allows, of equal size: the padding of the last tile is at most
    # one aligned block per tile, not most of a tile.
    align = tiles.TILE_ALIGN * devices
    for w, h in ((256, 256), (1000, 700), (24, 20)):
        total = w * h
        for rate in range(1, 7):
            for mb in (64, 2048):
                c = cfg({"width": w, "height": h}, method="cone", rate=rate, memory_budget_mb=mb)
                t = tiles.tile_pixels(c, rate * rate, 4, devices)
                n = -(-total // t)
                assert t % align == 0 and n * t - total < n * align, (w, h, rate, mb, t)
                unbalanced = tiles.tile_pixels(c, rate * rate, 4, devices, balance=False)
                assert t <= unbalanced and n == -(-total // unbalanced)
    # the case that found it: 3x3 at 256x256 on two devices, 2 tiles of 58,368 before
    c = cfg({"width": 256, "height": 256}, method="cone", rate=3)
    assert tiles.tile_pixels(c, 9, 4, 2, balance=False) == 58368
    assert tiles.tile_pixels(c, 9, 4, 2) == 32768


@pytest.mark.slow  # fast: tile sizing from the budget above, and the tile-size render tests
def test_a_small_budget_renders_in_more_tiles_with_the_same_image():
    scene = driver.prepare(cfg())
    whole = driver.render(cfg(), scene)
    tiled = driver.render(cfg(memory_budget_mb=1), scene)
    assert whole.tiles == 1 < tiled.tiles
    assert tiled.tile_pixels < whole.tile_pixels
    np.testing.assert_array_equal(whole.image, tiled.image)
    np.testing.assert_array_equal(whole.alpha, tiled.alpha)


@pytest.mark.parametrize("devices", [1, 2, 4])
def test_tile_order_deals_pixels_to_devices_and_covers_the_image_once(devices):
    total, per_tile = 1000, 64 * devices * 3
    seen = []
    for start in range(0, total, per_tile):
        ids, real = tiles.tile_order(start, per_tile, total, devices)
        assert ids.shape == real.shape == (per_tile,)
        assert ((ids >= 0) & (ids < total)).all()
        seen.extend(ids[real].tolist())
        # shard_map's block for device d holds every devices-th pixel of the tile
        block = ids.reshape(devices, -1)
        for d in range(devices):
            want = (np.arange(start, start + per_tile)[d::devices]) % total
            np.testing.assert_array_equal(block[d], want)
    assert sorted(seen) == list(range(total))  # every pixel once, padding flagged not real


@pytest.mark.slow  # fast twin: test_render's render across tile sizes
def test_one_tile_or_three_padded_ones_render_the_same_bits():
    # tile_order's padding and scatter back, on this process's device(s); the deal over two
    # devices is tests/test_render.py's subprocess test (one device against two, same bits).
    scene = driver.prepare(cfg())
    one = driver.render(cfg(tile_pixels=480), scene)
    three = driver.render(cfg(tile_pixels=192), scene)
    assert one.tiles == 1 and three.tiles == 3
    np.testing.assert_array_equal(one.image, three.image)
    np.testing.assert_array_equal(one.tests, three.tests)


@pytest.mark.slow  # fast twin: test_extremes_render's cone render across tile sizes
def test_cone_tiles_render_the_same_bits():
    # The cone's shading points are recomputed only for the kept fragments, in chunks
    # (``fragments.sparse.map_where``); a fragment's points must not depend on its tile.
    c = lambda **r: cfg(method="cone", cutoff="paper", **r)
    scene = driver.prepare(c())
    one = driver.render(c(tile_pixels=480), scene)
    three = driver.render(c(tile_pixels=192), scene)
    assert one.tiles == 1 and three.tiles == 3
    assert one.alpha.max() > 0.1  # hair in view
    np.testing.assert_array_equal(one.image, three.image)
    np.testing.assert_array_equal(one.tests, three.tests)


@pytest.mark.parametrize("devices", [1, 2])
def test_tile_samples_fit_whole_pixels_and_pad_each_devices_block(devices):
    c = cfg({"width": 40, "height": 40}, tile_samples=2048)
    for spp in (1, 4, 9):
        per = tiles.tile_pixels(c, spp, 1, devices)
        cap = tiles.tile_samples(c, per, spp, 1, devices)
        assert per % (tiles.TILE_ALIGN * devices) == 0 and per * spp <= 2048
        assert cap == tiles.TILE_QUANTUM  # 2048 rounded up to a whole quantum
    # Unset, a tile holds its pixels' samples, in whole quanta; above a quantum, the next one.
    assert tiles.tile_samples(cfg(), 64, 4, 1) == tiles.TILE_QUANTUM
    assert tiles.tile_samples(cfg(tile_samples=100), 64, 4, 1) == tiles.TILE_QUANTUM
    q = tiles.TILE_QUANTUM
    assert tiles.tile_samples(cfg(), q // 4 + 64, 4, 1) == 2 * q
    # The budget still caps the tile (up to the rounding to whole aligned blocks).
    small = cfg({"width": 1024, "height": 1024}, tile_samples=1 << 24, memory_budget_mb=1)
    assert tiles.tile_samples(small, 64, 1, 1) == -(-tiles.budget_samples(small, 1) // 64) * 64
    assert tiles.tile_samples(small, 64, 1, 1) < 1 << 24

    ids = np.arange(10, 10 + 4 * devices)  # 4 pixels per device, 3 samples each, 16 slots
    pix, sub = tiles.sample_ids(ids, 3, 16 * devices, devices)
    for d in range(devices):
        block = slice(16 * d, 16 * (d + 1))
        mine = ids.reshape(devices, -1)[d]
        np.testing.assert_array_equal(pix[block][:12], np.repeat(mine, 3))  # real ones first
        assert (pix[block][12:] == -1).all()
        np.testing.assert_array_equal(sub[block][:12], np.tile([0, 1, 2], 4))
    rows = tiles.pixel_rows(np.where(pix >= 0, pix * 10 + sub, -7), 3, devices, 4 * devices)
    np.testing.assert_array_equal(rows, ids[:, None] * 10 + np.arange(3))  # padding dropped
