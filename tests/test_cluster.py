"""--cluster: experiment renders and one render's tiles as dask tasks give the serial results.

A LocalCluster of 2 workers runs a ci table (same images, bit for bit, and the same table but
for times); ``hairjax render --cluster local:2`` writes the serial EXR; a real ``dask
scheduler`` and two ``dask worker`` processes render a frame, survive a worker killed in the
middle of a task, and let an interrupted experiment resume with only the missing renders; an
unreachable scheduler is one error line. Every worker runs one XLA device (HAIRJAX_DEVICES=1,
as this test process has), so the workers load what the serial renders compiled from the
persistent XLA cache. Only 127.0.0.1.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from hairjax import cli
from hairjax.cluster import session as cluster_session
from hairjax.config import load_config

ROOT = Path(__file__).resolve().parents[1]
TABLE2 = ROOT / "configs" / "experiments" / "table2.toml"
TINY = """name = "tiny"
[scene]
procedural = "straight"
scale = 0.02
[image]
width = 32
height = 32
[render]
method = "cone"
rate = 2
"""
TIME_WORDS = ("seconds", "speedup", "percent", "times", "equal_error")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _untimed(v):
    """``v`` without the entries that hold times (or quantities made of times)."""
    if isinstance(v, dict):
        return {k: _untimed(x) for k, x in v.items() if not any(w in k for w in TIME_WORDS)}
    if isinstance(v, list):
        return [_untimed(x) for x in v]
    return v


@pytest.fixture(scope="module", autouse=True)
def one_device():
    """Workers started from here (they inherit the environment) make one XLA device each."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HAIRJAX_DEVICES", "1")
        yield


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny config and its serial render's EXR bytes."""
    root = tmp_path_factory.mktemp("tiny")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    assert cli.main(["render", str(cfg), "--out", str(root / "serial"), "--quiet"]) == 0
    return {"config": cfg, "exr": (root / "serial" / "tiny.exr").read_bytes(), "root": root}


def _cli(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_unreachable_scheduler_is_one_line_and_exit_2(capsys, tiny):
    port = _free_port()  # closed again: nothing listens there
    t0 = time.perf_counter()
    code, out, err = _cli(capsys, "render", tiny["config"], "--cluster",
                          f"tcp://127.0.0.1:{port}", "--out", tiny["root"] / "never")
    assert time.perf_counter() - t0 < 4 * cluster_session.CONNECT_TIMEOUT_S
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert err.startswith(f"hairjax: error: --cluster tcp://127.0.0.1:{port}: cannot reach the "
                          "scheduler"), err
    assert not (tiny["root"] / "never").exists()
    code, _, err = _cli(capsys, "render", tiny["config"], "--cluster", "local:0")
    assert code == 2 and err.startswith("hairjax: error: --cluster local:0: must be local:N")


def test_without_dask_the_error_names_the_extra(capsys, monkeypatch, tiny):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if not installed
    code, _, err = _cli(capsys, "render", tiny["config"], "--cluster", "local:2")
    assert code == 2 and err.count("\n") == 1 and '".[cluster]"' in err, err


def test_workers_of_two_device_kinds_or_another_source_are_refused():
    cpu = cluster_session.WorkerInfo("tcp://127.0.0.1:1", "a", 1, "cpu", "cpu", 1, 2, "0", "c")
    gpu = dataclasses.replace(cpu, address="tcp://127.0.0.1:2", backend="gpu", device="H100")
    cluster_session.check_workers("local:2", (cpu, cpu), "c")
    with pytest.raises(cluster_session.ClusterError,
                       match=r"\(cpu \(cpu\), H100 \(gpu\)\): times"):
        cluster_session.check_workers("local:2", (cpu, gpu), "c")
    with pytest.raises(cluster_session.ClusterError, match="another hairjax source"):
        cluster_session.check_workers("local:2", (cpu,), "d")
    session = cluster_session.Session(cluster_session.parse_address("tcp://127.0.0.1:9"),
                                      None, None, (cpu,))
    session.check_kind(cpu)  # a result from a worker that joined later, of another kind:
    with pytest.raises(cluster_session.ClusterError, match="one device kind per run"):
        session.check_kind(gpu)
    assert session.key_environment() == {"backend": "cpu", "device": "cpu"}


def test_render_on_local_cluster_is_the_serial_exr(capsys, tiny):
    out = tiny["root"] / "local"
    code, _, err = _cli(capsys, "render", tiny["config"], "--cluster", "local:2", "--out", out,
                        "--quiet")
    assert code == 0, err
    assert (out / "tiny.exr").read_bytes() == tiny["exr"]
    meta = json.loads((out / "tiny.json").read_text())
    tasks = meta["cluster"]["tasks"]
    assert sum(t["pixels"] for t in tasks) == 32 * 32 and len({t["worker"] for t in tasks}) >= 1
    assert meta["cluster"]["shares_cores"] and len(meta["cluster"]["workers"]) == 2
    assert meta["timings"]["total"] == pytest.approx(sum(t["seconds"] for t in tasks))


@pytest.fixture(scope="module")
def local():
    """A LocalCluster of 2 worker processes, opened as ``--cluster local:2`` opens it."""
    with cluster_session.open_session("local:2") as session:
        yield session


# slow: fast twins are test_render_on_local_cluster_is_the_serial_exr (a cluster's render is
# the serial one's bytes) and test_an_interrupted_experiment_resumes_with_only_what_is_missing
# (a table run through the local cluster's executor)
@pytest.mark.slow
def test_ci_table_on_local_cluster_matches_the_serial_run(tmp_path, local):
    from hairjax.cluster.experiments import executor
    from hairjax.experiments.experiment import run_experiment

    runs = {name: run_experiment(TABLE2, "ci", tmp_path / name, cache_dir=tmp_path / name,
                                 execute=executor(session))
            for name, session in (("serial", None), ("cluster", local))}
    serial, clus = runs["serial"], runs["cluster"]
    md = Path(clus["files"]["md"]).read_text()
    keys = [r["key"] for r in serial["renders"]]
    assert keys == [r["key"] for r in clus["renders"]] and len(keys) == 6
    exr = {name: lambda rec, name=name: tmp_path / name / rec["exr"] for name in runs}
    for a, b in zip(serial["renders"], clus["renders"]):
        assert exr["serial"](a).read_bytes() == exr["cluster"](b).read_bytes(), a["key"]
        assert not b["cached"]
        assert b["frame_time"] and b["frame_time"]["sample_pixels"] == \
            a["frame_time"]["sample_pixels"]  # timed on the worker, on the same sample
    assert _untimed(serial["rows"]) == _untimed(clus["rows"])
    assert _untimed(serial["points"]) == _untimed(clus["points"])
    assert clus["counts"]["rendered"] == 6 and clus["counts"]["cached"] == 0
    assert f"share its {os.cpu_count()} CPU cores" in md.split("| quantity")[0]  # the header
    stored = json.loads(exr["cluster"](clus["renders"][0]).with_suffix(".json").read_text())
    assert stored["environment"]["worker"].startswith("tcp://127.0.0.1:")
    assert stored["environment"]["host"] and stored["environment"]["device"] == "cpu"
    _estimate_matches(set(keys), tmp_path / "cluster")


def _estimate_matches(keys, results):
    """The estimate plans the renders a ci table2 run made (``keys``), and prices them from
    its ``results`` folder's times."""
    from hairjax.cluster.estimate import per_sample_seconds, planned_renders

    assert set(planned_renders("ci", ("table2",))) == keys
    prices = per_sample_seconds(results)
    assert set(prices) == {("straight", "ray"), ("straight", "cone")}
    assert all(s > 0 for rates in prices.values() for s in rates.values())


def test_an_interrupted_experiment_resumes_with_only_what_is_missing(tmp_path, local,
                                                                     monkeypatch):
    from hairjax.cluster import experiments
    from hairjax.experiments.experiment import run_experiment

    cache = tmp_path / "cache"
    real_put, stored = experiments.SessionCache.put, []

    def dies_after_two(self, key, result, meta):  # the client is killed after two renders
        if len(stored) == 2:
            raise KeyboardInterrupt
        stored.append(key)
        return real_put(self, key, result, meta)

    monkeypatch.setattr(experiments.SessionCache, "put", dies_after_two)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(TABLE2, "ci", tmp_path / "out", cache_dir=cache,
                       execute=experiments.executor(local))
    monkeypatch.setattr(experiments.SessionCache, "put", real_put)
    assert len(stored) == 2 and not list(cache.glob(".*"))  # no temporary left behind
    res = run_experiment(TABLE2, "ci", tmp_path / "out", cache_dir=cache,
                         execute=experiments.executor(local))
    assert res["counts"]["cached"] == 2 and res["counts"]["rendered"] == 4
    assert {r["key"] for r in res["renders"] if r["cached"]} == set(stored)
    _estimate_matches({r["key"] for r in res["renders"]}, tmp_path / "out")


@pytest.fixture(scope="module")
def scheduler():
    """A ``dask scheduler`` and two ``dask worker`` processes (no nanny: a killed worker stays
    dead), on 127.0.0.1; (address, worker processes). Stopped at the end, whatever happens."""
    dask = shutil.which("dask")
    if dask is None:
        pytest.skip("no dask command")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")]), "HAIRJAX_DEVICES": "1"}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen(
                [dask, "worker", address, "--nthreads", "1", "--no-nanny", "--host",
                 "127.0.0.1", "--no-dashboard", "--death-timeout", "60"], env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        # both workers joined before any test opens a session: one that opens while the
        # second is still starting (a loaded machine) sees a single worker
        _session(address).close()
        yield address, procs[1:]
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def _session(address):
    return cluster_session.open_session(address, wait_s=60, min_workers=2)


def test_render_through_a_real_scheduler_and_workers(capsys, tiny, scheduler):
    address, procs = scheduler
    out = tiny["root"] / "tcp"
    code, _, err = _cli(capsys, "render", tiny["config"], "--cluster", address, "--out", out,
                        "--quiet")
    assert code == 0, err
    assert (out / "tiny.exr").read_bytes() == tiny["exr"]
    meta = json.loads((out / "tiny.json").read_text())
    pids = {t["pid"] for t in meta["cluster"]["tasks"]}
    assert pids <= {p.pid for p in procs} and meta["cluster"]["shares_cores"]  # one host


def test_a_worker_killed_mid_task_costs_only_that_task(tiny, scheduler):
    from hairjax.cluster.tiles import render_tiles
    from hairjax.renderer import driver

    address, _ = scheduler
    # another seed: the same shapes (compiled already), but a scene the workers have not
    # prepared, so that each worker's first task takes seconds (its BVH build) and the kill
    # lands in the middle of one
    cfg = load_config(tiny["config"], ["scene.seed=1"])
    with _session(address) as session:
        pid_of = {w.address: w.pid for w in session.workers}
        box = {}
        run = threading.Thread(target=lambda: box.update(
            out=render_tiles(cfg, session)), daemon=True)
        run.start()
        deadline = time.monotonic() + 60
        busy = {}
        while time.monotonic() < deadline and not busy:
            busy = {w: ks for w, ks in session.client.processing().items() if ks}
            time.sleep(0.02)
        assert busy, "no task started"
        victim, keys = next(iter(busy.items()))
        os.kill(pid_of[victim], signal.SIGKILL)
        run.join(timeout=120)
        assert not run.is_alive() and "out" in box
        story = session.client.run_on_scheduler(
            lambda dask_scheduler: [tuple(r[:3]) for r in dask_scheduler.story(*keys)])
    # the scheduler took a task back from the dead worker (it was processing, not finished)
    interrupted = {k for k, start, finish in story if start == "processing"
                   and finish in ("released", "waiting", "no-worker")}
    assert interrupted, story
    result, extra = box["out"]
    tasks = extra["cluster"]["tasks"]
    assert len(tasks) == 8 and sum(t["pixels"] for t in tasks) == 32 * 32
    by_tile = {f"tile{i}": t for i, t in enumerate(sorted(tasks, key=lambda t: t["first_pixel"]))}
    assert all(by_tile[k.split("-")[1]]["pid"] != pid_of[victim] for k in interrupted)
    serial = driver.render(cfg)  # here, on this process's one device
    for name in ("image", "alpha", "tests"):
        assert np.array_equal(getattr(result, name), getattr(serial, name)), name
