import os

# Tests run on the CPU backend, whatever the machine has.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax

from hairjax.runtime import enable_compilation_cache

# Cheap shape-bug insurance for array passes (as diffrax's test suite does).
jax.config.update("jax_numpy_rank_promotion", "raise")

# The CLI's persistent XLA cache (``runtime.xla_cache_dir``; HAIRJAX_XLA_CACHE=off: none), for
# every test process: pytest-xdist's workers share what either compiles, and a second run of the
# suite compiles little. Tests that check the cache itself set their own folder.
if not jax.config.jax_compilation_cache_dir:
    enable_compilation_cache()


# The heaviest files first, in the order of their time from an empty cache (``--durations``):
# pytest-xdist's ``loadfile`` hands files to whichever process is free in collection order, so
# a heavy file collected last would run alone at the end while the other core idles. Longest
# first keeps both busy to the end.
HEAVY_FIRST = ("test_experiments.py", "test_grad.py", "test_avsm.py", "test_cone.py",
               "test_light_grid.py", "test_extremes_oracle.py", "test_traverse.py",
               "test_opaque_cut.py", "test_cluster.py", "test_cone_mask.py",
               "test_hit_buffer.py", "test_render.py", "test_extremes_render.py",
               "test_volume_shadows.py", "test_compile_cache.py", "test_shadow_skip.py",
               "test_bvh.py", "test_obb_storage.py", "test_grad_fit.py", "test_grad_coverage.py",
               "test_extremes_overflow.py", "test_grad_bias.py", "test_camera.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    order = {id(item): i for i, item in enumerate(items)}
    items.sort(key=lambda it: (rank.get(it.path.name, len(rank)), order[id(it)]))
