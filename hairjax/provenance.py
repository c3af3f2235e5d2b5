"""The git commit a process runs, read once when it starts.

Results and tables name the code that made them. A long run (a benchmark, the cpu tables) may
outlive a commit made while it runs, so the commit is read at import, before any render, and
not when the results are written.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["git_commit"]


def _read_commit() -> str:
    root = Path(__file__).resolve().parents[1]
    try:
        run = lambda *a: subprocess.run(["git", "-C", str(root), *a], capture_output=True,
                                        text=True, timeout=10, check=True).stdout.strip()
        head = run("rev-parse", "--short=12", "HEAD")
        dirty = run("status", "--porcelain", "--untracked-files=no", "--", "hairjax")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


_COMMIT = _read_commit()


def git_commit() -> str:
    """The renderer's git commit (short) when this process started, "+dirty" when tracked
    files of the package differed from it (results and figures a run writes do not count), or
    "unknown" outside a git checkout."""
    return _COMMIT
