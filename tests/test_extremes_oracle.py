"""The extreme-case table against the float64 oracle (``hairjax.bench.extremes``): closest-k
and any-hit transmittance on the AABB and hybrid trees, and the cone walk, for every case."""

from __future__ import annotations

import pytest
from extremes_util import case_param, fail_problems

from hairjax.bench import extremes_report
from hairjax.bench.extremes.cases import CONE_CASES, KERNEL_CASES
from hairjax.bench.extremes.measure import measure_closest, measure_cone, measure_shadow


def _closest_slow(case, variant):
    # transparency_0's opaque hair compiles its own closest-k kernels (Prims.opacity is
    # static): its hybrid twin is slow; its fast cover is test_closest_k_matches_oracle
    # [transparency_0-aabb] (opaque hits) with every other case's hybrid (OBB leaves)
    return variant in case.slow_variants or (case.name, variant) == ("transparency_0", "hybrid")


@pytest.mark.parametrize("name, variant", [
    case_param(c, v, check=f"closest-{v}", slow=_closest_slow(c, v))
    for c in KERNEL_CASES for v in c.variants])
def test_closest_k_matches_oracle(name, variant):
    m = measure_closest(name, variant)
    fail_problems(m["problems"])
    assert m["hits"] > 0


@pytest.mark.parametrize("name, variant", [
    case_param(c, v, check=f"anyhit-{v}", slow=v in c.slow_variants)
    for c in KERNEL_CASES for v in c.variants])
def test_anyhit_transmittance_matches_oracle(name, variant):
    m = measure_shadow(name, variant)
    fail_problems(m["problems"])



@pytest.mark.parametrize("name, coverage", [
    case_param(c, cov, check=f"cone-{cov}") for c in CONE_CASES for cov in ("rays5", "analytic")])
def test_cone_walk_matches_oracle(name, coverage):
    m = measure_cone(name, "aabb", coverage)
    fail_problems(m["problems"])
    assert m["fragments"] > 0


def test_report_prints_a_row_per_case_and_the_overflow_scenes(capsys):
    """``python -m hairjax.bench.extremes_report`` on one case: exit 0, its row, the overflow
    lines (kernels compiled by the tests above, so seconds)."""
    assert extremes_report.main(["--cases", "radius_1e-02"]) == 0
    out = capsys.readouterr().out
    assert "1 extreme cases" in out
    row = next(line for line in out.splitlines() if line.startswith("radius_1e-02 "))
    assert row.rstrip().endswith("ok")
    assert out.count("rays with > k hits") == 4
