"""What runs on a dask worker: its description and the render tasks.

Nothing here imports jax at module level: a worker unpickles a task (and imports this module)
before ``_setup`` has set the process's XLA device count, which only takes effect before jax
starts. Each worker keeps the scenes it prepared (BVH built, arrays on its devices) for the
next task of the same scene, a few at a time.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from hairjax.cluster.session import WorkerInfo

__all__ = ["Outcome", "RenderTask", "describe", "render_task"]

PREPARED_SCENES = 2  # per worker: a table works through its scenes one after the other
_PREPARED: OrderedDict = OrderedDict()
_READY = False


def _setup() -> None:
    """Once per worker process: one XLA host device per core (unless XLA_FLAGS or
    HAIRJAX_DEVICES say otherwise) and the persistent XLA cache, as the CLI sets them."""
    global _READY
    if _READY:
        return
    from hairjax import runtime

    runtime.one_device_per_core()
    runtime.enable_compilation_cache()
    _READY = True


def describe(dask_worker=None) -> WorkerInfo:
    """This worker: host, process, jax backend, device kind and count (starts jax)."""
    _setup()
    import jax

    from hairjax.experiments.cache import code_fingerprint

    dev = jax.devices()[0]
    address = dask_worker.address if dask_worker is not None else _address()
    return WorkerInfo(address=address, host=socket.gethostname(), pid=os.getpid(),
                      backend=jax.default_backend(),
                      device=getattr(dev, "device_kind", str(dev)), devices=len(jax.devices()),
                      cpus=os.cpu_count() or 1, jax=jax.__version__,
                      code=code_fingerprint("cone"))


def _address() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return ""


@dataclass(frozen=True)
class RenderTask:
    """One render: ``cfg`` on the scene ``prepare_cfg`` prepares, of ``pixels`` (frame ids,
    ``driver.render``'s) or the whole frame."""

    key: str
    cfg: object  # hairjax.config.Config
    prepare_cfg: object
    pixels: np.ndarray | None = None
    frame: int = 0  # the experiment's repeat number, recorded beside the render
    # > 0: also time the whole frame on its strided sample (``runner.timed_frame``), where the
    # render runs, after a discarded render when ``warm_up``
    frame_samples: int = 0
    warm_up: bool = False


@dataclass(frozen=True)
class Outcome:
    """A task's render as the worker made it: the result (timings measured there), the worker,
    whether it built the scene for it, and when it finished."""

    key: str
    result: object  # hairjax.renderer.result.RenderResult
    worker: WorkerInfo
    prepared: bool
    prepare_seconds: float  # building the scene for this task (0 when the worker had it)
    created: str
    frame_time: dict | None = None  # the whole frame's times, when the task asked for them


def _scene(cfg):
    """(prepared scene, whether it was built now) from this worker's few kept scenes."""
    from hairjax.renderer import driver

    key = json.dumps(cfg.to_dict(), sort_keys=True, default=str)
    if key in _PREPARED:
        _PREPARED.move_to_end(key)
        return _PREPARED[key], False
    while len(_PREPARED) >= PREPARED_SCENES:
        _PREPARED.popitem(last=False)
    scene = _PREPARED[key] = driver.prepare(cfg)
    return scene, True


def render_task(task: RenderTask) -> Outcome:
    _setup()
    from hairjax.renderer import driver

    t0 = time.perf_counter()
    scene, built = _scene(task.prepare_cfg)
    prepare_seconds = time.perf_counter() - t0
    result = driver.render(task.cfg, scene, pixels=task.pixels)
    frame = None
    if task.frame_samples:
        from hairjax.experiments.runner import timed_frame

        frame = timed_frame(task.cfg, scene, task.frame_samples, warm_up=task.warm_up)
    return Outcome(task.key, result, describe(), built, prepare_seconds,
                   time.strftime("%Y-%m-%dT%H:%M:%S"), frame)
