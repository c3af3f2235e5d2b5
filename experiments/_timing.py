"""Round-robin timing shared by the A/B benchmarks (this machine is noisy: interleave the runs)."""

from __future__ import annotations

import statistics
import time

import jax


def round_robin(exes: dict, call: tuple, repeat: int) -> dict:
    """{key: (median wall s, median process CPU s)} of each compiled ``exes[key](*call)``,
    the keys run in turn ``repeat`` times (CPU time is the steadier figure on a shared host)."""
    wall = {key: [] for key in exes}
    cpu = {key: [] for key in exes}
    for _ in range(repeat):
        for key, exe in exes.items():
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(exe(*call))
            wall[key].append(time.perf_counter() - t0)
            cpu[key].append(time.process_time() - c0)
    return {key: (statistics.median(wall[key]), statistics.median(cpu[key])) for key in exes}
