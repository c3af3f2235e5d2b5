"""End-to-end renders on a tiny procedural scene: invariances, outputs, errors."""

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
from tiny import cfg

from hairjax import cli
from hairjax.renderer import driver, stages
from hairjax.renderer.output import read_exr


@functools.cache
def scene(variant):
    return driver.prepare(cfg(bvh=variant))


@functools.cache
def rendered(variant="aabb", tile_pixels=0, plain=False, seed=0):
    c = cfg(bvh=variant, tile_pixels=tile_pixels, seed=seed)
    return driver.render(c, scene(variant), plain=plain)


def test_image_is_finite_and_shows_hair_over_background():
    out = rendered()
    img, alpha = out.image, out.alpha
    assert img.shape == (20, 20, 3) and np.isfinite(img).all() and (img >= 0).all()
    assert ((alpha >= 0) & (alpha <= 1)).all()
    assert 0.05 < alpha.mean() < 0.95  # auto framing puts hair and background in view
    bg = alpha < 1e-6
    np.testing.assert_allclose(img[bg], np.broadcast_to([0.2, 0.3, 0.4], img[bg].shape),
                               rtol=1e-6)
    assert out.counters["node_tests_per_pixel"] > out.counters["prim_tests_per_pixel"] > 0
    assert set(out.timings) >= {"trace", "transmittance", "shading", "total", "compile",
                                   "prepare", "wall"}
    assert out.timings["prepare"] == 0.0  # the scene was prepared before the render


def test_aabb_and_hybrid_give_the_same_image_with_fewer_tests():
    a, h = rendered("aabb"), rendered("hybrid")
    np.testing.assert_allclose(a.image, h.image, rtol=1e-6, atol=1e-7)
    assert h.counters["prim_tests_per_pixel"] < a.counters["prim_tests_per_pixel"]
    assert h.bvh["obb_leaves"] > 0 and a.bvh["obb_leaves"] == 0


def test_deterministic_across_runs_and_tile_sizes():
    a = rendered()
    again = driver.render(cfg(bvh="aabb"), scene("aabb"))
    np.testing.assert_array_equal(a.image, again.image)
    # 7 tiles, the last padded: test_compile_cache's multi-tile shape (256 samples)
    tiled = rendered(tile_pixels=64)
    assert tiled.tiles == 7 and a.tiles == 1
    np.testing.assert_array_equal(a.image, tiled.image)
    np.testing.assert_array_equal(a.tests, tiled.tests)
    other_seed = rendered(seed=1)
    assert not np.array_equal(a.image, other_seed.image)


def test_lane_pool_matches_the_plain_vmapped_loop():
    np.testing.assert_array_equal(rendered().image, rendered(plain=True).image)


def test_no_self_shadowing_acne():
    """A point light at the camera: the shadow ray from each sample's nearest hit runs
    back along the primary ray, which met nothing before that hit, so it must arrive unshadowed;
    a shadow ray that re-hit the segment it leaves would get the hair's transparency instead."""
    import jax.numpy as jnp

    from hairjax.camera import pixel_samples
    from hairjax.config import LightConfig
    from hairjax.geometry.lights import Lights
    from hairjax.shadows import BvhRays, TransmitOptions

    c = cfg(bvh="aabb")
    sc = scene("aabb")
    trace, _ = stages.trace_fn(c, False)
    ids = np.arange(400)
    rate = c.render.rate
    frags = trace(sc.tree, sc.prims, sc.camera, *pixel_samples(ids % 20, ids // 20, rate),
                  jnp.int32(rate), jnp.int32(0))
    behind = Lights.from_config([LightConfig(kind="point",
                                             position=tuple(float(v) for v in sc.camera.position))])
    trans, _ = stages.transmit(BvhRays(sc.tree), sc.prims, behind, frags,
                               opts=TransmitOptions(threshold=0.05, lanes=128, refill_every=4))
    first = np.asarray(trans)[:, 0, 0, 0]
    hit = np.asarray(frags.frag_prim)[:, 0] >= 0
    assert hit.sum() > 100
    assert np.mean(first[hit] == 1.0) > 0.98
    assert first[hit].min() > 0.05


def test_cli_render_writes_exr_png_json(tmp_path, capsys):
    code = cli.main(["render", "straight", "--quiet", "--out", str(tmp_path),
                     "--set", "scene.scale=0.02", "--set", "image.width=20",
                     "--set", "image.height=20", "--set", "render.method=ray",
                     "--set", "render.rate=2", "--set", "render.cutoff=exact",
                     "--set", "render.lanes=128", "--set", "render.bvh=aabb",
                     "--set", "image.background=[0.2,0.3,0.4]"])
    assert code == 0
    meta = json.loads((tmp_path / "straight.json").read_text())
    assert set(meta["timings"]) >= {"trace", "transmittance", "shading", "total", "compile"}
    assert set(meta["counters"]) >= {"node_tests_per_pixel", "prim_tests_per_pixel"}
    assert meta["config"]["render"]["rate"] == 2 and meta["bvh"]["nodes"] > 0
    assert meta["rays_per_second"] > 0
    img = read_exr(tmp_path / "straight.exr")
    np.testing.assert_array_equal(img, rendered().image)
    assert (tmp_path / "straight.png").stat().st_size > 0


def test_cli_render_errors_leave_nothing(tmp_path, capsys, monkeypatch):
    assert cli.main(["render", "straight", "--out", str(tmp_path),
                     "--set", "render.rate=0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "render.rate" in err[0]

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(driver, "render", interrupted)
    assert cli.main(["render", "straight", "--quiet", "--out", str(tmp_path)]) == 130
    assert list(tmp_path.iterdir()) == []


def test_two_host_devices_give_the_same_image(tmp_path):
    """Tiles split over two devices (one per core) render the same bits as one device."""
    single = rendered().image  # first: its programs reach the persistent cache
    import os
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(f"""
        import sys, numpy as np, jax
        sys.path.insert(0, {str(os.path.dirname(__file__))!r})
        from test_render import cfg
        from hairjax.renderer import driver
        from hairjax.runtime import enable_compilation_cache
        enable_compilation_cache()  # as the suite's processes: what they compiled loads here
        out = driver.render(cfg(bvh="aabb"))
        assert out.devices == 2, jax.devices()
        t = out.timings  # no scene given: the render prepared it, and says how long it took
        assert 0 < t["prepare"] and t["prepare"] + t["compile"] + t["total"] <= t["wall"], t
        np.save({str(tmp_path / "img.npy")!r}, out.image)
    """)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    subprocess.run([sys.executable, "-c", script], check=True, env=env, timeout=600)
    np.testing.assert_array_equal(np.load(tmp_path / "img.npy"), single)


def test_fragments_is_a_pytree_whose_absent_fields_are_structure_not_leaves():
    from hairjax.fragments.at import at_init
    from hairjax.renderer.fragments import Fragments

    s, k, q = 4, 3, 2
    at = jax.vmap(lambda _: at_init(5))(jnp.arange(s))
    z = jnp.zeros
    ray = Fragments(dirs=z((s, 3)), frag_t=z((s, k)), frag_prim=z((s, k), jnp.int32),
                    frag_weight=z((s, k)), at=at, points=z((s, k, q, 3)),
                    point_ok=z((s, k, q), bool), tests=z((s, 2), jnp.int32),
                    overflow=z((s,), jnp.int32), culled_full=z((s,), jnp.int32))
    cone = dataclasses.replace(ray, frag_coverage=z((s, k)), frag_vis=z((s, k)))
    leaves = len(jax.tree_util.tree_leaves(ray))
    assert leaves == 9 + len(at) and len(jax.tree_util.tree_leaves(cone)) == leaves + 2
    # None fields change the structure (a different compiled pass), never add dummy arrays
    assert jax.tree_util.tree_structure(ray) != jax.tree_util.tree_structure(cone)
    back = jax.tree_util.tree_map(lambda a: a + 1, cone)
    assert isinstance(back, Fragments) and back.frag_vis.shape == (s, k)
    assert jax.tree_util.tree_map(lambda a: a, ray).frag_vis is None
