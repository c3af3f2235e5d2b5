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
