"""``RenderResult``: what :func:`hairjax.renderer.driver.render` returns.

The arrays (image, alpha, per-pixel test counts) and the render's record: per-phase timings,
traversal counters, the ``Status`` of result codes, throughput, tiling and the BVH statistics.
``meta()`` is that record as the JSON the CLI and the experiment cache write beside the EXR
(its keys in field order), ``channels()`` the EXR's channels beside RGB.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["ARRAYS", "RenderResult", "Status"]

# The array fields: in the EXR, not in the JSON.
ARRAYS = ("image", "alpha", "tests")


@dataclasses.dataclass(frozen=True)
class Status:
    """Result codes of a render, counted over the real (not padding) samples."""

    # samples with a hit that found the k-list full (the hit reached AT only)
    fragment_overflow_samples: int
    # samples whose exact cut-off culled a node entered beyond the k-th hit (its hits, if any,
    # reached neither the list nor AT)
    culled_beyond_k_samples: int
    samples: int  # samples rendered: pixels x rate^2

    def lost_any(self) -> bool:
        """Whether any sample lost a hit from its fragment list (the CLI prints a note)."""
        return bool(self.fragment_overflow_samples or self.culled_beyond_k_samples)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class RenderResult:
    """One render. With ``render(..., pixels=ids)`` the arrays are rows in the order of ``ids``:
    image [P, 3], alpha [P], tests [P, 2]."""

    image: np.ndarray  # [H, W, 3] float32 linear RGB
    alpha: np.ndarray  # [H, W] float32 coverage
    tests: np.ndarray  # [H, W, 2] int64 node box tests, primitive tests of the primary samples
    # seconds: trace, transmittance, shading (the phases), total (their sum), compile, prepare
    # (scene set-up and BVH build when render built the scene, else 0), wall (all of it), and
    # cpu (process CPU seconds in the phases)
    timings: dict
    # node_tests_per_pixel, prim_tests_per_pixel (float, primary samples); shadow_node_tests,
    # shadow_prim_tests, shadow_rays (int, summed over the tiles)
    counters: dict
    status: Status
    rays_per_second: float  # primary samples per trace second
    total_rays_per_second: float  # primary and shadow rays per trace + transmittance second
    tiles: int
    # the light-transmittance source (``hairjax.shadows.SourceInfo``): kind ("bvh", "grid",
    # "volume" or "avsm"), compile and build seconds (inside timings' compile and
    # transmittance), bytes and resolution of what was built for it
    shadows: dict
    devices: int
    tile_pixels: int  # pixels per tile
    tile_samples: int  # samples per tile (its compiled capacity)
    bvh: dict  # the scene's BVH statistics (``render.prepare.Scene.bvh``)
    strands: int

    def meta(self) -> dict:
        """Every field but the arrays, as plain JSON-able data, in field order."""
        out = {}
        for f in dataclasses.fields(self):
            if f.name not in ARRAYS:
                v = getattr(self, f.name)
                out[f.name] = v.to_dict() if isinstance(v, Status) else v
        return out

    def channels(self) -> dict:
        """The EXR's channels beside RGB: alpha ``A`` and the per-pixel test counts."""
        return {"A": self.alpha, "node_tests": self.tests[..., 0].astype(np.float32),
                "prim_tests": self.tests[..., 1].astype(np.float32)}

    def srgb(self) -> np.ndarray:
        """The image for display: sRGB-encoded, clamped to [0, 1], float64 (as the PNG is, before
        its 8-bit rounding); ``plt.imshow(result.srgb())`` shows it."""
        from hairjax.renderer.output import srgb_encode

        return srgb_encode(self.image)

    def arrays(self) -> dict:
        """``{"image", "alpha", "tests"}``, as the experiment cache reads a stored render."""
        return {k: getattr(self, k) for k in ARRAYS}
