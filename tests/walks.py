"""Traversal kernels run under jits that the traversal tests share.

A test that builds a kernel and jits ``lambda: run_pool(kernel, ...)`` bakes the kernel's arrays
(tree, primitives, rays) into the program as constants: every such run is a new program, and
each costs seconds to compile. Here the arrays are the jitted function's arguments and the jit
is cached on the kernel's static settings, so every run of one kernel maker with the same
settings on arrays of the same shapes (the same tree, or a tree of the same segment count)
reuses one compiled program, in one test file or across several.
"""

import functools
import inspect

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.traverse.pool import run_plain, run_pool

LANES, REFILL_EVERY = 32, 3  # the pool settings every shared run uses


@functools.cache
def _program(make, static, runner):
    """The jitted ``(num_items, args, traced kwargs) -> results`` of kernels ``make(*args,
    **traced, **static)`` run by ``runner`` = (capacity, plain, idle)."""
    capacity, plain, idle = runner

    def go(num, args, traced):
        kern = make(*args, **traced, **dict(static))
        if plain:
            return run_plain(kern, num, capacity, idle=idle)
        return run_pool(kern, num, capacity, lanes=LANES, refill_every=REFILL_EVERY,
                        idle=idle)[0]

    return jax.jit(go)


def run(make, *args, capacity, num=None, plain=False, idle=False, traced=None, **static):
    """Results (numpy) of the kernel ``make(*args, **traced, **static)`` for items
    ``0 .. num-1`` (all ``capacity`` by default) on the lane pool, or on the plain loop with
    ``plain``; ``idle`` as in ``run_pool``.

    ``args`` (trees, ``Prims``, rays) and the values in ``traced`` (numbers such as a shadow
    threshold) are traced; ``static`` (``k=``, ``cutoff=`` ...) selects the compiled program.
    """
    args = tuple(jnp.asarray(a) if isinstance(a, np.ndarray) else a for a in args)
    traced = {k: jnp.asarray(v) for k, v in (traced or {}).items()}
    num = jnp.int32(capacity if num is None else num)
    # The maker's defaults made explicit: a setting passed at its default value or left out
    # selects the same program.
    defaults = {p.name: p.default for p in inspect.signature(make).parameters.values()
                if p.kind is p.KEYWORD_ONLY and p.name not in traced}
    static = {**defaults, **static}
    program = _program(make, tuple(sorted(static.items())), (capacity, plain, idle))
    return jax.tree_util.tree_map(np.asarray, program(num, args, traced))


FLUSHES = []  # one entry per pool-wide hit-buffer flush of a kernel made by ``counted(make)``


@functools.cache
def counted(make):
    """``make`` whose buffered kernels report each flush they run (a host callback in the taken
    branch) into ``FLUSHES``: one maker, so the programs its kernels compile to are shared."""

    @functools.wraps(make)
    def counted_make(*args, **kw):
        kern = make(*args, **kw)
        if kern.flush is None:
            return kern
        flush = kern.flush

        def flush_counted(lane):
            jax.debug.callback(lambda: FLUSHES.append(1))
            return flush(lane)

        return kern._replace(flush=flush_counted)

    return counted_make
