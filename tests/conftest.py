import os

# Tests run on the CPU backend, whatever the machine has.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax

# Cheap shape-bug insurance for array passes (as diffrax's test suite does).
jax.config.update("jax_numpy_rank_promotion", "raise")

