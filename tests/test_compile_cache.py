"""The compiled-pass cache: one compile per pass per code, reuse across tiles and settings that
are runtime inputs, per-pass keys, and a hard bound on the executables kept."""

import functools
import json
import types

import jax.numpy as jnp
import numpy as np
import pytest
import tiny

from hairjax.config import config_from_dict
from hairjax.renderer import compiled, driver, tiles

# the tiny scene and settings test_render and test_windows render too (tests/tiny.py), so that
# the suite compiles their shared shapes once
BASE = tiny.BASE


def cfg(image=None, shading=None, **render):
    raw = json.loads(json.dumps(BASE))
    raw["render"].update(render)
    raw["image"].update(image or {})
    raw["shading"] = shading or {}
    return config_from_dict(raw)


@functools.cache
def scene():
    return driver.prepare(cfg())


@pytest.fixture
def cache(monkeypatch):
    """A fresh process-wide cache for the test (the driver looks ``compiled.CACHE`` up per
    render), so the counts below are this test's alone."""
    fresh = compiled.PassCache()
    monkeypatch.setattr(compiled, "CACHE", fresh)
    return fresh


def counts(stats, what):
    return tuple(stats[p][what] for p in compiled.PASSES)


def test_a_multi_tile_render_compiles_each_pass_once_and_runtime_settings_reuse_them(cache):
    first = driver.render(cfg(tile_pixels=64), scene())  # 400 pixels: 7 tiles, the last padded
    assert first.tiles == 7
    assert counts(driver.compile_stats(), "misses") == (1, 1, 1)
    assert counts(driver.compile_stats(), "hits") == (0, 0, 0)
    assert first.timings["compile"] > 0

    # The seed and the background are inputs of the compiled passes, not part of their code.
    other = driver.render(cfg(tile_pixels=64, seed=7, image={"background": [0.9, 0.1, 0.0]}),
                          scene())
    stats = driver.compile_stats()
    assert counts(stats, "misses") == (1, 1, 1) and counts(stats, "hits") == (1, 1, 1)
    assert other.timings["compile"] < first.timings["compile"]
    assert not np.array_equal(first.alpha, other.alpha)  # the new seed's jitter was used
    bg = other.alpha < 1e-6
    np.testing.assert_allclose(other.image[bg], np.broadcast_to([0.9, 0.1, 0.0],
                                                                other.image[bg].shape), rtol=1e-6)

    # A shading weight is code of the shading pass only; the shadow threshold of the
    # transmittance pass only.
    driver.render(cfg(tile_pixels=64, shading={"specular": 0.5}), scene())
    assert counts(driver.compile_stats(), "misses") == (1, 1, 2)
    driver.render(cfg(tile_pixels=64, shadow_threshold=0.2), scene())
    stats = driver.compile_stats()
    assert counts(stats, "misses") == (1, 2, 2) and counts(stats, "hits") == (3, 2, 2)
    assert stats["size"] == 5 and stats["evictions"] == 0


def test_renders_of_any_rate_with_the_same_tile_samples_share_every_pass(cache):
    """The rate is an input of the passes, not their code. Rate 1 at 256 pixels a tile and rate
    2 at 64 hold 256 samples, in tiles of one quantum, and reuse all three passes (the shape of
    the multi-tile test above, so a suite run compiles it once); with ``tile_samples`` rates 1
    and 2 share one larger tile shape, the samples their pixels leave over being padding, and
    the images are bit-identical to those rendered in the smaller tiles."""
    one = driver.render(cfg(rate=1, tile_pixels=256), scene())
    two = driver.render(cfg(rate=2, tile_pixels=64), scene())
    assert one.tile_samples == two.tile_samples == tiles.TILE_QUANTUM
    stats = driver.compile_stats()
    assert counts(stats, "misses") == (1, 1, 1) and counts(stats, "hits") == (1, 1, 1)
    assert not np.array_equal(one.image, two.image)  # the rate was used

    big = 2 * tiles.TILE_QUANTUM
    shared = {rate: driver.render(cfg(rate=rate, tile_samples=big), scene()) for rate in (1, 2)}
    stats = driver.compile_stats()
    assert counts(stats, "misses") == (2, 2, 2) and counts(stats, "hits") == (2, 2, 2)
    assert {r.tile_samples for r in shared.values()} == {big}
    assert shared[1].tiles == shared[2].tiles == 1  # 400 pixels x 1 or 4 samples fit, padded
    for rate, ref in ((1, one), (2, two)):
        for what in ("image", "alpha", "tests"):
            np.testing.assert_array_equal(getattr(shared[rate], what), getattr(ref, what))


def test_the_image_size_and_the_field_of_view_are_inputs_of_the_passes_not_their_code(cache):
    """A camera's fov, width and height are leaves of its pytree: a frame of another size and
    fov, in tiles of the same shape, reuses every compiled pass (the figures' crops and Figure
    1's frames reuse the tables' passes this way)."""
    first = driver.render(cfg(tile_pixels=64), scene())
    raw = json.loads(json.dumps(BASE))
    raw["render"].update(tile_pixels=64)
    raw["image"].update(width=24, height=12)
    frames = {}
    for fov in (21.0, 60.0):
        raw["camera"] = {"fov": fov}
        other_cfg = config_from_dict(raw)
        frames[fov] = driver.render(other_cfg, driver.prepare(other_cfg))
    stats = driver.compile_stats()
    assert counts(stats, "misses") == (1, 1, 1) and counts(stats, "hits") == (2, 2, 2)
    assert frames[21.0].image.shape == (12, 24, 3) and first.image.shape == (20, 20, 3)
    assert not np.array_equal(frames[21.0].image, frames[60.0].image)  # the fov was used


# slow: the padding of a shared tile shape is checked by the test above (rates 1 and 2); this
# adds a rate whose samples do not divide the tile (2048 = 227 x 9 + 5) and two more shapes
@pytest.mark.slow
def test_a_rate_whose_samples_do_not_divide_the_shared_tile_renders_the_same_bits(cache):
    alone = driver.render(cfg(rate=3), scene())
    shared = driver.render(cfg(rate=3, tile_samples=2048), scene())
    # 192 pixels x 9 samples fit in 2048, in a tile of one quantum
    assert shared.tile_samples == tiles.TILE_QUANTUM and shared.tiles == 3
    for what in ("image", "alpha", "tests"):
        np.testing.assert_array_equal(getattr(shared, what), getattr(alone, what))


def test_pass_keys_hold_the_bound_statics_only():
    def f(x, *, a, b):
        return x

    assert compiled.pass_key(functools.partial(f, a=1, b=2)) == compiled.pass_key(
        functools.partial(f, b=2, a=1))
    assert compiled.pass_key(functools.partial(f, a=1, b=2)) != compiled.pass_key(
        functools.partial(f, a=1, b=3))
    sig = compiled.signature
    assert sig((jnp.zeros(3), jnp.int32(1))) == sig((jnp.ones(3), jnp.int32(5)))
    assert sig((jnp.zeros(3),)) != sig((jnp.zeros(4),))


# Stand-ins for the three passes, cheap to compile, with a static ``c`` as their "setting".
def _trace(tree, prims, cam, px, py, seed, *, c):
    return {"v": (px + py + seed).astype(jnp.float32) * c + tree.sum() + prims.sum() + cam}


def _transmit(tree, prims, lights, frags, *, c):
    return frags["v"] * c + lights.sum(), jnp.zeros((3,), jnp.int32)


def _shade(prims, lights, frags, trans, background, *, c):
    return frags["v"] * trans + c, background.sum() + trans


def _request(cache, c, parallel=False):
    fns = tuple(functools.partial(f, c=c) for f in (_trace, _transmit, _shade))
    scene = types.SimpleNamespace(tree=jnp.ones(4), prims=jnp.ones(2), lights=jnp.ones(3))
    px = jnp.arange(8, dtype=jnp.int32)
    args = (scene.tree, scene.prims, jnp.float32(1.0), px, px, jnp.int32(0))
    keys = tuple(compiled.pass_key(f) for f in fns)
    return cache.passes(fns, keys, [None], args, scene, scene.tree, jnp.zeros(3),
                        parallel=parallel)


def test_the_cache_never_holds_more_than_its_capacity_and_evicts_the_least_recent():
    with pytest.raises(ValueError):
        compiled.PassCache(capacity=2)
    cache = compiled.PassCache(capacity=6)  # two renders' passes
    out = _request(cache, 1.0, parallel=True)  # compiled in worker threads
    assert np.asarray(out["trace"](*_args())["v"]).tolist() == list(np.arange(8) * 2.0 + 7.0)
    trans, _ = out["transmittance"](jnp.ones(4), jnp.ones(2), jnp.ones(3), out["trace"](*_args()))
    np.testing.assert_array_equal(trans, np.arange(8) * 2.0 + 10.0)
    _request(cache, 2.0)
    _request(cache, 1.0)  # a hit: c=1 becomes the most recently used
    assert len(cache) == 6 and counts(cache.stats(), "hits") == (1, 1, 1)
    _request(cache, 3.0)  # evicts c=2 (least recent), not c=1 (first in)
    _request(cache, 1.0)
    assert counts(cache.stats(), "hits") == (2, 2, 2)
    _request(cache, 2.0)  # evicted, compiled again
    stats = cache.stats()
    assert counts(stats, "misses") == (4, 4, 4) and stats["evictions"] == 6
    for c in (4.0, 5.0, 6.0):
        _request(cache, c)
        assert len(cache) == cache.stats()["size"] <= 6

def _args():
    px = jnp.arange(8, dtype=jnp.int32)
    return (jnp.ones(4), jnp.ones(2), jnp.float32(1.0), px, px, jnp.int32(0))


def test_preparing_a_scene_of_a_new_size_compiles_a_few_jitted_passes_not_eager_ops():
    """Each eager jnp op on new shapes is an XLA compile of its own (25-180 ms each on the 2-core
    box): the BVH build, its threaded layout, OBB count and SAH report are jitted passes or host
    work, so a scene of a size never prepared before compiles about ten executables (it was 45
    when the layout and the stats ran as eager ops)."""
    from jax import monitoring
    from jax._src.dispatch import BACKEND_COMPILE_EVENT

    compiles = []

    def listen(event, seconds, **_):
        if event == BACKEND_COMPILE_EVENT:
            compiles.append(seconds)

    # 0.0137 of the groom's strands: a segment count no other test prepares, so nothing is cached
    c = config_from_dict({"scene": {"procedural": "straight", "scale": 0.0137},
                          "render": {"bvh": "hybrid"}})
    monitoring.register_event_duration_secs_listener(listen)
    try:
        scene = driver.prepare(c)
    finally:
        monitoring.unregister_event_duration_listener(listen)
    assert scene.bvh["obb_leaves"] > 0  # the hybrid's OBB pass ran
    assert 4 <= len(compiles) <= 10, len(compiles)
