"""``--cluster`` addresses and the dask client behind them.

``local:N``: a ``LocalCluster`` of N worker processes with one thread each (a render is one
jax program; two in one process would share its devices), on 127.0.0.1 only. ``tcp://HOST:PORT``:
a running ``dask scheduler`` and the workers that joined it. Either way the session asks every
worker for its jax device once, so that cache keys name the device the renders run on and a
table never mixes times of two device kinds.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Self

from hairjax.errors import HairjaxError

__all__ = ["Address", "ClusterError", "Session", "WorkerInfo", "check_workers", "open_session",
           "parse_address"]

CONNECT_TIMEOUT_S = 5  # an unreachable scheduler fails this fast, not after dask's 30 s
WORKER_WAIT_S = 120  # how long a scheduler may have no worker before the run gives up
RETRIES = 3  # reruns of a task whose worker raised; a killed worker's task is rescheduled anyway


class ClusterError(HairjaxError):
    """A --cluster that cannot be used: bad address, no dask, no scheduler, mixed devices."""


@dataclass(frozen=True)
class Address:
    text: str  # as given on the command line
    workers: int  # local:N's N; 0 for a scheduler address
    url: str  # tcp://HOST:PORT, or "" for local

    @property
    def local(self) -> bool:
        return not self.url


def parse_address(text: str) -> Address:
    m = re.fullmatch(r"local:(\d+)", text)
    if m and int(m.group(1)) >= 1:
        return Address(text, int(m.group(1)), "")
    if re.fullmatch(r"tcp://[^\s:/]+:\d+", text):
        return Address(text, 0, text)
    raise ClusterError(f"--cluster {text}: must be local:N (N >= 1 worker processes) or "
                       "tcp://HOST:PORT (a running dask scheduler)")


@dataclass(frozen=True)
class WorkerInfo:
    """A worker as it describes itself (``worker.describe``)."""

    address: str
    host: str
    pid: int
    backend: str
    device: str
    devices: int
    cpus: int
    jax: str
    code: str  # the renderer source it runs (``cache.code_fingerprint``): must be this one's

    def kind(self) -> tuple[str, str]:
        return self.backend, self.device


@dataclass
class Session:
    """An open client; ``workers`` as they were when it opened."""

    address: Address
    client: object  # distributed.Client
    cluster: object | None  # the LocalCluster this session started, else None
    workers: tuple[WorkerInfo, ...]

    def key_environment(self) -> dict:
        """What the render cache's keys record of the device (``cache.render_key``)."""
        backend, device = self.workers[0].kind()
        return {"backend": backend, "device": device}

    def check_kind(self, info: WorkerInfo) -> None:
        """A result from a worker of another device kind (one that joined later) is refused:
        its time would sit in a table beside times of another device."""
        if info.kind() != self.workers[0].kind():
            raise ClusterError(f"--cluster {self.address.text}: worker {info.address} runs on "
                               f"{info.device} ({info.backend}), the others on "
                               f"{self.workers[0].device}: one device kind per run")

    def shares_cores(self) -> bool:
        """Whether CPU workers share a machine's cores (a LocalCluster, or several workers
        of a scheduler on one host): renders that run side by side slow each other."""
        hosts = [w.host for w in self.workers]
        return self.workers[0].backend == "cpu" and (
            self.cluster is not None or len(set(hosts)) < len(hosts))

    def summary(self) -> str:
        w = self.workers
        hosts = sorted({x.host for x in w})
        text = (f"Renders ran as dask tasks on {len(w)} worker(s) ({self.address.text}; "
                f"{w[0].backend}, {w[0].device}, {w[0].devices} device(s) each; host(s) "
                f"{', '.join(hosts)}); each render's time is measured on its worker.")
        if self.shares_cores():
            text += (f" Workers on one host share its {w[0].cpus} CPU cores ({len(w)} workers "
                     f"on {len(hosts)} host(s)), so renders that ran side by side slowed each "
                     "other: compare these times with care.")
        return text

    def describe(self) -> dict:
        return {"address": self.address.text, "local": self.address.local,
                "shares_cores": self.shares_cores(),
                "workers": [vars(x) for x in self.workers], "summary": self.summary()}

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _dask():
    try:
        import distributed
    except ImportError:
        raise ClusterError("--cluster needs dask.distributed: python -m pip install -e "
                           "\".[cluster]\"") from None
    return distributed


def open_session(text: str, *, wait_s: float = WORKER_WAIT_S, min_workers: int = 1) -> Session:
    """Start or join the cluster ``text`` names and describe its workers: local:N's N, or at
    least ``min_workers`` of a scheduler's, within ``wait_s`` seconds."""
    address = parse_address(text)
    distributed = _dask()
    from hairjax.cluster import worker

    cluster = None
    try:
        if address.local:
            # Worker processes inherit this process's environment: PYTHONPATH, XLA_FLAGS (the
            # CLI's device count) and the XLA cache folder, so they compile what it would.
            # No memory limit: the renderer sizes its tiles by render.memory_budget_mb, and a
            # nanny that restarts a worker past its share would only repeat the render.
            cluster = distributed.LocalCluster(
                n_workers=address.workers, threads_per_worker=1, processes=True,
                host="127.0.0.1", dashboard_address=None, memory_limit=0, silence_logs=50)
            client = distributed.Client(cluster, timeout=CONNECT_TIMEOUT_S)
        else:
            client = distributed.Client(address.url, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as e:
        if cluster is not None:
            cluster.close()
        what = "cannot start a LocalCluster" if address.local else "cannot reach the scheduler"
        raise ClusterError(f"--cluster {text}: {what} ({_first_line(e)})") from None
    from hairjax.experiments.cache import code_fingerprint

    try:
        try:
            client.wait_for_workers(address.workers or min_workers, timeout=wait_s)
            infos = client.run(worker.describe)
        except (OSError, TimeoutError) as e:
            raise ClusterError(f"--cluster {text}: no worker joined within {wait_s:g} s "
                               f"({_first_line(e)})") from None
        workers = tuple(infos[a] for a in sorted(infos))
        check_workers(text, workers, code_fingerprint("cone"))
    except BaseException:  # refused or interrupted: stop what this call started
        client.close()
        if cluster is not None:
            cluster.close()
        raise
    return Session(address, client, cluster, workers)


def _first_line(e: BaseException) -> str:
    return (str(e).splitlines() or [type(e).__name__])[0]


def check_workers(text: str, workers, code: str) -> None:
    """Refuse workers that run another renderer source than ``code`` (their images would not
    be this renderer's) or devices of more than one kind (their times would not compare)."""
    other = [w for w in workers if w.code != code]
    if other:
        raise ClusterError(f"--cluster {text}: worker {other[0].address} runs another hairjax "
                           f"source (hash {other[0].code}, here {code}): its images would not "
                           "be this renderer's")
    kinds = sorted({w.kind() for w in workers})
    if len(kinds) > 1:
        raise ClusterError(f"--cluster {text}: workers run on different devices ("
                           + ", ".join(f"{d} ({b})" for b, d in kinds)
                           + "): times of two device kinds do not compare; one kind per run")
