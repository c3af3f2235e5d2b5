"""When is a cone image as good as the reference? Three rules, each named where it is used.

(a) ``paper_rule``, the paper's rule made explicit: equivalent when the RMS against reference
    frame 0 is at most ``PAPER_RMS`` percent. The paper judged by eye; its starred rows lie at
    0.86-1.53% RMS, and its unstarred Wavy 4x4 at 1.14% shows that it was no single bound, so
    1.5% is a reading, not a quotation. The tables' Equiv. and Speedup columns use this rule.
(b) ``strict_rule``: equivalent when the cone is at least as close to reference frame 0 as the
    other reference frames are (their mean error against frame 0), by FLIP and by RMS both. A
    biased estimator at a fixed rate may never pass; then the rule says "none" and by how much
    the best rate missed (``margin``: the larger of the two error ratios, <= 1 passes).
(c) ``equal_error_speedup``: the stochastic ray tracer's time to reach the cone's error,
    interpolated in log-log between its measured (time, error) points (errors against the mean
    of the reference frames), over the cone's time. It may be below 1. A cone error outside
    the measured errors is "beyond range" and no speedup is extrapolated: below the best ray
    point the speedup is at least (slowest ray time / cone time), above the worst at most
    (fastest ray time / cone time), and those bounds are reported instead.
"""

from __future__ import annotations

import math
import statistics

__all__ = ["PAPER_RMS", "RULES", "equal_error_speedup", "paper_rule", "pareto", "strict_rule"]

PAPER_RMS = 1.5
RULES = {
    "paper": f"(a) paper: RMS against reference frame 0 <= {PAPER_RMS:g}%",
    "strict": "(b) strict: FLIP and RMS against reference frame 0 <= the other reference "
              "frames' mean FLIP and RMS against frame 0",
    "equal_error": "(c) equal error: stochastic ray time to reach the cone's error (log-log "
                   "interpolation of the ray points, errors against the mean of the reference "
                   "frames) / cone time",
}


def paper_rule(rows, threshold: float = PAPER_RMS) -> dict:
    """Lowest rate of ``rows`` ({"rate", "rms"}) with rms <= ``threshold``, or None."""
    for r in sorted(rows, key=lambda r: r["rate"]):
        if r["rms"] <= threshold:
            return {"rate": r["rate"], "margin": r["rms"] / threshold}
    best = min(rows, key=lambda r: r["rms"]) if rows else None
    return {"rate": None, "margin": best and best["rms"] / threshold,
            "closest_rate": best and best["rate"]}


def strict_bounds(ref_rms, ref_flip) -> dict:
    """The strict rule's bounds: the other reference frames' mean errors against frame 0."""
    if not ref_rms or not ref_flip:
        raise ValueError("strict rule: needs at least two reference frames")
    return {"rms": statistics.fmean(ref_rms), "flip": statistics.fmean(ref_flip)}


def strict_margin(row, bounds) -> float:
    """max(rms / bound, flip / bound): at most 1 when ``row`` passes the strict rule."""
    ratio = lambda x, b: x / b if b > 0 else (1.0 if x <= 0 else math.inf)
    return max(ratio(row["rms"], bounds["rms"]), ratio(row["flip"], bounds["flip"]))


def strict_rule(rows, ref_rms, ref_flip) -> dict:
    """Lowest rate of ``rows`` ({"rate", "rms", "flip"}) passing (b); else None with the
    smallest margin and its rate."""
    bounds = strict_bounds(ref_rms, ref_flip)
    for r in sorted(rows, key=lambda r: r["rate"]):
        if strict_margin(r, bounds) <= 1.0:
            return {"rate": r["rate"], "margin": strict_margin(r, bounds), "bounds": bounds}
    best = min(rows, key=lambda r: strict_margin(r, bounds)) if rows else None
    return {"rate": None, "margin": best and strict_margin(best, bounds),
            "closest_rate": best and best["rate"], "bounds": bounds}


def pareto(points) -> list[tuple[float, float]]:
    """(seconds, error) points on the error-vs-time front: by time, each with a lower error
    than every faster one (a slower point that is no better is never the time to reach it)."""
    front = []
    for t, e in sorted((float(t), float(e)) for t, e in points if t > 0 and e > 0):
        if not front or e < front[-1][1]:
            front.append((t, e))
    return front


def equal_error_speedup(points, error: float, seconds: float) -> dict:
    """(c) for a cone row of ``error`` and ``seconds`` against ray ``points`` (seconds, error).

    Returns {"speedup": float or None, "ray_seconds": float or None, "beyond": None, "below" or
    "above" (the cone error is below / above every ray error), "bound": the one-sided bound
    when beyond}."""
    front = pareto(points)
    if not front or seconds <= 0 or error <= 0:
        return {"speedup": None, "ray_seconds": None, "beyond": "no points", "bound": None}
    slowest, fastest = front[-1], front[0]
    if error < slowest[1]:
        return {"speedup": None, "ray_seconds": None, "beyond": "below",
                "bound": slowest[0] / seconds}
    if error > fastest[1]:
        return {"speedup": None, "ray_seconds": None, "beyond": "above",
                "bound": fastest[0] / seconds}
    for (t0, e0), (t1, e1) in zip(front, front[1:] or front):
        if e1 <= error <= e0:
            if e0 == e1:
                t = t0
            else:
                w = (math.log(error) - math.log(e0)) / (math.log(e1) - math.log(e0))
                t = math.exp(math.log(t0) + w * (math.log(t1) - math.log(t0)))
            return {"speedup": t / seconds, "ray_seconds": t, "beyond": None, "bound": None}
    t = front[0][0]  # one point, error equal to it
    return {"speedup": t / seconds, "ray_seconds": t, "beyond": None, "bound": None}


def describe_speedup(res: dict) -> str:
    """"2.31", ">= 4.2 (beyond range)", "<= 0.1 (beyond range)" or "—"."""
    if res.get("speedup") is not None:
        return f"{res['speedup']:.2f}"
    if res.get("bound") is None:
        return "—"
    return (">= " if res["beyond"] == "below" else "<= ") + f"{res['bound']:.2g} (beyond range)"
