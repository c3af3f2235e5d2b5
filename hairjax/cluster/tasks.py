"""Submitting render tasks and taking their outcomes as they finish."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from hairjax.cluster.session import RETRIES, ClusterError, Session
from hairjax.cluster.worker import Outcome, RenderTask, render_task

__all__ = ["run_tasks"]


def run_tasks(session: Session, tasks: Sequence[RenderTask], done: Callable[[Outcome], None],
              *, progress: bool = False, desc: str = "tasks") -> None:
    """Run ``tasks`` on the session's workers; ``done(outcome)`` for each as it arrives (in
    this process, so the render cache is written by one writer). A task whose worker dies is
    rescheduled by dask on another worker (up to the scheduler's ``allowed-failures``); one
    that raises is retried ``RETRIES`` times, then its error ends the run. Futures still
    pending when this returns early (an error, Ctrl-C) are cancelled: what finished before
    is already in the cache, so a re-run renders only the rest."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker
    from tqdm import tqdm

    client = session.client

    def result(fut) -> Outcome:
        try:
            return fut.result()
        except KilledWorker as e:
            raise ClusterError(f"--cluster {session.address.text}: a task killed every worker "
                               f"that ran it ({e})") from None

    futures = [client.submit(render_task, t, key=f"hairjax-{t.key}-{i}", pure=False,
                             retries=RETRIES) for i, t in enumerate(tasks)]
    bar = tqdm(total=len(tasks), desc=desc, unit="task", disable=not progress)
    try:
        for fut in as_completed(futures):
            done(result(fut))
            bar.update(1)
    finally:
        bar.close()
        client.cancel([f for f in futures if not f.done()])
