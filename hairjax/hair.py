"""The in-memory hair model shared by the reader, the procedural grooms and the renderer.

``Hair`` mirrors what a ``.hair`` file holds: the arrays it has, and the defaults that stand in
for the arrays it lacks (kept as ``None`` so a scene that does not need colour or transparency
never allocates them). ``Segments`` is the flat, device-ready primitive list the BVH and the
tracers consume: one generalized cylinder per pair of consecutive points of a strand.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Hair:
    """A hair model as flat arrays (host side, numpy).

    Strand ``s`` owns ``points[strand_offsets[s]:strand_offsets[s + 1]]``; a strand of ``k``
    points has ``k - 1`` segments. Per-point arrays are ``None`` when the source lacks them;
    the ``default_*`` fields then apply to every point.
    """

    points: np.ndarray  # [P, 3] float32
    strand_offsets: np.ndarray  # [S + 1] int64, strand_offsets[0] == 0, strand_offsets[-1] == P
    thickness: np.ndarray | None = None  # [P] float32 (diameter-like width, as in the format)
    transparency: np.ndarray | None = None  # [P] float32 in [0, 1]; 1 = fully transparent
    colors: np.ndarray | None = None  # [P, 3] float32 linear RGB in [0, 1]
    default_thickness: float = 1.0
    default_transparency: float = 0.0
    default_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    info: str = ""
    # Whether the per-strand segment-count array is stored (a .hair file may rely on the
    # header's default count instead); kept so that write(read(f)) reproduces f bit for bit.
    store_segment_counts: bool = True
    default_segments: int = 0

    @property
    def num_strands(self) -> int:
        return int(self.strand_offsets.shape[0] - 1)

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def points_per_strand(self) -> np.ndarray:
        """[S] int64 number of points of each strand."""
        return np.diff(self.strand_offsets)

    @property
    def num_segments(self) -> int:
        return int(np.maximum(self.points_per_strand - 1, 0).sum())

    def segment_indices(self) -> np.ndarray:
        """[E, 2] int32 point-index pairs (i, i + 1); never crosses a strand boundary."""
        last = np.zeros(self.num_points, dtype=bool)  # point is the last of its strand
        ends = self.strand_offsets[1:] - 1
        last[ends[ends >= 0]] = True
        first = np.flatnonzero(~last).astype(np.int32)
        return np.stack([first, first + 1], axis=1)

    def present_arrays(self) -> list[str]:
        names = ["points"]
        names += [n for n in ("thickness", "transparency", "colors") if getattr(self, n) is not None]
        return names

    def nbytes(self) -> dict[str, int]:
        out = {"points": self.points.nbytes, "strand_offsets": self.strand_offsets.nbytes}
        for n in ("thickness", "transparency", "colors"):
            a = getattr(self, n)
            if a is not None:
                out[n] = a.nbytes
        return out

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of the points, ([3], [3]) float32 (empty hair: zeros)."""
        if self.num_points == 0:
            z = np.zeros(3, np.float32)
            return z, z
        return self.points.min(axis=0), self.points.max(axis=0)

    def replace(self, **kw) -> Hair:
        return dataclasses.replace(self, **kw)


@dataclass(frozen=True)
class Segments:
    """Device-ready primitives: one capped cylinder per segment (host numpy; move with jnp.asarray).

    A segment's radius is the mean of its two endpoint radii: the paper intersects plain
    cylinders, and the OBB of a leaf, (-r, -r, 0)-(r, r, len), needs one radius. Colour and
    transparency are the mean of the endpoints' values, or ``None`` where the hair has no such
    array (the renderer then uses the scalar default, and no per-segment array exists at all).
    """

    p0: np.ndarray  # [E, 3] float32 first endpoint
    p1: np.ndarray  # [E, 3] float32 second endpoint
    radius: np.ndarray  # [E] float32
    transparency: np.ndarray | None  # [E] float32 or None (then default_transparency)
    colors: np.ndarray | None  # [E, 3] float32 or None (then default_color)
    default_transparency: float
    default_color: tuple[float, float, float]
    strand: np.ndarray  # [E] int32 index of the strand each segment belongs to

    @property
    def count(self) -> int:
        return int(self.p0.shape[0])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-segment AABBs of the capped cylinder, ([E, 3], [E, 3]) float32.

        The exact box of a cylinder of radius r around p0-p1 is the endpoints' box grown per axis
        by r * sqrt(1 - d_axis^2) (d the unit axis); we grow by r, which is conservative and
        keeps the box valid for the spherical joints a strand's neighbours may add.
        """
        r = self.radius[:, None]
        lo = np.minimum(self.p0, self.p1) - r
        hi = np.maximum(self.p0, self.p1) + r
        return lo.astype(np.float32), hi.astype(np.float32)

    def centroids(self) -> np.ndarray:
        """[E, 3] float32 segment midpoints (the Morton-code keys)."""
        return (0.5 * (self.p0 + self.p1)).astype(np.float32)


def segments_of(hair: Hair, radius_factor: float = 0.4) -> Segments:
    """Build the segment list of ``hair``; radius = ``radius_factor`` x thickness.

    The original implementation of the paper used radius = 0.4 x thickness; it is a config field.
    """
    idx = hair.segment_indices()
    i0, i1 = idx[:, 0], idx[:, 1]
    if hair.thickness is None:
        radius = np.full(idx.shape[0], radius_factor * hair.default_thickness, np.float32)
    else:
        t = hair.thickness
        radius = (radius_factor * 0.5 * (t[i0] + t[i1])).astype(np.float32)
    transparency = None
    if hair.transparency is not None:
        transparency = (0.5 * (hair.transparency[i0] + hair.transparency[i1])).astype(np.float32)
    colors = None
    if hair.colors is not None:
        colors = (0.5 * (hair.colors[i0] + hair.colors[i1])).astype(np.float32)
    strand = (np.searchsorted(hair.strand_offsets, i0, side="right") - 1).astype(np.int32)
    return Segments(
        p0=hair.points[i0],
        p1=hair.points[i1],
        radius=radius,
        transparency=transparency,
        colors=colors,
        default_transparency=float(hair.default_transparency),
        default_color=tuple(float(c) for c in hair.default_color),
        strand=strand,
    )
