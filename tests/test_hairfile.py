"""The .hair reader and writer: bit-exact round trips, one-line errors on bad input, a fuzz corpus.

Test files are assembled byte by byte here (``build``), independently of ``write_hair``, so a
round trip checks the writer against the format rather than against itself.
"""

from __future__ import annotations

import itertools
import os
import struct
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

from hairjax.errors import HairFileError
from hairjax.hair import Hair
from hairjax.hairfile import HairFileWarning, read_hair, write_hair

SEGS = [3, 1, 4, 1, 5, 2]  # 6 strands, 22 points
INFO = b"made by test_hairfile".ljust(88, b"\0")
HEADER = struct.Struct("<4sIIII ff 3f 88s")


def build(segs=SEGS, *, with_segs=True, thickness=True, transparency=True, colors=True,
          n_strands=None, n_points=None, default_segments=7, flags=None, info=INFO,
          defaults=(0.25, 0.5, (0.1, 0.2, 0.3)), seed=0, points=None, thick=None,
          transp=None) -> bytes:
    """Raw bytes of a .hair file; counts and flags can be overridden to make it inconsistent."""
    rng = np.random.default_rng(seed)
    segs = np.asarray(segs, dtype=np.int64)
    p = int((segs + 1).sum())
    if flags is None:
        flags = 2 | (1 if with_segs else 0) | (4 if thickness else 0)
        flags |= (8 if transparency else 0) | (16 if colors else 0)
    d_t, d_tr, d_c = defaults
    out = [HEADER.pack(b"HAIR", len(segs) if n_strands is None else n_strands,
                       p if n_points is None else n_points, flags, default_segments,
                       d_t, d_tr, *d_c, info)]
    if flags & 1:
        out.append(segs.astype("<u2").tobytes())
    pts = rng.normal(size=(p, 3)) if points is None else points
    out.append(np.asarray(pts, "<f4").tobytes())
    if flags & 4:
        out.append(np.asarray(rng.uniform(0.01, 1, p) if thick is None else thick, "<f4")
                   .tobytes())
    if flags & 8:
        out.append(np.asarray(rng.uniform(0, 1, p) if transp is None else transp, "<f4")
                   .tobytes())
    if flags & 16:
        out.append(rng.uniform(0, 1, (p, 3)).astype("<f4").tobytes())
    return b"".join(out)


def put(tmp_path, data: bytes, name="bad.hair") -> Path:
    f = tmp_path / name
    f.write_bytes(data)
    return f


def expect_error(path, *fragments) -> str:
    with pytest.raises(HairFileError) as ei:
        read_hair(path)
    msg = str(ei.value)
    assert "\n" not in msg and "\r" not in msg, msg
    assert Path(path).name in msg, msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


def check_valid(h: Hair) -> None:
    assert h.points.dtype == np.float32 and h.points.flags.c_contiguous
    assert h.points.ndim == 2 and h.points.shape[1] == 3
    assert np.isfinite(h.points).all()
    off = h.strand_offsets
    assert off.dtype == np.int64 and off[0] == 0 and off[-1] == h.num_points
    assert (np.diff(off) >= 1).all() and h.num_strands >= 1 and h.num_segments >= 1
    for name, k in (("thickness", 1), ("transparency", 1), ("colors", 3)):
        a = getattr(h, name)
        if a is not None:
            assert a.dtype == np.float32 and a.shape == ((h.num_points, 3) if k == 3
                                                         else (h.num_points,))
    idx = h.segment_indices()
    assert idx.shape == (h.num_segments, 2)
    strand = np.searchsorted(off, idx, side="right") - 1
    assert (strand[:, 0] == strand[:, 1]).all(), "a segment crosses a strand boundary"


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("with_segs,thickness,transparency,colors",
                         list(itertools.product([False, True], repeat=4)))
def test_round_trip_bit_exact(tmp_path, with_segs, thickness, transparency, colors):
    segs = SEGS if with_segs else [4] * 5  # without the array every strand has the default
    data = build(segs, with_segs=with_segs, thickness=thickness, transparency=transparency,
                 colors=colors, default_segments=7 if with_segs else 4)
    h = read_hair(put(tmp_path, data, "in.hair"))
    check_valid(h)
    assert h.store_segment_counts == with_segs
    assert (h.thickness is not None, h.transparency is not None, h.colors is not None) == (
        thickness, transparency, colors)
    assert h.points_per_strand.tolist() == [s + 1 for s in segs]
    assert h.info == "made by test_hairfile"
    write_hair(tmp_path / "out.hair", h)
    assert (tmp_path / "out.hair").read_bytes() == data


def test_round_trip_raw_info_bytes(tmp_path):
    # Bytes after the first NUL and non-ASCII bytes must survive too.
    info = bytes(range(256))[1:89]
    info = b"abc\0\xff\xe9junk" + info[: 88 - 11]
    data = build(info=info)
    h = read_hair(put(tmp_path, data))
    write_hair(tmp_path / "out.hair", h)
    assert (tmp_path / "out.hair").read_bytes() == data


def find_straight() -> Path | None:
    cands = []
    env = os.environ.get("HAIRJAX_DATA")
    if env:
        cands += [Path(env), Path(env) / "straight.hair", Path(env) / "hair" / "straight.hair"]
    cands.append(Path(__file__).resolve().parents[1].parent / "shared/data/hair/straight.hair")
    return next((c for c in cands if c.is_file()), None)


def test_real_file_straight(tmp_path):
    src = find_straight()
    if src is None:
        pytest.skip("straight.hair not found: set HAIRJAX_DATA or provide "
                    "../shared/data/hair/straight.hair (it is not in the repo)")
    h = read_hair(src)
    check_valid(h)
    assert (h.num_strands, h.num_points, h.num_segments) == (10000, 160000, 150000)
    assert h.colors is not None and h.thickness is None and h.transparency is None
    assert not h.store_segment_counts and h.default_segments == 15
    write_hair(tmp_path / "copy.hair", h)
    assert (tmp_path / "copy.hair").read_bytes() == src.read_bytes()


def test_writer_adds_segments_when_default_does_not_fit(tmp_path):
    h = read_hair(put(tmp_path, build(with_segs=False, segs=[2, 2], default_segments=2)))
    pts = np.zeros((7, 3), np.float32)
    h2 = h.replace(points=pts, strand_offsets=np.array([0, 3, 7]), thickness=None,
                   transparency=None, colors=None)
    write_hair(tmp_path / "o.hair", h2)
    back = read_hair(tmp_path / "o.hair")
    assert back.store_segment_counts and back.points_per_strand.tolist() == [3, 4]


# ---------------------------------------------------------------- bad input: reader


def test_wrong_signature(tmp_path):
    expect_error(put(tmp_path, b"HAIX" + build()[4:]), "signature", "HAIX")


@pytest.mark.parametrize("n", [0, 2, 4, 60, 127])
def test_truncated_header(tmp_path, n):
    expect_error(put(tmp_path, build()[:n]), "truncated header", f"file has {n}")


@pytest.mark.parametrize("name,start", [("segments", 128), ("points", 140),
                                        ("thickness", 140 + 22 * 12),
                                        ("transparency", 140 + 22 * 16),
                                        ("colours", 140 + 22 * 20)])
def test_truncated_array(tmp_path, name, start):
    data = build()
    assert len(data) == 140 + 22 * 32
    msg = expect_error(put(tmp_path, data[: start + 5]), f"truncated {name} array",
                       f"at offset {start}", "file has 5")
    assert "need" in msg


def test_point_count_mismatch_segments_array(tmp_path):
    expect_error(put(tmp_path, build(n_points=21)), "point count 21", "implies 22")


def test_point_count_mismatch_default_segments(tmp_path):
    expect_error(put(tmp_path, build([4] * 5, with_segs=False, default_segments=4,
                                     n_points=26)), "point count 26", "= 25")


def test_default_segments_zero(tmp_path):
    expect_error(put(tmp_path, build([0] * 3, with_segs=False, default_segments=0)),
                 "default segment count 0")


def test_all_segment_counts_zero(tmp_path):
    expect_error(put(tmp_path, build([0, 0, 0])), "0 segments")


def test_segment_counts_beyond_file(tmp_path):
    # Counts and header agree, but the file holds far fewer points than they imply.
    data = build()
    segs = np.array([60000] * 6, "<u2").tobytes()
    bad = data[:8] + struct.pack("<I", 6 * 60001) + data[12:128] + segs + data[140:]
    expect_error(put(tmp_path, bad), "truncated points array", "need 4320072 bytes")
    # Counts disagreeing with the header: the mismatch is named before any size.
    bad = data[:128] + segs + data[140:]
    expect_error(put(tmp_path, bad), "point count 22", "implies 360006")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_point(tmp_path, value):
    pts = np.random.default_rng(1).normal(size=(22, 3))
    pts[13, 1] = value
    expect_error(put(tmp_path, build(points=pts)), "point 13", "coordinates")


@pytest.mark.parametrize("value", [-0.5, np.nan, np.inf])
def test_bad_thickness(tmp_path, value):
    t = np.full(22, 0.1)
    t[9] = value
    expect_error(put(tmp_path, build(thick=t)), "thickness at point 9", repr(float(value)))


@pytest.mark.parametrize("value", [np.nan, -0.1, 1.5])
def test_bad_transparency(tmp_path, value):
    t = np.full(22, 0.5)
    t[4] = value
    expect_error(put(tmp_path, build(transp=t)), "transparency outside [0, 1] at point 4")


def test_bad_default_thickness(tmp_path):
    expect_error(put(tmp_path, build(thickness=False, defaults=(np.nan, 0.5, (1, 1, 1)))),
                 "default thickness")


def test_zero_strands(tmp_path):
    expect_error(put(tmp_path, build([], n_strands=0)), "0 strands")


def test_no_points_flag(tmp_path):
    expect_error(put(tmp_path, build(flags=1)), "no points array")


@pytest.mark.parametrize("with_segs", [False, True])
def test_absurd_counts_rejected_before_allocating(tmp_path, with_segs):
    data = build(with_segs=with_segs, segs=SEGS if with_segs else [7] * 2)[:1024]
    data = data + b"\0" * (1024 - len(data))
    f = put(tmp_path, data[:4] + struct.pack("<II", 2**31 if with_segs else 2**28,
                                             2**31) + data[12:])
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        expect_error(f)
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 1.0
    assert peak < 1 << 20, f"reader allocated {peak} bytes for a 1 KB file"


def test_absurd_point_count_is_a_truncation(tmp_path):
    data = build([2**31 // 4 - 1] * 4, with_segs=False, default_segments=2**31 // 4 - 1,
                 n_points=2**31, points=np.zeros((1, 3)), thickness=False,
                 transparency=False, colors=False)
    expect_error(put(tmp_path, data), "truncated points array", "need 25769803776 bytes")


def test_trailing_garbage_warns(tmp_path):
    f = put(tmp_path, build() + b"\x01" * 37)
    with pytest.warns(HairFileWarning, match="37 trailing bytes"):
        h = read_hair(f)
    check_valid(h)


def test_reserved_flag_bits_warn(tmp_path):
    with pytest.warns(HairFileWarning, match="reserved flag bits 0x40"):
        read_hair(put(tmp_path, build(flags=1 | 2 | 64)))


def test_missing_file(tmp_path):
    expect_error(tmp_path / "nope.hair", "cannot open")


def test_directory(tmp_path):
    (tmp_path / "dir.hair").mkdir()
    expect_error(tmp_path / "dir.hair", "directory")


# ---------------------------------------------------------------- bad input: writer


@pytest.fixture
def good(tmp_path) -> Hair:
    return read_hair(put(tmp_path, build(), "good.hair"))


def assert_write_fails(tmp_path, hair, *fragments):
    out = tmp_path / "w" / "out.hair"
    out.parent.mkdir(exist_ok=True)
    with pytest.raises(HairFileError) as ei:
        write_hair(out, hair)
    msg = str(ei.value)
    assert "\n" not in msg and "out.hair" in msg, msg
    for frag in fragments:
        assert frag in msg, msg
    assert list(out.parent.iterdir()) == [], "a failed write left a file behind"


def test_write_rejects_nan_point(tmp_path, good):
    pts = good.points.copy()
    pts[5, 2] = np.nan
    assert_write_fails(tmp_path, good.replace(points=pts), "point 5")


def test_write_rejects_bad_offsets(tmp_path, good):
    assert_write_fails(tmp_path, good.replace(strand_offsets=good.strand_offsets[:-1]),
                       "strand_offsets")
    off = good.strand_offsets.copy()
    off[2], off[3] = off[3], off[2]
    assert_write_fails(tmp_path, good.replace(strand_offsets=off), "strand 2")


def test_write_rejects_too_long_strand(tmp_path):
    n = 70000
    h = Hair(points=np.zeros((n + 3, 3), np.float32), strand_offsets=np.array([0, 3, n + 3]))
    assert_write_fails(tmp_path, h, "strand 1", "70000 points")


def test_write_rejects_bad_info(tmp_path, good):
    assert_write_fails(tmp_path, good.replace(info="x" * 89), "88")
    assert_write_fails(tmp_path, good.replace(info="\u2603"), "latin-1")


def test_write_rejects_empty(tmp_path):
    h = Hair(points=np.zeros((0, 3), np.float32), strand_offsets=np.array([0]))
    assert_write_fails(tmp_path, h, "strand_offsets")


def test_failed_write_keeps_existing_file(tmp_path, good):
    out = tmp_path / "keep.hair"
    out.write_bytes(b"old")
    with pytest.raises(HairFileError):
        write_hair(out, good.replace(thickness=-good.thickness))
    assert out.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == [
        "good.hair", "keep.hair"]


def test_write_into_missing_directory(tmp_path, good):
    with pytest.raises(HairFileError, match="cannot write"):
        write_hair(tmp_path / "no" / "such" / "x.hair", good)


# ---------------------------------------------------------------- fuzz corpus


def mutations() -> list[tuple[str, bytes]]:
    base = build()
    size = len(base)
    rng = np.random.default_rng(20240607)
    out = []
    for n in sorted({0, 1, 3, 4, 5, 127, 128, 129, 139, 140, 141, size - 1,
                     *rng.integers(0, size, 14).tolist()}):
        out.append((f"trunc{n}", base[:n]))
    for i in range(16):  # half in the counts/flags/defaults, half anywhere in the header
        pos = int(rng.integers(4, 40) if i % 2 else rng.integers(0, 128))
        b = bytearray(base)
        b[pos] ^= int(rng.integers(1, 256))
        out.append((f"hdrflip{i}@{pos}", bytes(b)))
    for i in range(16):  # a quarter in the segments array
        pos = int(rng.integers(128, 140) if i % 4 == 0 else rng.integers(128, size))
        b = bytearray(base)
        b[pos] ^= int(rng.integers(1, 256))
        out.append((f"bodyflip{i}@{pos}", bytes(b)))
    for field, at in (("hair_count", 4), ("point_count", 8), ("default_segs", 16)):
        true = struct.unpack_from("<I", base, at)[0]
        for v in (2**32 - 1, 0, true + 1, max(true - 1, 0), 2**31):
            b = bytearray(base)
            struct.pack_into("<I", b, at, v)
            out.append((f"{field}={v}", bytes(b)))
    for name, start, n in (("points", 140, 66), ("thickness", 140 + 264, 22)):
        for i, v in enumerate([np.nan, np.inf, -np.inf]):
            b = bytearray(base)
            struct.pack_into("<f", b, start + 4 * int(rng.integers(0, n)), v)
            out.append((f"{name}_{v}_{i}", bytes(b)))
    for bit in (1, 2, 4, 8, 16, 32, 1 << 31):
        b = bytearray(base)
        struct.pack_into("<I", b, 12, struct.unpack_from("<I", b, 12)[0] ^ bit)
        out.append((f"flag^{bit}", bytes(b)))
    nosegs = build([5] * 4, with_segs=False, default_segments=5)
    for bit in (1, 4, 16):
        b = bytearray(nosegs)
        struct.pack_into("<I", b, 12, struct.unpack_from("<I", b, 12)[0] ^ bit)
        out.append((f"nosegs_flag^{bit}", bytes(b)))
    out.append(("garbage_tail", base + bytes(rng.integers(0, 256, 50, dtype=np.uint8))))
    out.append(("doubled", base + base))
    return out


CORPUS = mutations()
assert len(CORPUS) >= 60


@pytest.mark.parametrize("name,data", CORPUS, ids=[n for n, _ in CORPUS])
def test_fuzz(tmp_path, name, data):
    f = put(tmp_path, data, "fuzz.hair")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a stray numpy RuntimeWarning is a bug too
        warnings.simplefilter("ignore", HairFileWarning)
        try:
            h = read_hair(f)
        except HairFileError as e:
            msg = str(e)
            assert "\n" not in msg and "fuzz.hair" in msg, msg
            return
    check_valid(h)
    # Whatever the reader accepts, the writer must accept and the reader must re-read the same.
    write_hair(tmp_path / "again.hair", h)
    h2 = read_hair(tmp_path / "again.hair")
    assert np.array_equal(h2.points, h.points)
    assert np.array_equal(h2.strand_offsets, h.strand_offsets)
