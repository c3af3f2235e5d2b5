"""Run a per-slot function only on the slots a mask selects: gathered in chunks, scattered back.

The passes hold fixed-size slot arrays (K fragments per sample, Q points per fragment), and most
slots are empty: 6% of the shading points and 12% of the cone fragments are real on the default
job's cone 2x2. Under vmap a per-slot function runs on every slot. ``map_where`` runs it on the
real ones only, CHUNK at a time.

Each chunk is the same computation on the same shape, so a slot's result does not depend on
where it falls: renders stay bit-identical across tile sizes and device counts
(tests/test_render.py). The index list always holds one chunk more than the slots need, so that
a chunk's slice of it stays dynamic: a list exactly one chunk long (small tiles) lets XLA fold
the slice away and fuse the function differently, and one tile size would give results 1 ulp
apart from another. Against running the function on every slot in place, results may round
differently by an ulp or two (XLA's fusion, not the maths).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

CHUNK = 4096  # a multiple of 64


def map_where(mask, fn, init):
    """``init`` (a pytree of [N, ...] arrays) with ``fn(i)`` written at the slots ``i`` where
    ``mask`` [N] is True. ``fn`` maps an index array [M] to a pytree of [M, ...] arrays shaped
    like ``init``'s rows; it sees only selected indices, or N - 1 for a chunk's fill, whose
    result is dropped."""
    num = mask.shape[0]
    padded = (-(-num // CHUNK) + 1) * CHUNK
    (idx,) = jnp.nonzero(mask, size=padded, fill_value=num)  # the selected first, then num

    def chunk(c, out):
        at = jax.lax.dynamic_slice(idx, (c * CHUNK,), (CHUNK,))
        got = fn(jnp.minimum(at, num - 1))
        return jax.tree_util.tree_map(lambda o, g: o.at[at].set(g, mode="drop"), out, got)

    chunks = (jnp.sum(mask.astype(jnp.int32)) + CHUNK - 1) // CHUNK
    return jax.lax.fori_loop(0, chunks, chunk, init)
