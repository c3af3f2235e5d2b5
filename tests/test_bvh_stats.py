"""BVH stats, the timed build and `hairjax bvh`: keys, consistency, one-line errors.

Every build here is over the same 300 segments (procedural straight at scale 0.002: 20 strands
of 15 segments, the size tests/test_bvh.py also uses), so the jitted passes compile once.
"""

import json
import math

import numpy as np
import pytest

from hairjax import cli
from hairjax.bvh import build, stats, timed
from hairjax.errors import ConfigError, StatusError
from hairjax.hair import segments_of
from hairjax.scenes import make_scene

SCALE = "0.002"
TREE_PASSES = ["morton", "sort", "radix_tree", "bounds", "treelets"]


@pytest.fixture(scope="module")
def segs():
    s = segments_of(make_scene("straight", scale=float(SCALE)))
    assert s.count == 300
    return s


@pytest.fixture(scope="module")
def both(segs):
    return stats.build_scene_bvhs(segs, ("aabb", "hybrid"), rounds=2, timed=True, repeat=2)


def test_stats_keys_and_consistency(segs, both):
    n = segs.count
    (ta, a), (th, h) = both["aabb"], both["hybrid"]
    for rec in (a, h):
        assert rec["leaves"] == n and rec["segments"] == n
        assert rec["nodes"] == 2 * n - 1
        assert rec["depth_max"] >= math.log2(n)
        assert 1 <= rec["depth_mean"] <= rec["depth_max"]
        assert rec["bytes"] == sum(rec["array_bytes"].values())
        assert rec["sah_trbvh"] <= rec["sah_lbvh"] * (1 + 1e-6)
        assert rec["sah"] == rec["sah_trbvh"]
        assert rec["sah_ratio"] == pytest.approx(rec["sah_trbvh"] / rec["sah_lbvh"])
    assert a["obb_leaves"] == 0 and a["obb_leaf_fraction"] == 0.0
    assert not any(k.startswith("obb") for k in a["array_bytes"])
    assert ta.obb_slot is None and ta.obb_matrix is None and ta.obb_size is None
    assert th.storage == h["obb_storage"] == "derived"  # the default
    assert 0 < h["obb_leaves"] <= n and h["obb_leaves"] == int(np.asarray(th.is_obb).sum())
    assert h["obb_leaf_fraction"] == pytest.approx(h["obb_leaves"] / n)
    assert h["bytes"] > a["bytes"]
    assert stats.memory_overhead(a["bytes"], h["bytes"]) > 0
    # Both variants share one tree: identical depths and SAH.
    assert (a["depth_max"], a["depth_mean"], a["sah"]) == (h["depth_max"], h["depth_mean"],
                                                           h["sah"])


def test_build_seconds_per_pass(both):
    for v, (_, rec) in both.items():
        secs = rec["build_seconds"]
        assert set(secs) == {"first", "steady"}
        want = TREE_PASSES + (["obb"] if v == "hybrid" else []) + ["layout", "total"]
        for phase in secs.values():
            assert list(phase) == want
            assert all(t >= 0 for t in phase.values())
            assert phase["total"] == pytest.approx(sum(t for k, t in phase.items()
                                                       if k != "total"))


def test_timed_build_equals_build(segs):
    lo, hi = segs.bounds()
    c = segs.centroids()
    res = timed.build_timed(lo, hi, c, rounds=2, repeat=1)
    assert set(res.seconds) == {"first"} and set(res.threaded) == {"aabb"} and res.obb is None
    ref = build.build(lo, hi, c, rounds=2)
    for f in ("children", "parent", "lo", "hi", "size", "perm"):
        np.testing.assert_array_equal(np.asarray(getattr(res.bvh, f)), np.asarray(getattr(ref, f)))


def test_untimed_build_matches_timed(segs, both):
    threaded, rec = stats.build_scene_bvh(segs, "hybrid", rounds=2)
    assert "build_seconds" not in rec
    want = both["hybrid"][1]
    for k in ("nodes", "leaves", "obb_leaves", "depth_max", "bytes", "sah_lbvh", "sah_trbvh"):
        assert rec[k] == want[k], k
    np.testing.assert_array_equal(np.asarray(threaded.skip), np.asarray(both["hybrid"][0].skip))


def test_bad_variants_and_arguments(segs):
    with pytest.raises(ConfigError, match="variant"):
        stats.build_scene_bvh(segs, "obb")
    lo, hi = segs.bounds()
    with pytest.raises(StatusError, match="prims"):
        timed.build_timed(lo, hi, segs.centroids(), variants=("hybrid",))
    with pytest.raises(StatusError, match="repeat"):
        timed.build_timed(lo, hi, segs.centroids(), repeat=0)


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code, out, err):
    assert code == 2 and out == ""
    assert err.startswith("hairjax: error: ") and err.count("\n") == 1, err
    return err


def test_cli_bvh_json(capsys):
    code, out, err = run(capsys, "bvh", "straight", "--scale", SCALE, "--json", "--set",
                         "render.trbvh_rounds=2")
    assert code == 0 and err == ""  # small builds print no progress
    rec = json.loads(out)
    for k in ("nodes", "leaves", "obb_leaves", "bytes", "sah_lbvh", "sah_trbvh", "build_seconds",
              "depth_max", "depth_mean"):
        assert k in rec, k
    assert rec["variant"] == "aabb"  # the config default, render.bvh
    assert (rec["leaves"], rec["nodes"], rec["rounds"]) == (300, 599, 2)
    assert set(rec["build_seconds"]) == {"first", "steady"}
    assert rec["obb_leaves"] == 0 and "obb" not in rec["build_seconds"]["steady"]  # no OBB pass
    code, out, _ = run(capsys, "bvh", "straight", "--scale", SCALE, "--json", "--set",
                       "render.trbvh_rounds=2", "--set", "render.bvh=hybrid")
    rec = json.loads(out)
    assert code == 0 and rec["variant"] == "hybrid" and rec["obb_leaves"] > 0
    assert "obb" in rec["build_seconds"]["steady"]


def test_cli_bvh_both_and_table(capsys):
    code, out, _ = run(capsys, "bvh", "straight", "--scale", SCALE, "--variant", "both", "--json",
                       "--set", "render.trbvh_rounds=0")
    assert code == 0
    rec = json.loads(out)
    assert rec["aabb"]["obb_leaves"] == 0 and rec["hybrid"]["obb_leaves"] > 0
    assert rec["aabb"]["sah_lbvh"] == rec["aabb"]["sah_trbvh"]  # no TRBVH rounds
    want = 100 * (rec["hybrid"]["bytes"] - rec["aabb"]["bytes"]) / rec["aabb"]["bytes"]
    assert rec["hybrid_memory_overhead_percent"] == pytest.approx(want)
    code, out, _ = run(capsys, "bvh", "straight", "--scale", SCALE, "--variant", "both",
                       "--repeat", "1")
    assert code == 0 and "aabb BVH" in out and "hybrid BVH" in out
    assert "hybrid memory overhead" in out and "seconds first" in out


def test_cli_bvh_errors_are_one_line(capsys):
    err = one_line_error(*run(capsys, "bvh", "straight", "--scale", SCALE, "--variant", "obb"))
    assert "--variant 'obb'" in err
    err = one_line_error(*run(capsys, "bvh", "straight", "--set", "render.bvhh=aabb"))
    assert "render.bvhh" in err
    one_line_error(*run(capsys, "bvh", "no_such_scene"))
    one_line_error(*run(capsys, "bvh", "straight", "--repeat", "0"))
