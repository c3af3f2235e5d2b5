"""An experiment's renders as dask tasks, its tables assembled here exactly as the serial
runner assembles them.

A table decides what to render as it goes (Table 2's sweep stops at the lowest equivalent
rate), so the renders are not known before it runs. ``execute`` runs the table's own code in
rounds: in a round, a render the cache holds is read as usual, and a missing one becomes a
task and is answered with a placeholder (black, zero tests) so that the table can go on and
ask for the rest. The round's tasks then run on the workers and their outcomes go into the
render cache. The next round sees them; the first round that misses nothing is the serial
runner's pass over a full cache, and its tables are the results. A placeholder is a copy of
the scene's reference frame 0 (black while that is missing too), so every rule finds it
"equivalent" and a sweep never asks past the rate it is at: a sweep that goes further with
real images costs one more round per rate, never a render the serial runner would not make.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hairjax.cluster.session import Session, WorkerInfo
from hairjax.cluster.tasks import run_tasks
from hairjax.cluster.worker import Outcome, RenderTask
from hairjax.errors import HairjaxError
from hairjax.experiments.cache import RenderCache
from hairjax.experiments.runner import Render, Runner
from hairjax.experiments.tables import run_table

__all__ = ["ClusterRunner", "SessionCache", "execute", "executor"]

MAX_ROUNDS = 64  # a table whose every round misses something would otherwise never end


class SessionCache(RenderCache):
    """The render cache, and readable for what this run stored even with ``read=False``
    (``--rerender``: stored renders are not reused, this run's are)."""

    def __init__(self, root, read: bool = True):
        super().__init__(root, read)
        self.fresh: set[str] = set()
        self._last: tuple[str, dict | None] | None = None  # has() then get() read once

    def get(self, key: str) -> dict | None:
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        hit = (RenderCache(self.root).get(key) if key in self.fresh and not self.read
               else super().get(key))
        self._last = (key, hit)
        return hit

    def put(self, key, result, meta):
        exr = super().put(key, result, meta)
        self.fresh.add(key)
        self._last = None
        return exr


@dataclass
class Made:
    """What the rounds rendered on the workers: each key's worker, and the totals the serial
    runner counts (``counts``, ``render_seconds``)."""

    workers: dict[str, WorkerInfo] = field(default_factory=dict)
    prepared: int = 0
    render_seconds: float = 0.0
    rounds: int = 0


class ClusterRunner(Runner):
    """A ``Runner`` that never renders: a miss is queued as a task (``pending``) and answered
    with a placeholder; renders made on the workers count as rendered, not cached."""

    def __init__(self, spec, cache: SessionCache, session: Session, made: Made, **kw):
        super().__init__(spec, cache, **kw)
        self.session = session
        self.made = made
        self.key_environment = session.key_environment()
        self.pending: dict[str, RenderTask] = {}
        self._counted: set[str] = set()

    def render(self, scene, bvh, method, rate, coverage=None, frame=0, shadows=None) -> Render:
        cfg, key, _ = self.request(scene, bvh, method, rate, coverage, frame, shadows)
        if key in self._renders or self.cache.get(key) is not None:
            r = super().render(scene, bvh, method, rate, coverage, frame, shadows)
            if key in self.made.workers and key not in self._counted:
                self._counted.add(key)  # the serial runner's first request of it rendered it
                r.cached = False
                self.counts["cached"] -= 1
                self.counts["rendered"] += 1
            return r
        if key not in self.pending:
            pixels = None if self.windows is None else self.windows.pixel_ids()
            samples = self.spec.frame_samples if self.windows is not None else 0
            self.pending[key] = RenderTask(key, cfg, self.config(scene, bvh, "ray", 1), pixels,
                                           frame, samples, self.warms_up(method, rate, frame))
        return self._placeholder(key, cfg, frame, scene, bvh)

    def _placeholder(self, key, cfg, frame, scene, bvh) -> Render:
        _, ref_key, _ = self.request(scene, bvh, "ray", self.spec.reference_rate)
        ref = self._renders.get(ref_key)
        if self.windows is None:
            shape = (cfg.image.height, cfg.image.width)
        else:
            shape = self.windows.mosaic(np.zeros(len(self.windows.pixel_ids()))).shape
        arrays = {"image": np.zeros((*shape, 3), np.float32),
                  "alpha": np.zeros(shape, np.float32), "tests": np.zeros((*shape, 2), np.int64)}
        if ref is not None and ref.image is not None:
            arrays = {"image": ref.image.copy(), "alpha": ref.alpha.copy(),
                      "tests": ref.tests.copy()}
        phases = {p: 1.0 for p in ("trace", "transmittance", "shading", "total")}
        meta = {"frame": frame, "timings": phases,
                "counters": {"node_tests_per_pixel": 0.0, "prim_tests_per_pixel": 0.0},
                "status": {"fragment_overflow_samples": 0, "culled_beyond_k_samples": 0,
                           "samples": 1}, "bvh": {"leaves": 0}, "strands": 0}
        return self._record(key, cfg, meta, False, "", arrays)

    def execution(self) -> dict:
        hosts = {}
        for w in self.made.workers.values():
            hosts[w.host] = hosts.get(w.host, 0) + 1
        return {**self.session.describe(), "rounds": self.made.rounds,
                "renders_per_host": hosts}


def execute(spec, cache: RenderCache, *, session: Session, progress=False, log=None
            ) -> tuple[Runner, dict]:
    """``experiment.run_experiment``'s ``execute``: the table's renders as tasks on
    ``session``'s workers, in rounds (module docstring); (runner, table) of the last round."""
    cache = SessionCache(cache.root, cache.read)
    made = Made()
    for _ in range(MAX_ROUNDS):
        run = ClusterRunner(spec, cache, session, made, log=log)
        try:
            table = run_table(run)
        except HairjaxError:
            raise
        except Exception:
            # A placeholder can lead a table's arithmetic astray; with real images it will
            # not, and without placeholders the error is real.
            if not run.pending:
                raise
            table = None
        if not run.pending:
            run.counts["prepared"] += made.prepared
            run.render_seconds = made.render_seconds
            return run, table
        made.rounds += 1
        _render_round(session, run, cache, made, progress,
                      f"{spec.table} round {made.rounds}")
    raise HairjaxError(f"{spec.table}: still missing renders after {MAX_ROUNDS} rounds")


def _render_round(session, run: ClusterRunner, cache: SessionCache, made: Made, progress,
                  desc) -> None:
    tasks = run.pending

    def done(o: Outcome) -> None:
        session.check_kind(o.worker)
        task = tasks[o.key]
        result = o.result
        if run.windows is not None:  # the mosaic the serial runner stores
            result = dataclasses.replace(result, **{k: run.windows.mosaic(v)
                                                    for k, v in result.arrays().items()})
        meta = result.meta()
        meta.update(config=task.cfg.to_dict(), frame=task.frame,
                    environment=worker_environment(o.worker), created=o.created,
                    prepare_seconds_on_worker=o.prepare_seconds)
        if o.frame_time is not None:
            meta["frame_time"] = o.frame_time
        cache.put(o.key, result, meta)
        made.workers[o.key] = o.worker
        made.prepared += int(o.prepared)
        made.render_seconds += float(result.timings["wall"])

    run_tasks(session, list(tasks.values()), done, progress=progress, desc=desc)


def worker_environment(w: WorkerInfo) -> dict:
    """A render's ``environment`` in its cache JSON: the worker's, where it ran."""
    return {"backend": w.backend, "device": w.device, "devices": w.devices, "jax": w.jax,
            "cpus": w.cpus, "host": w.host, "pid": w.pid, "worker": w.address}


def executor(session: Session | None) -> Callable:
    """``run_experiment``'s ``execute`` for ``session`` (None: the serial runner)."""
    if session is None:
        from hairjax.experiments.experiment import serial

        return serial
    return functools.partial(execute, session=session)
