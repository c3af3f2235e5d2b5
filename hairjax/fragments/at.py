"""Adaptive transparency (Salvi, Montgomery and Lefohn 2011) for one sample, K nodes, float32.

The visibility function along a sample is a step function: ``V(x) = 1`` in front of the first
fragment, and after fragment ``j`` (depth ``z_j``, transmittance ``tau_j``) it is multiplied by
``tau_j``. AT stores at most K steps as nodes ``(depth[i], trans[i])``, ``trans[i]`` being the
visibility just *behind* node ``i``:

* ``depth [K]`` ascending; unused slots hold ``+inf``;
* ``trans [K]``; unused slots hold the last used slot's value (1 when empty), so ``trans[-1]``
  is always the total transmittance;
* ``count`` int32, the number of used slots.

Inserting a fragment makes K+1 candidate nodes; when all are used one is removed, the one whose
removal changes the area under V least (``n = K+1`` nodes, ``T_{-1} = 1``):

* node ``i < n-1`` is deleted (its step merges into node ``i-1``, whose value now extends to
  ``z_{i+1}``): cost ``(T_{i-1} - T_i) (z_{i+1} - z_i)``. The nodes behind keep their absolute
  values, so the total transmittance is unchanged;
* the last node is not deleted (that would lose its attenuation from the total, and the
  background would be added too bright): its step *moves forward* onto node ``n-2``, i.e. node
  ``n-2`` keeps its depth and takes ``T_{n-1}``; cost ``(T_{n-2} - T_{n-1}) (z_{n-1} - z_{n-2})``.

So the final transmittance always equals the product of all taus (up to float32 rounding of the
products), however many fragments were compressed. The L1 distance between the stored curve and
the exact one grows by exactly the chosen cost per removal and never grows on an insertion
(behind ``z`` both curves are scaled by ``tau <= 1``); the chosen cost is the minimum of n costs
whose sum is at most ``(1 - T_{n-1}) * depth span``, so the error after ``N > K`` fragments is
at most ``(N - K) * span / (K + 1)`` (tests/test_at.py asserts this bound).

Ties: a node is "in front of" z only when its depth is strictly less than z, and a new fragment
goes behind existing nodes of equal depth, so equal depths never occlude each other, in any
insertion order. Zero-width steps cost 0 to remove and are the first to go.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

DEFAULT_NODES = 8


class ATState(NamedTuple):
    depth: jnp.ndarray  # [K] float32, ascending, +inf when unused
    trans: jnp.ndarray  # [K] float32, visibility behind each node
    count: jnp.ndarray  # int32 scalar


def at_init(k: int = DEFAULT_NODES) -> ATState:
    """An empty structure of ``k`` (static) nodes: V = 1 everywhere."""
    if k < 1:
        raise ValueError(f"adaptive transparency needs at least one node, got {k}")
    return ATState(jnp.full((k,), jnp.inf, jnp.float32), jnp.ones((k,), jnp.float32),
                   jnp.zeros((), jnp.int32))


def _shift_down(x, fill):
    """``x[j-1]`` at slot j (``fill`` at slot 0), length len(x) + 1."""
    return jnp.concatenate([jnp.full((1,), fill, x.dtype), x])


def at_insert(state: ATState, z, tau) -> ATState:
    """Add a fragment at depth ``z`` with transmittance ``tau`` in [0, 1]; compress to K nodes.

    Elementwise work on K+1 entries plus one argmin: cheap enough to run at every hit inside a
    traversal loop. ``tau`` is clamped to [0, 1]; a NaN depth or tau leaves the state unchanged.
    """
    depth, trans, count = state
    k = depth.shape[0]
    z = jnp.asarray(z, jnp.float32)
    tau_in = jnp.asarray(tau, jnp.float32)
    tau = jnp.clip(tau_in, 0.0, 1.0)
    idx = jnp.arange(k, dtype=jnp.int32)
    used = idx < count
    pos = jnp.sum((used & (depth <= z)).astype(jnp.int32))  # slot of the new node
    t_front = jnp.where(pos > 0, jnp.sum(jnp.where(idx == pos - 1, trans, 0.0)), 1.0)

    # The K+1 candidate nodes: old nodes in front of pos, the new one, old nodes behind it.
    j = jnp.arange(k + 1, dtype=jnp.int32)
    same_d = jnp.concatenate([depth, jnp.full((1,), jnp.inf, jnp.float32)])
    same_t = jnp.concatenate([trans, trans[k - 1:]])
    ext_d = jnp.where(j < pos, same_d, jnp.where(j == pos, z, _shift_down(depth, jnp.inf)))
    ext_t = jnp.where(j < pos, same_t,
                      jnp.where(j == pos, t_front, _shift_down(trans, 1.0)) * tau)

    # Removal costs (module docstring); only looked at when all K+1 nodes are used.
    t_prev = _shift_down(ext_t[:k], 1.0)  # T_{i-1}, with T_{-1} = 1
    dt = t_prev - ext_t  # >= 0: trans is non-increasing (products by taus <= 1 round down)
    d_next = jnp.concatenate([ext_d[1:], ext_d[k - 1:k]])  # z_{i+1}; the last node: z_{n-2}
    span = jnp.where(j < k, d_next - ext_d, ext_d - d_next)
    span = jnp.where(span > 0, span, 0.0)  # ties (and NaN from inf - inf) cost nothing
    cost = jnp.where(dt > 0, dt * span, 0.0)  # never 0 * inf
    full = count >= k
    r = jnp.where(full, jnp.argmin(cost).astype(jnp.int32), k)
    r_t = jnp.where(r == k, jnp.where(full, k - 1, k), r)  # last node: keep T_n at slot n-2

    out_d = jnp.where(idx < r, ext_d[:k], ext_d[1:])
    out_t = jnp.where(idx < r_t, ext_t[:k], ext_t[1:])
    ok = ~(jnp.isnan(z) | jnp.isnan(tau_in))
    return ATState(jnp.where(ok, out_d, depth), jnp.where(ok, out_t, trans),
                   jnp.where(ok, jnp.minimum(count + 1, k), count).astype(jnp.int32))


def at_visibility(state: ATState, z):
    """Transmittance of the last node strictly in front of ``z`` (1 when there is none)."""
    depth, trans, _ = state
    m = jnp.sum((depth < jnp.asarray(z, jnp.float32)).astype(jnp.int32))
    idx = jnp.arange(depth.shape[0], dtype=jnp.int32)
    return jnp.where(m > 0, jnp.sum(jnp.where(idx == m - 1, trans, 0.0)), jnp.float32(1.0))


def at_total(state: ATState):
    """The transmittance behind every fragment (what multiplies the background)."""
    return state.trans[-1]
