"""Shared by the extreme-case tests (tests/test_extremes_*.py): case parameters with their
marks, and one failure listing a check's problems."""

import pytest


def case_param(case, *extra, check=None, slow=False):
    marks = [pytest.mark.slow] if case.slow or slow else []
    if check and check in case.xfail:
        marks.append(pytest.mark.xfail(strict=True, reason=case.xfail[check]))
    return pytest.param(case.name, *extra, id="-".join([case.name, *map(str, extra)]),
                        marks=marks)


def fail_problems(probs, limit=12):
    if probs:
        pytest.fail(f"{len(probs)} problem(s):\n" + "\n".join(probs[:limit]))
