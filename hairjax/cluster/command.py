"""The command line's ``--cluster`` option, for ``hairjax render`` and ``hairjax experiment``.

``cli.py`` calls ``add_argument`` when it builds those parsers and ``session`` around their
runs; without ``--cluster`` nothing here imports dask and the commands run as before.
"""

from __future__ import annotations

import argparse
import contextlib

__all__ = ["add_argument", "session"]


def add_argument(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--cluster", metavar="local:N|tcp://HOST:PORT",
                   help=f"run {what} as dask tasks: local:N starts N single-threaded worker "
                        "processes here, tcp://HOST:PORT joins a running dask scheduler "
                        "(needs the [cluster] extra; docs/cluster.md)")


def session(args: argparse.Namespace):
    """A context holding the open ``Session`` for ``args.cluster``, or None without one."""
    text = getattr(args, "cluster", None)
    if not text or getattr(args, "figures_only", False):  # nothing to render
        return contextlib.nullcontext(None)
    from hairjax.cluster.session import open_session

    return open_session(text)
