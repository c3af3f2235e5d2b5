"""Shared by the extreme-case tests (tests/test_extremes_*.py): case parameters with their
marks, one failure listing a check's problems, and the CLI's persistent XLA cache."""

import jax
import pytest

from hairjax.runtime import enable_compilation_cache


def _xla_cache():
    """The CLI's persistent XLA cache (``runtime.xla_cache_dir``, HAIRJAX_XLA_CACHE=off: none):
    the cases' kernels and renders compile once across runs of the suite."""
    if not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache()


_xla_cache()


def case_param(case, *extra, check=None, slow=False):
    marks = [pytest.mark.slow] if case.slow or slow else []
    if check and check in case.xfail:
        marks.append(pytest.mark.xfail(strict=True, reason=case.xfail[check]))
    return pytest.param(case.name, *extra, id="-".join([case.name, *map(str, extra)]),
                        marks=marks)


def fail_problems(probs, limit=12):
    if probs:
        pytest.fail(f"{len(probs)} problem(s):\n" + "\n".join(probs[:limit]))
