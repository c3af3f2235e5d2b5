"""The paper's own numbers, transcribed from its Tables 1-6 (shared/paper/cone-tracing-hair.txt).

Measured there on a GeForce GTX 780 Ti at 1024x1024, the reference being stochastic ray tracing
at 16x16 averaged over ten frames. Keys are the paper's rows; ``PAPER_ROWS`` in ``spec`` maps our
scene names onto them. Times are seconds, RMS errors and shares percent, sizes MB.
"""

from __future__ import annotations

ROWS = ("Curly", "Dark Straight", "Natural", "Straight", "Wavy", "Wavy Thin")

# Table 1: (strands, segments)
TABLE1 = {
    "Curly": (50_000, 3_390_000),
    "Dark Straight": (50_000, 1_200_000),
    "Natural": (10_000, 1_500_000),
    "Straight": (10_000, 150_000),
    "Wavy": (50_000, 2_400_000),
    "Wavy Thin": (10_000, 863_000),
}

# Tables 2 and 3: cone tracing at rate N (NxN) -> (render seconds, RMS %)
CONE = {
    "Curly": {1: (18, 6.67), 2: (78, 3.15), 3: (180, 2.01), 4: (328, 1.40), 5: (507, 1.03),
              6: (749, 0.86)},
    "Dark Straight": {1: (12, 9.31), 2: (54, 4.54), 3: (124, 2.84), 4: (188, 2.31),
                      5: (297, 1.76), 6: (426, 1.52)},
    "Natural": {1: (10, 8.22), 2: (42, 3.23), 3: (97, 2.11), 4: (140, 1.53), 5: (221, 1.23),
                6: (318, 1.09)},
    "Straight": {1: (6, 6.45), 2: (26, 2.93), 3: (59, 1.89), 4: (87, 1.75), 5: (136, 1.49),
                 6: (195, 1.34)},
    "Wavy": {1: (12, 5.70), 2: (52, 2.64), 3: (118, 1.60), 4: (215, 1.14), 5: (332, 0.86),
             6: (491, 0.70)},
    "Wavy Thin": {1: (8, 6.33), 2: (33, 2.97), 3: (77, 1.92), 4: (138, 1.51), 5: (215, 1.11),
                  6: (316, 0.90)},
}
# The asterisked rate: the lowest the paper judged equivalent to the reference.
EQUIVALENT_RATE = {"Curly": 4, "Dark Straight": 6, "Natural": 4, "Straight": 5, "Wavy": 5,
                   "Wavy Thin": 5}
# Table 3: stochastic 16x16 reference, (average render seconds, render-time variation seconds)
REFERENCE = {
    "Curly": (1118, 8.64),
    "Dark Straight": (716, 5.92),
    "Natural": (562, 1.92),
    "Straight": (311, 2.88),
    "Wavy": (696, 5.60),
    "Wavy Thin": (443, 4.96),
}

# Table 4: % of render time per phase, (shading, light transmittance, tracing);
# ray tracing at 16x16, cone tracing at the equivalent rate
PHASES_RAY = {
    "Curly": (20.74, 42.75, 36.51),
    "Dark Straight": (24.09, 36.68, 39.23),
    "Natural": (25.94, 55.05, 19.01),
    "Straight": (35.00, 46.70, 18.30),
    "Wavy": (25.91, 39.31, 34.78),
    "Wavy Thin": (26.97, 57.40, 15.63),
}
PHASES_CONE = {
    "Curly": (36.48, 31.54, 31.98),
    "Dark Straight": (41.56, 23.56, 34.88),
    "Natural": (40.69, 39.16, 20.15),
    "Straight": (48.96, 31.82, 19.22),
    "Wavy": (42.79, 25.16, 32.05),
    "Wavy Thin": (41.26, 41.35, 17.39),
}

# Table 5: (AABB MB, AABB transfer s, hybrid MB, hybrid transfer s, speedup ray, speedup cone);
# speedup = hybrid performance relative to AABB (below 1: the hybrid is slower)
BVH = {
    "Curly": (746, 12.40, 837, 18.76, 0.74, 0.70),
    "Dark Straight": (264, 4.37, 302, 7.04, 0.74, 0.71),
    "Natural": (332, 5.15, 337, 5.68, 0.89, 0.86),
    "Straight": (33, 0.57, 39, 0.96, 0.74, 0.74),
    "Wavy": (528, 8.74, 592, 13.20, 0.75, 0.71),
    "Wavy Thin": (190, 3.17, 203, 4.00, 0.78, 0.76),
}

# Table 6: intersection-test reduction of the hybrid BVH vs AABB, % (ray, cone)
TEST_REDUCTION = {
    "Curly": (78, 69),
    "Dark Straight": (71, 59),
    "Natural": (18, 13),
    "Straight": (84, 71),
    "Wavy": (72, 60),
    "Wavy Thin": (57, 46),
}

# Figures 9-10: the colour bins of intersection tests per pixel (lower bounds) and colours.
TEST_BINS = (0, 1, 20, 40, 80, 160)
TEST_BIN_LABELS = ("0", "1-19", "20-39", "40-79", "80-159", ">159")
TEST_BIN_COLORS = ("#9e9e9e", "#1f4fd8", "#2ca02c", "#f2d40c", "#e31a1c", "#67000d")

SETTINGS = {"gpu": "NVIDIA GeForce GTX 780 Ti", "cpu": "Intel Core i7-4770K", "image": 1024,
            "reference_rate": 16, "reference_frames": 10, "cone_rates": (1, 2, 3, 4, 5, 6)}


def speedup_at_equivalence(row: str) -> float:
    """Figure 8: reference time over the cone time at the asterisked rate."""
    return REFERENCE[row][0] / CONE[row][EQUIVALENT_RATE[row]][0]


def speedup(row: str, rate: int) -> float:
    """Figure 7: reference time over the cone time at ``rate``."""
    return REFERENCE[row][0] / CONE[row][rate][0]
