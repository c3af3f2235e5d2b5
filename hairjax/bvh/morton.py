"""Morton codes of primitive centroids, and their sort.

Two code widths: 30 bits (10 per axis) in one uint32, and 63 bits (21 per axis) carried as two
uint32 words (high 31 bits, low 32 bits), so that no 64-bit integers (jax x64) are needed. The
63-bit code separates centroids 2048x finer per axis, which matters for hair: 150K-3.4M segments
packed in a head-sized box collide often in 10 bits per axis.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax


def _spread10(v):
    """Insert two zero bits above each of the low 10 bits of ``v`` (uint32)."""
    v = v & jnp.uint32(0x3FF)
    v = (v | (v << 16)) & jnp.uint32(0x030000FF)
    v = (v | (v << 8)) & jnp.uint32(0x0300F00F)
    v = (v | (v << 4)) & jnp.uint32(0x030C30C3)
    v = (v | (v << 2)) & jnp.uint32(0x09249249)
    return v


def _quantize(centroids, bits):
    """[E, 3] float32 -> [E, 3] uint32 grid coordinates in [0, 2^bits).

    Normalising by the centroids' own bounds (not the scene's) spends every bit on where
    primitives are; a zero extent (all centroids on a plane or a point) maps that axis to 0.
    """
    lo = jnp.min(centroids, axis=0)
    hi = jnp.max(centroids, axis=0)
    extent = hi - lo
    scale = jnp.where(extent > 0, 1.0 / jnp.where(extent > 0, extent, 1.0), 0.0)
    u = (centroids - lo[None, :]) * scale[None, :]  # [E, 3] in [0, 1]
    cells = float(1 << bits)
    q = jnp.clip(jnp.floor(u * cells), 0.0, cells - 1.0)
    return q.astype(jnp.uint32)


def morton30(centroids):
    """[E, 3] float32 -> [E] uint32 30-bit Morton codes (x in the highest bit of each triple)."""
    q = _quantize(centroids, 10)
    return (_spread10(q[:, 0]) << 2) | (_spread10(q[:, 1]) << 1) | _spread10(q[:, 2])


def _interleave21(q):
    """[E, 3] uint32 21-bit coordinates -> (hi [E], lo [E]) uint32 of the 63-bit code.

    Bit 3k+2 of the code is bit k of x, 3k+1 of y, 3k of z. Written as a loop over the 21 bit
    positions (a static, short, independent chain: each step only ORs one bit in).
    """
    hi = jnp.zeros(q.shape[0], jnp.uint32)
    lo = jnp.zeros(q.shape[0], jnp.uint32)
    for k in range(21):
        for axis, shift in ((0, 2), (1, 1), (2, 0)):
            bit = (q[:, axis] >> k) & jnp.uint32(1)
            pos = 3 * k + shift
            if pos < 32:
                lo = lo | (bit << pos)
            else:
                hi = hi | (bit << (pos - 32))
    return hi, lo


def morton63(centroids):
    """[E, 3] float32 -> (hi [E], lo [E]) uint32: a 63-bit Morton code as two words."""
    return _interleave21(_quantize(centroids, 21))


def sort_codes(keys):
    """Sort primitives by Morton code, ties broken by primitive index (a total, stable order).

    ``keys`` is a tuple of uint32 arrays, most significant first. Returns (sorted keys tuple,
    perm [E] int32) with ``perm[k]`` the primitive at sorted position k.
    """
    n = keys[0].shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    out = lax.sort((*keys, idx), num_keys=len(keys) + 1)
    return tuple(out[:-1]), out[-1]
