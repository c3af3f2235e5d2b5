"""One render's pixels as tile tasks over the workers, assembled into the serial image.

Each task renders a contiguous run of the frame's pixel ids with ``driver.render(cfg, scene,
pixels=ids)``, whose rows are bit-identical to those pixels of the whole-frame render (a
pixel's samples depend only on its id and the seed), so the assembled image, alpha and test
counts are the serial render's, bit for bit. Times add up the workers' own: ``total`` and the
phases are seconds of rendering summed over the tasks (measured where each ran), ``wall`` the
time this process waited for all of them.
"""

from __future__ import annotations

import time

import numpy as np

from hairjax.cluster.session import Session
from hairjax.cluster.tasks import run_tasks
from hairjax.cluster.worker import Outcome, RenderTask

__all__ = ["TASKS_PER_WORKER", "render_tiles", "split_pixels"]

# Tasks per worker: more than one, so that a slow or lost worker holds up a small share of the
# frame and the others take the rest; few enough that each task's set-up stays small.
TASKS_PER_WORKER = 4
PHASES = ("trace", "transmittance", "shading")


def split_pixels(total: int, parts: int) -> list[np.ndarray]:
    """``parts`` (at most ``total``) contiguous runs of the ids 0..total-1, sizes within 1."""
    return np.array_split(np.arange(total, dtype=np.int64), max(1, min(parts, total)))


def render_tiles(cfg, session: Session, *, progress=False, tasks: int | None = None):
    """(RenderResult of the whole frame, extra JSON record of the tasks) for ``cfg``."""
    from hairjax.renderer.result import RenderResult, Status

    t0 = time.perf_counter()
    width, height = cfg.image.width, cfg.image.height
    total = width * height
    parts = split_pixels(total, tasks or TASKS_PER_WORKER * len(session.workers))
    work = [RenderTask(f"tile{i}", cfg, cfg, ids) for i, ids in enumerate(parts)]
    by_key = {t.key: t for t in work}
    image = np.zeros((total, 3), np.float32)
    alpha = np.zeros((total,), np.float32)
    tests = np.zeros((total, 2), np.int64)
    outcomes: list[Outcome] = []

    def done(o: Outcome) -> None:
        session.check_kind(o.worker)
        ids, r = by_key[o.key].pixels, o.result
        image[ids], alpha[ids], tests[ids] = r.image, r.alpha, r.tests
        outcomes.append(o)

    run_tasks(session, work, done, progress=progress,
              desc=f"{cfg.name} {cfg.render.method} {cfg.render.rate}x{cfg.render.rate}")
    rs = [o.result for o in outcomes]
    add = lambda get: sum(get(r) for r in rs)
    times = {p: add(lambda r, p=p: r.timings[p]) for p in PHASES}
    times.update(total=sum(times.values()), compile=add(lambda r: r.timings["compile"]),
                 prepare=sum(o.prepare_seconds for o in outcomes),
                 wall=time.perf_counter() - t0, cpu=add(lambda r: r.timings["cpu"]))
    shadow = {k: add(lambda r, k=k: r.counters[k])
              for k in ("shadow_node_tests", "shadow_prim_tests", "shadow_rays")}
    samples = total * cfg.render.rate ** 2
    status = Status(**{f: add(lambda r, f=f: getattr(r.status, f))
                       for f in ("fragment_overflow_samples", "culled_beyond_k_samples",
                                 "samples")})
    # every task builds the transmittance source for its own pixels: the builds add up
    shadows = {**rs[0].shadows, **{k: add(lambda r, k=k: r.shadows[k])
                                   for k in ("compile", "build")}}
    result = RenderResult(
        image=image.reshape(height, width, 3), alpha=alpha.reshape(height, width),
        tests=tests.reshape(height, width, 2), timings=times,
        counters={"node_tests_per_pixel": float(tests[:, 0].mean()),
                  "prim_tests_per_pixel": float(tests[:, 1].mean()), **shadow},
        status=status,
        rays_per_second=samples / max(times["trace"], 1e-9),
        total_rays_per_second=(samples + shadow["shadow_rays"])
        / max(times["trace"] + times["transmittance"], 1e-9),
        tiles=add(lambda r: r.tiles), shadows=shadows,
        devices=sum({o.worker.address: o.worker.devices for o in outcomes}.values()),
        tile_pixels=max(r.tile_pixels for r in rs), tile_samples=max(r.tile_samples for r in rs),
        bvh=rs[0].bvh, strands=rs[0].strands)
    extra = {"cluster": {**session.describe(), "tasks": [
        {"pixels": int(by_key[o.key].pixels.size), "first_pixel": int(by_key[o.key].pixels[0]),
         "worker": o.worker.address, "host": o.worker.host, "pid": o.worker.pid,
         "device": o.worker.device, "seconds": o.result.timings["total"],
         "compile_seconds": o.result.timings["compile"], "prepare_seconds": o.prepare_seconds}
        for o in sorted(outcomes, key=lambda o: int(by_key[o.key].pixels[0]))]}}
    return result, extra
