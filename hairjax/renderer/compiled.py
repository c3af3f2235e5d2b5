"""The render passes compiled ahead of time, in a small LRU cache keyed on what changes their code.

Why a bounded cache: every XLA:CPU executable keeps its own memory maps, and a cache that never
let go of them ended an experiment sweep at ``vm.max_map_count`` (LLVM "Cannot allocate
memory"). Why per-pass keys: a setting one pass never reads (the seed, the background colour,
a shading weight for the trace pass) must not recompile it.

A pass's key is (its function, the static arguments bound to it, the devices it is split
over, the shapes and dtypes of its inputs). The function and its statics come from the
``functools.partial`` that binds them (``pass_key``), so each pass keys on exactly the settings
it reads; the input signature covers the tree variant and size, the tile's sample count, the
fragment-list and shading-point capacities and the light count. Array inputs (the seed, the
background, the camera, light directions) are runtime values and never enter a key.
"""

from __future__ import annotations

import collections
import functools
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import jax

from hairjax.bvh.treelets import SERIAL_CPU

# 8 renders' worth of the three passes: enough for a rate sweep over one scene plus its
# reference to stay compiled, few enough that the executables' memory maps (about 330 per pass
# measured for the default config on XLA:CPU, freed when an executable is dropped) stay far
# below vm.max_map_count (65530 by default).
CAPACITY = 24

PASSES = ("trace", "transmittance", "shading")

# Compile a render's missing passes in worker threads (PassCache.passes) rather than one after
# another. Off by default: XLA:CPU already spreads one module's code generation over the cores,
# and on the 2-core test box (under load) threads cost more (default config, 2 host devices:
# 17-19 s CPU and 57-62 s wall vs 15-16 s CPU and 44-56 s wall sequentially).
PARALLEL_COMPILE = False


# The traversal passes compile without XLA:CPU's parallel task assigner (as the TRBVH rounds,
# ``bvh.treelets.SERIAL_CPU``): each host device already has its core, and the assigner's
# cross-thread splits of a loop step only add handoffs. Measured on straight.hair at 128x128,
# 2 host devices, 3 alternating processes each (best of 3 renders per process), medians of the
# three passes' wall / CPU seconds: ray 4x4 13.51 / 25.6 -> 12.11 / 22.6, cone 2x2 analytic
# 7.16 / 13.7 -> 7.05 / 12.3. With the shading pass serial too, its time rose (0.40 -> 0.55 s),
# so it keeps the default.
SERIAL_PASSES = ("trace", "transmittance")


def pass_key(fn):
    """A hashable identity of a pass: the function under any ``functools.partial`` layers and
    the arguments they bind (the statics). Module-level functions hash by identity, which is
    stable for the process; the bound values must be hashable (frozen configs, numbers)."""
    if isinstance(fn, functools.partial):
        kw = tuple(sorted((fn.keywords or {}).items()))
        return (pass_key(fn.func), fn.args, kw)
    return fn


def signature(tree):
    """(tree structure, shape/dtype/weak-type per leaf) of a pytree of arrays or shape structs."""
    leaves, structure = jax.tree_util.tree_flatten(tree)
    return structure, tuple(
        (tuple(a.shape), str(a.dtype), bool(getattr(a, "weak_type", False))) for a in leaves
    )


def shapes_of(tree):
    """Plain ShapeDtypeStructs (no sharding or layout pinned) of a pytree."""
    return jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), tree)


class PassCache:
    """LRU of compiled passes, at most ``capacity`` executables, with counters.

    ``stats()``: per pass the hits, misses (each miss is one compile) and seconds spent
    lowering and compiling; ``evictions`` and ``size`` overall.
    """

    def __init__(self, capacity: int = CAPACITY):
        if capacity < len(PASSES):
            raise ValueError(f"capacity must hold one render's {len(PASSES)} passes")
        self.capacity = capacity
        self._entries: collections.OrderedDict = collections.OrderedDict()
        self._lock = threading.Lock()
        self.clear_stats()

    def clear_stats(self):
        self._stats = {p: {"hits": 0, "misses": 0, "lower_s": 0.0, "compile_s": 0.0}
                       for p in PASSES}
        self._evictions = 0

    def clear(self):
        """Drop every executable (counters are kept)."""
        with self._lock:
            self._entries.clear()

    def __len__(self):
        return len(self._entries)

    def stats(self) -> dict:
        with self._lock:
            out = {p: dict(s) for p, s in self._stats.items()}
            out.update(evictions=self._evictions, size=len(self._entries),
                       capacity=self.capacity)
        return out

    def _get(self, name, key):
        with self._lock:
            hit = self._entries.get(key)
            if hit is not None:
                self._entries.move_to_end(key)
                self._stats[name]["hits"] += 1
            return hit

    def _put(self, name, key, compiled):
        with self._lock:
            self._entries[key] = compiled
            self._entries.move_to_end(key)
            self._stats[name]["misses"] += 1
            while len(self._entries) > self.capacity:
                self._entries.popitem(last=False)
                self._evictions += 1

    def passes(self, fns, keys, devices, args, scene, source, background, *, parallel=None):
        """{"trace", "transmittance", "shading"} compiled for these inputs.

        ``fns``: the three pass functions as they run (possibly spread over ``devices``);
        ``keys``: their ``pass_key`` (of the unspread partials); ``source``: the transmittance
        pass's light-transmittance source (``hairjax.shadows``). Each pass is looked up on its
        own. The missing ones are lowered in order on this thread (each one's input shapes
        are the previous one's outputs; tracing needs the GIL) and compiled; with ``parallel``
        (default ``PARALLEL_COMPILE``) each is handed to a worker thread as soon as it is
        lowered (XLA compiles outside the GIL, so compiles overlap the next lowering).
        """
        trace, transmit, shade = fns
        dev = tuple(devices)
        if parallel is None:
            parallel = PARALLEL_COMPILE
        out, todo = {}, {}
        pool = ThreadPoolExecutor(len(PASSES)) if parallel else None

        cpu = all(getattr(d, "platform", jax.default_backend()) == "cpu" for d in dev)

        def timed_compile(lowered, name):
            t0 = time.perf_counter()
            opts = SERIAL_CPU if cpu and name in SERIAL_PASSES else None
            return lowered.compile(compiler_options=opts), time.perf_counter() - t0

        def step(name, fn, fkey, inputs):
            key = (name, fkey, dev, signature(inputs))
            hit = self._get(name, key)
            if hit is not None:
                out[name] = hit
                return hit.out_info
            t0 = time.perf_counter()
            lowered = jax.jit(fn).lower(*inputs)
            self._stats[name]["lower_s"] += time.perf_counter() - t0
            todo[name] = key, (pool.submit(timed_compile, lowered, name) if pool else
                               timed_compile(lowered, name))
            return lowered.out_info

        try:
            frags = shapes_of(step("trace", trace, keys[0], args))
            trans = shapes_of(step("transmittance", transmit, keys[1],
                                   (source, scene.prims, scene.lights, frags)))
            step("shading", shade, keys[2],
                 (scene.prims, scene.lights, frags, trans[0], background))
            for name, (key, job) in todo.items():
                compiled, seconds = job.result() if pool else job
                self._stats[name]["compile_s"] += seconds
                self._put(name, key, compiled)
                out[name] = compiled
        finally:
            if pool:
                pool.shutdown(wait=True, cancel_futures=True)
        return out


CACHE = PassCache()


def compile_stats() -> dict:
    """The process-wide pass cache's counters (``PassCache.stats``)."""
    return CACHE.stats()
