import dataclasses
import math

import numpy as np
import pytest

from hairjax.errors import ConfigError
from hairjax.hair import Hair, segments_of
from hairjax.scenes import HEAD, SCENES, SceneSpec, generate, make_scene, scene_names

# Table 1 of the paper: strands, segments.
TABLE_1 = {
    "curly": (50_000, 3_390_000),
    "dark_straight": (50_000, 1_200_000),
    "natural": (10_000, 1_500_000),
    "straight": (10_000, 150_000),
    "wavy": (50_000, 2_400_000),
    "wavy_thin": (10_000, 863_000),
}
SMALL = 0.01  # 100 or 500 strands: enough to see every code path, fast


def test_names_are_the_six_paper_scenes():
    assert scene_names() == sorted(TABLE_1)
    assert set(SCENES) == set(TABLE_1)
    assert all(isinstance(s, SceneSpec) and s.name == n for n, s in SCENES.items())


@pytest.mark.parametrize("name", sorted(TABLE_1))
def test_spec_counts_match_table_1(name):
    spec = SCENES[name]
    strands, segments = TABLE_1[name]
    assert spec.strands == strands and spec.segments == segments
    assert abs(spec.total_segments - segments) / segments < 0.01


@pytest.mark.parametrize("name", ["straight", "dark_straight"])
def test_generated_counts_at_scale_1(name):
    strands, segments = TABLE_1[name]
    hair = make_scene(name)
    assert hair.num_strands == strands
    assert abs(hair.num_segments - segments) / segments < 0.01
    assert hair.num_segments == SCENES[name].total_segments


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TABLE_1))
def test_generated_counts_at_scale_1_all(name):
    strands, segments = TABLE_1[name]
    hair = make_scene(name)
    assert hair.num_strands == strands
    assert abs(hair.num_segments - segments) / segments < 0.01
    _check_geometry(hair)


@pytest.mark.parametrize("scale, expect", [(1e-9, 1), (0.5, 5000), (0.00026, 3), (1, 10_000)])
def test_scale_rounds_the_strand_count(scale, expect):
    spec = dataclasses.replace(SCENES["straight"], segments_per_strand=2)
    hair = generate(spec, scale=scale)
    assert hair.num_strands == expect
    assert np.all(hair.points_per_strand == 3)


def _check_geometry(hair: Hair) -> None:
    p, off = hair.points, hair.strand_offsets
    assert p.dtype == np.float32 and p.ndim == 2 and p.shape[1] == 3 and p.flags.c_contiguous
    assert off.dtype == np.int64 and off[0] == 0 and off[-1] == len(p)
    assert np.all(np.diff(off) >= 2)
    assert np.isfinite(p).all()
    seg = hair.segment_indices()
    assert len(seg) == hair.num_segments
    lengths = np.linalg.norm(p[seg[:, 1]] - p[seg[:, 0]], axis=1)
    assert lengths.min() > 1e-4
    r2 = np.sum((p.astype(np.float64) / np.asarray(HEAD)) ** 2, axis=1)
    assert r2.min() > 1 - 1e-5, "a point lies inside the head"
    roots = p[off[:-1]].astype(np.float64) / np.asarray(HEAD)
    assert np.allclose(np.sum(roots**2, axis=1), 1, atol=1e-5), "roots lie on the scalp"
    assert hair.default_thickness > 0
    if hair.thickness is not None:
        t = hair.thickness
        assert t.dtype == np.float32 and t.shape == (len(p),) and (t > 0).all()
    for arr in (hair.colors, hair.transparency):
        assert arr is None or (np.isfinite(arr).all() and arr.min() >= 0 and arr.max() <= 1)
    assert 0 <= hair.default_transparency <= 1
    assert all(0 <= c <= 1 for c in hair.default_color)


@pytest.mark.parametrize("name", sorted(TABLE_1))
def test_geometry_is_valid(name):
    hair = make_scene(name, scale=SMALL, seed=3)
    _check_geometry(hair)
    spec = SCENES[name]
    assert hair.num_strands == round(spec.strands * SMALL)
    assert np.all(hair.points_per_strand == spec.segments_per_strand + 1)
    assert hair.info == f"hairjax procedural {name} scale=0.01 seed=3"
    assert len(hair.info.encode()) <= 88  # fits a .hair header
    # The hair hangs below the head and stays near it.
    lo, hi = hair.bounds()
    assert lo[2] < -HEAD[2] and hi[2] < HEAD[2] + 0.5 * spec.length
    assert np.all(np.abs(hi) < 2 * spec.length) and np.all(np.abs(lo) < 2 * spec.length)
    segments_of(hair)  # the renderer's primitive list builds


def test_leaves_out_arrays_a_scene_does_not_need():
    straight = make_scene("straight", scale=SMALL)
    assert straight.present_arrays() == ["points"]
    assert straight.default_thickness == pytest.approx(0.1)
    curly = make_scene("curly", scale=SMALL)
    assert curly.present_arrays() == ["points", "thickness"]
    t = curly.thickness.reshape(curly.num_strands, -1)
    assert np.all(np.diff(t, axis=1) < 0), "thickness tapers toward the tip"
    assert t[:, 0].max() == pytest.approx(SCENES["curly"].thickness)


def test_per_scene_look():
    dark, blond = SCENES["dark_straight"].color, SCENES["straight"].color
    assert max(dark) < 0.1 < min(blond)
    assert SCENES["wavy_thin"].thickness < SCENES["wavy"].thickness
    assert SCENES["natural"].length > SCENES["straight"].length


def test_optional_colour_jitter():
    spec = dataclasses.replace(SCENES["wavy"], color_jitter=0.2)
    hair = generate(spec, scale=SMALL)
    assert hair.colors is not None and hair.colors.shape == (hair.num_points, 3)
    per_strand = hair.colors.reshape(hair.num_strands, -1, 3)
    assert np.all(per_strand == per_strand[:, :1])  # one colour per strand
    assert len(np.unique(per_strand[:, 0, 0])) > 1
    _check_geometry(hair)


@pytest.mark.parametrize("name", sorted(TABLE_1))
def test_deterministic_per_seed(name):
    a = make_scene(name, scale=SMALL, seed=7)
    b = make_scene(name, scale=SMALL, seed=7)
    c = make_scene(name, scale=SMALL, seed=8)
    assert a.points.tobytes() == b.points.tobytes()
    assert np.array_equal(a.strand_offsets, b.strand_offsets)
    if a.thickness is not None:
        assert a.thickness.tobytes() == b.thickness.tobytes()
    assert a.points.shape == c.points.shape and not np.array_equal(a.points, c.points)


def test_styles_differ_in_shape():
    def wiggle(name):
        # Mean turning angle between consecutive segments: 0 for a smooth fall, large for curls.
        hair = make_scene(name, scale=SMALL)
        p = hair.points.reshape(hair.num_strands, -1, 3).astype(np.float64)
        d = np.diff(p, axis=1)
        d /= np.linalg.norm(d, axis=2, keepdims=True)
        return np.arccos(np.clip(np.sum(d[:, 1:] * d[:, :-1], axis=2), -1, 1)).mean()

    assert wiggle("straight") < wiggle("wavy") < wiggle("curly")


@pytest.mark.parametrize("bad", ["", "Curly", "afro", None, 3])
def test_unknown_scene_is_a_one_line_config_error(bad):
    with pytest.raises(ConfigError) as e:
        make_scene(bad)
    msg = str(e.value)
    assert "\n" not in msg and repr(bad) in msg and "curly" in msg and "wavy_thin" in msg


@pytest.mark.parametrize("bad", [0, 0.0, -0.5, 1.0001, 2, math.inf, math.nan, "0.5", True, None])
def test_bad_scale_is_a_one_line_config_error(bad):
    with pytest.raises(ConfigError) as e:
        make_scene("straight", scale=bad)
    msg = str(e.value)
    assert "\n" not in msg and repr(bad) in msg and "(0, 1]" in msg


@pytest.mark.parametrize("bad", [-1, 1.5, "3", None])
def test_bad_seed_is_a_one_line_config_error(bad):
    with pytest.raises(ConfigError) as e:
        make_scene("straight", scale=SMALL, seed=bad)
    assert "\n" not in str(e.value) and repr(bad) in str(e.value)


@pytest.mark.parametrize(
    "change",
    [{"style": "afro"}, {"segments_per_strand": 0}, {"segments_per_strand": 70_000},
     {"length": 0.0}, {"thickness": -1.0}, {"taper": 1.0}, {"transparency": 1.5}],
)  # fmt: skip
def test_bad_spec_is_a_config_error(change):
    spec = dataclasses.replace(SCENES["straight"], **change)
    with pytest.raises(ConfigError) as e:
        generate(spec, scale=SMALL)
    assert "\n" not in str(e.value) and "'straight'" in str(e.value)
