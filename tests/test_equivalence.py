"""The three equivalence rules on synthetic rows and error-vs-time points with known answers."""

import math

import pytest

from hairjax.experiments import equivalence as eqv


def _rows(*errs):
    return [{"rate": r, "rms": rms, "flip": flip} for r, (rms, flip) in enumerate(errs, 1)]


def test_paper_rule_is_the_lowest_rate_at_or_under_the_threshold():
    rows = _rows((6.0, 0.2), (2.0, 0.1), (1.5, 0.08), (0.9, 0.05))
    assert eqv.paper_rule(rows)["rate"] == 3  # 1.5% passes: "at most"
    assert eqv.paper_rule(rows, threshold=1.0)["rate"] == 4
    none = eqv.paper_rule(rows, threshold=0.5)
    assert none["rate"] is None and none["closest_rate"] == 4
    assert none["margin"] == pytest.approx(0.9 / 0.5)


def test_strict_rule_needs_both_flip_and_rms_within_the_reference_frames():
    ref_rms, ref_flip = [1.0, 1.2], [0.04, 0.06]  # bounds: 1.1% and 0.05
    rows = _rows((3.0, 0.2), (1.0, 0.07), (1.2, 0.04), (1.05, 0.05))
    got = eqv.strict_rule(rows, ref_rms, ref_flip)
    assert got["rate"] == 4  # 2: FLIP too high; 3: RMS too high; 4: both within
    assert got["bounds"] == {"rms": pytest.approx(1.1), "flip": pytest.approx(0.05)}
    none = eqv.strict_rule(rows[:3], ref_rms, ref_flip)
    assert none["rate"] is None and none["closest_rate"] == 3
    assert none["margin"] == pytest.approx(1.2 / 1.1)  # the worse of the two ratios
    with pytest.raises(ValueError, match="two reference frames"):
        eqv.strict_rule(rows, [], [])


def test_equal_error_speedup_interpolates_in_log_log():
    # error = 10 / sqrt(seconds): a straight line in log-log, so interpolation is exact
    pts = [(t, 10 / math.sqrt(t)) for t in (1.0, 4.0, 16.0, 64.0)]
    got = eqv.equal_error_speedup(pts, error=10 / math.sqrt(8.0), seconds=2.0)
    assert got["ray_seconds"] == pytest.approx(8.0) and got["speedup"] == pytest.approx(4.0)
    slow = eqv.equal_error_speedup(pts, error=5.0, seconds=8.0)  # slower than the rays: < 1
    assert slow["speedup"] == pytest.approx(0.5)
    on_point = eqv.equal_error_speedup(pts, error=10 / 4, seconds=1.0)
    assert on_point["speedup"] == pytest.approx(16.0)


def test_equal_error_speedup_beyond_the_points_gives_a_bound_not_a_number():
    pts = [(1.0, 4.0), (4.0, 2.0), (16.0, 1.0)]
    below = eqv.equal_error_speedup(pts, error=0.5, seconds=2.0)
    assert below["speedup"] is None and below["beyond"] == "below"
    assert below["bound"] == pytest.approx(8.0)  # the rays need more than 16 s
    above = eqv.equal_error_speedup(pts, error=9.0, seconds=2.0)
    assert above["beyond"] == "above" and above["bound"] == pytest.approx(0.5)
    assert eqv.describe_speedup(below) == ">= 8 (beyond range)"
    assert eqv.describe_speedup(above) == "<= 0.5 (beyond range)"
    assert eqv.equal_error_speedup([], 1.0, 1.0)["beyond"] == "no points"


def test_pareto_drops_slower_points_that_are_no_better():
    pts = [(1.0, 4.0), (2.0, 5.0), (4.0, 2.0), (8.0, 2.0), (16.0, 1.0)]
    assert eqv.pareto(pts) == [(1.0, 4.0), (4.0, 2.0), (16.0, 1.0)]
    # a noisy slower point does not bend the curve: 3.0 is reached at 2 s (log-log midpoint)
    got = eqv.equal_error_speedup(pts, error=math.sqrt(8.0), seconds=1.0)
    assert got["ray_seconds"] == pytest.approx(2.0)
