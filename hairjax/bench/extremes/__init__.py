"""Extreme cases: a named table of small hand-made scenes, each checked against the float64
numpy oracle (``hairjax.oracle``) with the tolerance stated in its row of ``CASES``.

A case is a small hand-made scene (padded to ``E_PAD`` segments with dummies 1000 scene sizes
away, so that every jitted kernel compiles once for all cases), ``R`` primary rays, ``R`` shadow
rays (from the primary rays' first hits towards the case's two lights, the origin segment
excluded as the transmittance pass does), a camera and the lights. Checks per case:

* closest-k (exact cut-off), AABB and hybrid trees: the kept list is a valid "k nearest" of the
  oracle's hits, each hit distance within ``t_rtol * t + t_atol * size``; AT total = the product
  of the taus where every hit is kept;
* any-hit transmittance vs the oracle's product (and < threshold where the product is);
* cone cases: the rays5 cone walk vs a float64 re-trace of its 5 spiral rays (the paper rule
  applied to the oracle's hit counts), the analytic coverage vs ``coverage_exact_np``;
* an end-to-end ``driver.render``: no NaN/Inf in image, alpha, test counts; alpha in [0, 1].

Rounding makes some hits undecidable in float32 (a ray tangent to a cylinder to within rounding,
a shadow ray starting on a surface, a light on a hair). The oracle therefore answers three times
per ray: exactly, with every cylinder grown by an ambiguity band ("possible" hits) and shrunk by
it ("certain" hits); band = ``band`` x 2^-24 x (ray-to-segment distance + length + radius) +
4e-6 radius: the float32 error of ``ray_cylinder``'s shifted-origin arithmetic, plus its rim
tolerance. A kernel must report every certain hit nearer than its k-th and only possible ones;
t is compared where the exact oracle hits, the tolerance widened by the hit's own conditioning
(how far t moves when the cylinder grows or shrinks by the band: sqrt-large for a grazing ray).
The number of undecidable hits is reported per case, never silently dropped.

Besides the table: fragment-list overflow counted per sample (kernel and render status;
the walk is stackless, shown on a radix-tree chain deeper than 64), bit-identical cone renders
across runs and tile sizes, no self-shadowing acne through the transmittance pass, and a
point light exactly at a shading point.

The tests (``tests/test_extremes_*.py``) and ``python -m hairjax.bench.extremes_report`` (every
case, ``--slow`` adds the heavy ones, the largest error per case) share these modules:

    truth    the banded float64 oracle and the k-list check
    geo      ``Geo`` (one case's scene and rays), shared settings, scene-building helpers
    scenes   groom, offsets, camera distances, parallel / perpendicular / grazing rays
    shapes   degenerate shapes, lights in the hair, cones, walls of hair
    cases    ``CASES``: the table, each row a scene and its tolerances
    kernels  trees, prims and oracle answers cached per case; the jitted kernels
    measure  each check as a dict of problems and largest errors
    renders  end-to-end renders of a case

Kernels compile once per array shape; renders of the same settings reuse the driver's compiled
passes.
"""
