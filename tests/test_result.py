"""RenderResult: the JSON record beside the EXR (``meta``), the EXR channels, the status."""

import json

import numpy as np

from hairjax.renderer.output import to_json_data
from hairjax.renderer.result import RenderResult, Status

# The JSON keys the CLI and the experiment cache write, in this order (before "config").
META_KEYS = ["timings", "counters", "status", "rays_per_second", "total_rays_per_second", "tiles",
             "shadows", "devices", "tile_pixels", "tile_samples", "bvh", "strands"]


def result(overflow=0, culled=0):
    return RenderResult(
        image=np.full((2, 6, 3), 0.5, np.float32),
        alpha=np.linspace(0, 1, 12, dtype=np.float32).reshape(2, 6),
        tests=np.arange(24, dtype=np.int64).reshape(2, 6, 2),
        timings={"trace": 1.0, "total": 1.0},
        counters={"shadow_rays": 3},
        status=Status(overflow, culled, 48),
        rays_per_second=48.0,
        total_rays_per_second=51.0,
        tiles=1,
        shadows={"kind": "bvh", "compile": 0.0, "build": 0.0, "bytes": 0, "resolution": 0},
        devices=1,
        tile_pixels=12,
        tile_samples=48,
        bvh={"nodes": 5},
        strands=2,
    )


def test_meta_is_every_field_but_the_arrays_as_json():
    meta = result(overflow=2).meta()
    assert list(meta) == META_KEYS
    assert meta["status"] == {"fragment_overflow_samples": 2, "culled_beyond_k_samples": 0,
                              "samples": 48}
    assert list(meta["status"]) == ["fragment_overflow_samples", "culled_beyond_k_samples",
                                    "samples"]
    assert json.loads(json.dumps(to_json_data(meta))) == meta


def test_channels_are_alpha_and_the_test_counts_as_float32():
    r = result()
    ch = r.channels()
    assert list(ch) == ["A", "node_tests", "prim_tests"]
    assert all(v.dtype == np.float32 and v.shape == (2, 6) for v in ch.values())
    np.testing.assert_array_equal(ch["A"], r.alpha)
    np.testing.assert_array_equal(ch["prim_tests"], r.tests[..., 1])
    assert list(r.arrays()) == ["image", "alpha", "tests"] and r.arrays()["tests"] is r.tests


def test_lost_any_counts_overflow_and_culled_samples():
    assert not result().status.lost_any()
    assert result(overflow=1).status.lost_any() and result(culled=1).status.lost_any()


def test_capacities_are_the_configs_static_sizes():
    from hairjax.config import config_from_dict
    from hairjax.renderer.fragments import Capacities

    cfg = config_from_dict({"render": {"fragments": 12, "at_nodes": 6, "lanes": 64,
                                       "refill_every": 3}})
    assert Capacities.of(cfg) == (12, 6, 64, 3)
    assert Capacities.of(cfg)._fields == ("fragments", "at_nodes", "lanes", "refill_every")
