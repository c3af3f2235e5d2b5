"""Reader and writer for Cem Yuksel's binary ``.hair`` format.

Layout (little-endian): a 128-byte header, then the arrays the flags announce, in the order
segments (uint16 per strand), points (3 x float32 per point), thickness, transparency (float32
per point), colours (3 x float32 per point). A strand of ``k`` segments owns ``k + 1`` points.

Bad input is the normal case for a reader, so every check runs on the header's numbers before any
array is allocated: a header claiming 2^31 points in a 1 KB file costs nothing. Every failure is
a one-line ``HairFileError`` naming the file; ``write_hair(p, read_hair(f))`` reproduces ``f``
byte for byte (for a file without trailing bytes or reserved flag bits).
"""

from __future__ import annotations

import os
import stat
import struct
import tempfile
import warnings

import numpy as np

from hairjax.errors import HairFileError
from hairjax.hair import Hair

__all__ = ["HairFileWarning", "read_hair", "write_hair"]

SIGNATURE = b"HAIR"
HEADER = struct.Struct("<4sIIII ff 3f 88s")
assert HEADER.size == 128

FLAG_SEGMENTS, FLAG_POINTS, FLAG_THICKNESS, FLAG_TRANSPARENCY, FLAG_COLORS = 1, 2, 4, 8, 16
KNOWN_FLAGS = 31
# (flag, Hair field, name in messages, float32 values per point)
PER_POINT = (
    (FLAG_POINTS, "points", "points", 3),
    (FLAG_THICKNESS, "thickness", "thickness", 1),
    (FLAG_TRANSPARENCY, "transparency", "transparency", 1),
    (FLAG_COLORS, "colors", "colours", 3),
)
UINT32_MAX = 2**32 - 1


class HairFileWarning(UserWarning):
    """A ``.hair`` file we can read but whose oddity the user should know about."""


def _fail(path, what: str) -> HairFileError:
    # The CLI prints str(err) as the whole diagnostic, so it must stay on one line even for odd
    # file names or OS messages.
    return HairFileError(f"{os.fspath(path)}: {what}".replace("\r", "\\r").replace("\n", "\\n"))


def _fmt(v) -> str:
    a = np.atleast_1d(np.asarray(v, dtype=np.float64))
    s = ", ".join(repr(float(x)) for x in a)
    return s if a.size == 1 else f"({s})"


def _check_values(path, points, thickness, transparency, colors, d_thick, d_transp, d_color):
    """Reject what would render as NaN or nonsense; shared by reader and writer so that the
    writer never produces a file the reader refuses."""
    bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise _fail(path, f"non-finite coordinates at point {i}: {_fmt(points[i])} "
                          f"({bad.size} bad in total)")
    if thickness is not None:
        bad = np.flatnonzero(~(np.isfinite(thickness) & (thickness >= 0)))
        if bad.size:
            i = int(bad[0])
            raise _fail(path, f"negative or non-finite thickness at point {i}: "
                              f"{_fmt(thickness[i])} ({bad.size} bad in total)")
    if transparency is not None:
        bad = np.flatnonzero(~((transparency >= 0) & (transparency <= 1)))  # NaN fails both
        if bad.size:
            i = int(bad[0])
            raise _fail(path, f"transparency outside [0, 1] at point {i}: "
                              f"{_fmt(transparency[i])} ({bad.size} bad in total)")
    if colors is not None:
        bad = np.flatnonzero(~np.isfinite(colors).all(axis=1))
        if bad.size:
            i = int(bad[0])
            raise _fail(path, f"non-finite colour at point {i}: {_fmt(colors[i])} "
                              f"({bad.size} bad in total)")
    # Defaults are checked even when an array overrides them: a NaN would not survive the
    # float32 -> float -> float32 round trip bit for bit, and Hair.replace may expose them later.
    if not (np.isfinite(d_thick) and d_thick >= 0):
        raise _fail(path, f"bad default thickness {_fmt(d_thick)} (need finite, >= 0)")
    if not (0 <= d_transp <= 1):
        raise _fail(path, f"bad default transparency {_fmt(d_transp)} (need [0, 1])")
    if not np.isfinite(d_color).all():
        raise _fail(path, f"bad default colour {_fmt(d_color)} (need finite)")


def _need(path, name: str, nbytes: int, offset: int, size: int) -> None:
    if offset + nbytes > size:
        raise _fail(path, f"truncated {name} array: need {nbytes} bytes at offset {offset}, "
                          f"file has {max(size - offset, 0)}")


def _read_array(f, path, name: str, dtype, count: int, offset: int, size: int) -> np.ndarray:
    nbytes = count * np.dtype(dtype).itemsize
    _need(path, name, nbytes, offset, size)
    out = np.empty(count, dtype=dtype)  # safe: bounded by the file size just checked
    got = f.readinto(memoryview(out).cast("B")) if nbytes else 0
    if got != nbytes:  # the file shrank between stat and read
        raise _fail(path, f"truncated {name} array: read {got} of {nbytes} bytes at "
                          f"offset {offset}")
    return out


def read_hair(path) -> Hair:
    """Read a ``.hair`` file into a ``Hair``; raise ``HairFileError`` on anything wrong."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise _fail(path, f"cannot open: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise _fail(path, "not a regular file" + (" (a directory)" if stat.S_ISDIR(st.st_mode)
                                                   else ""))
    size = st.st_size
    try:
        with open(path, "rb") as f:
            return _read(f, path, size)
    except OSError as e:
        raise _fail(path, f"read error: {e.strerror or e}") from None


def _read(f, path, size: int) -> Hair:
    head = f.read(HEADER.size)
    if len(head) >= 4 and head[:4] != SIGNATURE:
        raise _fail(path, f"not a .hair file: signature {head[:4]!r}, expected {SIGNATURE!r}")
    if len(head) < HEADER.size:
        raise _fail(path, f"truncated header: need {HEADER.size} bytes, file has {len(head)}")
    _, n_strands, n_points, flags, d_segs, d_thick, d_transp, *rest = HEADER.unpack(head)
    d_color, info = tuple(rest[:3]), rest[3]

    if not flags & FLAG_POINTS:
        raise _fail(path, f"no points array (flags = {flags:#x}, bit 0x2 unset)")
    if flags & ~KNOWN_FLAGS:
        warnings.warn(f"{os.fspath(path)}: ignoring reserved flag bits "
                      f"{flags & ~KNOWN_FLAGS:#x} (flags = {flags:#x})", HairFileWarning,
                      stacklevel=3)
    if n_strands == 0:
        raise _fail(path, "0 strands: nothing to render")
    has_segs = bool(flags & FLAG_SEGMENTS)
    if not has_segs:
        if d_segs == 0:
            raise _fail(path, f"no segments array and default segment count 0 "
                              f"({n_strands} strands of a single point)")
        implied = n_strands * (d_segs + 1)
        if implied != n_points:
            raise _fail(path, f"point count {n_points} does not match {n_strands} strands x "
                              f"({d_segs} default segments + 1) = {implied}")

    offset = HEADER.size
    if has_segs:
        segs = _read_array(f, path, "segments", "<u2", n_strands, offset, size)
        offset += segs.nbytes
        per_strand = segs.astype(np.int64) + 1
        implied = int(per_strand.sum())
        if implied != n_points:
            raise _fail(path, f"point count {n_points} does not match the segments array, "
                              f"which implies {implied} points")
        if implied == n_strands:
            raise _fail(path, f"all {n_strands} strands have 0 segments: nothing to render")

    # Check the whole remaining layout against the file size before allocating any of it.
    end = offset
    for flag, _, name, k in PER_POINT:
        if flags & flag:
            _need(path, name, n_points * 4 * k, end, size)
            end += n_points * 4 * k
    arrays = {}
    for flag, field, name, k in PER_POINT:
        if flags & flag:
            a = _read_array(f, path, name, "<f4", n_points * k, offset, size)
            offset += a.nbytes
            a = a.astype(np.float32, copy=False)
            arrays[field] = a.reshape(n_points, 3) if k == 3 else a
    if size > offset:
        warnings.warn(f"{os.fspath(path)}: ignoring {size - offset} trailing bytes after the "
                      f"last array (offset {offset})", HairFileWarning, stacklevel=3)

    _check_values(path, arrays["points"], arrays.get("thickness"), arrays.get("transparency"),
                  arrays.get("colors"), d_thick, d_transp, d_color)
    if has_segs:
        offsets = np.zeros(n_strands + 1, dtype=np.int64)
        np.cumsum(per_strand, out=offsets[1:])
    else:  # only now, when the points read prove n_strands is no bigger than the file allows
        offsets = np.arange(n_strands + 1, dtype=np.int64) * (d_segs + 1)
    return Hair(
        strand_offsets=offsets,
        default_thickness=d_thick,
        default_transparency=d_transp,
        default_color=d_color,
        # latin-1 maps each byte to one code point, so any 88 bytes survive; stripping only the
        # trailing NULs is undone exactly by the writer's NUL padding.
        info=info.decode("latin-1").rstrip("\0"),
        store_segment_counts=has_segs,
        default_segments=d_segs,
        **arrays,
    )


def _as_f32(path, hair: Hair, field: str, k: int) -> np.ndarray | None:
    a = getattr(hair, field)
    if a is None:
        return None
    try:
        a = np.ascontiguousarray(a, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise _fail(path, f"{field} is not a float array: {e}") from None
    want = (hair.num_points, 3) if k == 3 else (hair.num_points,)
    if a.shape != want:
        raise _fail(path, f"{field} has shape {a.shape}, expected {want}")
    return a


def _encode(path, hair: Hair) -> bytes:
    pts = np.asarray(hair.points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise _fail(path, f"points have shape {pts.shape}, expected (P, 3)")
    off = np.asarray(hair.strand_offsets)
    n_points, n_strands = pts.shape[0], off.size - 1
    if off.ndim != 1 or n_strands < 1 or not np.issubdtype(off.dtype, np.integer):
        raise _fail(path, f"strand_offsets must be a 1-D integer array of S + 1 >= 2 entries, "
                          f"got shape {off.shape} dtype {off.dtype}")
    if off[0] != 0 or off[-1] != n_points:
        raise _fail(path, f"strand_offsets run {int(off[0])}..{int(off[-1])}, "
                          f"expected 0..{n_points}")
    segs = np.diff(off.astype(np.int64)) - 1
    bad = np.flatnonzero((segs < 0) | (segs > 0xFFFF))
    if bad.size:
        s = int(bad[0])
        raise _fail(path, f"strand {s} has {int(segs[s]) + 1} points; a strand needs 1 to "
                          f"65536 points (uint16 segment count)")
    if not segs.any():
        raise _fail(path, f"all {n_strands} strands have 0 segments: nothing to render")
    if n_points > UINT32_MAX or n_strands > UINT32_MAX:
        raise _fail(path, f"{n_strands} strands / {n_points} points exceed the uint32 header")
    d_segs = int(hair.default_segments)
    if not 0 <= d_segs <= UINT32_MAX:
        raise _fail(path, f"default_segments {d_segs} does not fit uint32")
    # The segments array may be left out only when the header's default describes every strand.
    store = bool(hair.store_segment_counts) or bool((segs != d_segs).any())
    try:
        info = hair.info.encode("latin-1")
    except UnicodeEncodeError as e:
        raise _fail(path, f"info has a character outside latin-1 at index {e.start}") from None
    if len(info) > 88:
        raise _fail(path, f"info is {len(info)} bytes, the header holds 88")
    d_thick = np.float32(hair.default_thickness)
    d_transp = np.float32(hair.default_transparency)
    d_color = np.asarray(hair.default_color, dtype=np.float32).reshape(-1)
    if d_color.shape != (3,):
        raise _fail(path, f"default_color has {d_color.size} components, expected 3")

    arrays = {field: _as_f32(path, hair, field, k) for _, field, _, k in PER_POINT}
    _check_values(path, arrays["points"], arrays["thickness"], arrays["transparency"],
                  arrays["colors"], d_thick, d_transp, d_color)
    flags = FLAG_SEGMENTS if store else 0
    flags |= sum(flag for flag, field, _, _ in PER_POINT if arrays[field] is not None)
    parts = [HEADER.pack(SIGNATURE, n_strands, n_points, flags, d_segs, d_thick, d_transp,
                         *d_color.tolist(), info.ljust(88, b"\0"))]
    if store:
        parts.append(segs.astype("<u2").tobytes())
    parts += [arrays[field].astype("<f4", copy=False).tobytes()
              for _, field, _, _ in PER_POINT if arrays[field] is not None]
    return b"".join(parts)


def write_hair(path, hair: Hair) -> None:
    """Write ``hair`` to ``path`` atomically: either the whole new file or nothing appears.

    The segments array is written when ``hair.store_segment_counts`` is set or when the header's
    ``default_segments`` does not describe every strand.
    """
    data = _encode(path, hair)  # validate fully before touching the disk
    dirname = os.path.dirname(os.path.abspath(path))
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=dirname, prefix=f".{os.path.basename(path)}.",
                                   suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes the file 0600; keep the mode of the file we replace, else 0644 (reading
        # the umask would mean setting it, which races with other threads).
        mode = stat.S_IMODE(os.stat(path).st_mode) if os.path.isfile(path) else 0o644
        os.chmod(tmp, mode)
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        raise _fail(path, f"cannot write: {e.strerror or e}") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
