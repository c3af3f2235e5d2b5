"""Process set-up before a render: XLA's persistent compilation cache and the CPU device count.

Both are process-wide jax settings, so the command line (and the benchmarks) call them once at
start-up; library code never does. ``one_device_per_core`` must run before jax is imported.
"""

from __future__ import annotations

import os
import sys

from hairjax.errors import ConfigError
from hairjax.paths import cache_dir

__all__ = ["CACHE_LIMIT_MB", "cache_limit_bytes", "enable_compilation_cache",
           "one_device_per_core", "xla_cache_dir"]

CACHE_LIMIT_MB = 1024
OFF = ("off", "0", "no", "")


def xla_cache_dir() -> str | None:
    """The persistent XLA cache's folder: ``$HAIRJAX_XLA_CACHE`` (off, 0, no or empty: none),
    else ``$XDG_CACHE_HOME/hairjax/xla-lru`` or ``~/.cache/hairjax/xla-lru``.

    "xla-lru": jax's size-bounded cache keeps an access-time file beside each entry and fails (a
    warning per compile) on a folder written without them, so it gets a folder of its own."""
    where = os.environ.get("HAIRJAX_XLA_CACHE")
    if where is not None:
        return None if where.lower() in OFF else where
    return str(cache_dir("xla-lru"))


def enable_compilation_cache() -> None:
    """Keep XLA executables between runs (``xla_cache_dir``): most of a first small render is
    compilation, the same on every run."""
    where = xla_cache_dir()
    if where is None:
        return
    limit = cache_limit_bytes()  # a bad value fails before anything is configured
    import jax

    jax.config.update("jax_compilation_cache_dir", where)
    # Keep every executable, however quick to compile: the BVH build and scene set-up run ~45
    # small ones (eager ops on the scene's shapes), each under 0.5 s, which a warm run would
    # otherwise compile again (default config, warm: prepare 1.5 s CPU instead of 3.1 s; its
    # cache entries take 1.1 MB instead of 0.85 MB).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    # Bounded, least recently used entries evicted first: a cache that keeps every executable
    # grows with every config and jax version tried.
    jax.config.update("jax_compilation_cache_max_size", limit)


def cache_limit_bytes() -> int:
    """The persistent cache's size limit: HAIRJAX_XLA_CACHE_MB (MiB, -1 = no limit), default
    ``CACHE_LIMIT_MB``; ConfigError naming the variable for anything but an integer >= -1."""
    raw = os.environ.get("HAIRJAX_XLA_CACHE_MB", str(CACHE_LIMIT_MB))
    try:
        mb = int(raw)
    except ValueError:
        mb = -2
    if mb < -1:
        raise ConfigError(f"HAIRJAX_XLA_CACHE_MB = {raw!r}: must be an integer number of MiB "
                          "(-1 = no limit)")
    return -1 if mb == -1 else mb << 20


def one_device_per_core() -> None:
    """Ask XLA for one host device per CPU core before jax starts (the renderer splits each
    tile over the devices; one XLA:CPU computation of its kind runs on one core). A user's own
    XLA_FLAGS device count, or HAIRJAX_DEVICES, wins; it has no effect once jax is running."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags or "jax" in sys.modules:
        return
    count = os.environ.get("HAIRJAX_DEVICES") or str(os.cpu_count() or 1)
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()
