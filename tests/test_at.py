"""hairjax.fragments.at (adaptive transparency) against exact float64 step curves.

Each case inserts N fragments into one K-node structure inside a ``lax.fori_loop`` (as the
traversal does), vmapped over a batch and jitted; the oracle is the exact visibility
V(x) = prod of tau_j over fragments with z_j < x.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hairjax.fragments.at import ATState, at_init, at_insert, at_total, at_visibility

B = 64  # cases per batch


@functools.partial(jax.jit, static_argnums=0)
def _run_jit(k, zs, taus):
    def one(z, tau):
        return jax.lax.fori_loop(0, z.shape[0], lambda i, s: at_insert(s, z[i], tau[i]),
                                 at_init(k))

    return jax.vmap(one)(zs, taus)


def _run(k, zs, taus):
    """Insert zs[b, :], taus[b, :] in order into batch element b; returns the stacked states."""
    return _run_jit(k, jnp.asarray(zs, jnp.float32), jnp.asarray(taus, jnp.float32))


_vis = jax.jit(jax.vmap(jax.vmap(at_visibility, in_axes=(None, 0)), in_axes=(0, 0)))
_total = jax.jit(jax.vmap(at_total))
_insert1 = jax.jit(at_insert)  # one structure, unbatched
_vis1 = jax.jit(at_visibility)


def _exact_vis(z, tau, q):
    """float64 V at the query depths q [B, Q] for fragments z, tau [B, N]."""
    front = z[:, None, :] < q[:, :, None]
    return np.prod(np.where(front, tau[:, None, :], 1.0), axis=-1)


def _cases(rng, n, ties=False, special=True):
    z = rng.uniform(1.0, 10.0, (B, n))
    if ties and n >= 4:  # a few exactly repeated depths, and +-0
        z[:, 1::3] = z[:, 0:1]
        z[:, 2] = 0.0
        z[:, 3] = -0.0
    tau = rng.uniform(0.2, 1.0, (B, n))
    if special:  # exact 0 and 1 transmittances
        tau[:, ::4] = rng.choice([0.0, 1.0], (B, len(range(0, n, 4))))
    return z.astype(np.float32).astype(np.float64), tau.astype(np.float32).astype(np.float64)


def _queries(z):
    mids = np.sort(z, axis=1)
    between = 0.5 * (mids[:, 1:] + mids[:, :-1])
    return np.concatenate([z, between, mids[:, :1] - 1.0, mids[:, -1:] + 1.0,
                           np.zeros((z.shape[0], 1))], axis=1)


@pytest.mark.parametrize("ties", [False, True])
@pytest.mark.parametrize("n", [1, 5, 8])
def test_exact_up_to_k_any_order(n, ties):
    rng = np.random.default_rng(n + 10 * ties)
    z, tau = _cases(rng, n, ties)
    q = _queries(z)
    want = _exact_vis(z, tau, q)
    for _ in range(4):  # random insertion orders
        perm = np.argsort(rng.random((B, n)), axis=1)
        zp, tp = np.take_along_axis(z, perm, 1), np.take_along_axis(tau, perm, 1)
        st = _run(8, zp, tp)
        assert np.all(np.asarray(st.count) == n)
        got = np.asarray(_vis(st, jnp.asarray(q, jnp.float32)))
        np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-7)
        np.testing.assert_allclose(np.asarray(_total(st)), np.prod(tau, axis=1), rtol=2e-6,
                                   atol=1e-7)


def _area_error(st, z, tau):
    """L1 distance between the stored and the exact visibility curves (float64)."""
    d, t, c = (np.asarray(a, np.float64) for a in st)
    errs = []
    for b in range(z.shape[0]):
        n = int(c[b])
        xs = np.unique(np.concatenate([z[b], d[b, :n]]))
        exact = _exact_vis(z[b:b + 1], tau[b:b + 1], xs[None, 1:])[0]  # on (x_i, x_i+1]
        m = np.searchsorted(d[b, :n], xs[1:], side="left")  # nodes strictly in front
        approx = np.where(m > 0, t[b, np.maximum(m - 1, 0)], 1.0)
        errs.append(np.sum(np.abs(approx - exact) * np.diff(xs)))
    return np.array(errs)


@pytest.mark.parametrize("k", [1, 2, 8])
@pytest.mark.parametrize("n", [9, 40])
def test_compressed(k, n):
    rng = np.random.default_rng(100 * k + n)
    z, tau = _cases(rng, n, ties=(n == 9), special=(n == 9))
    st = _run(k, z, tau)
    d = np.asarray(st.depth)
    assert np.all(np.asarray(st.count) == min(n, k))
    assert np.all(np.diff(d, axis=1) >= 0)
    # total transmittance exact: the compression never drops attenuation
    np.testing.assert_allclose(np.asarray(_total(st)), np.prod(tau, axis=1),
                               rtol=4 * n * 2.0**-24, atol=1e-30)
    q = np.sort(np.concatenate([_queries(z), rng.uniform(0.0, 11.0, (B, 50))], axis=1), axis=1)
    v = np.asarray(_vis(st, jnp.asarray(q, jnp.float32)))
    assert np.all((v >= 0) & (v <= 1)) and not np.any(np.isnan(v))
    assert np.all(np.diff(v, axis=1) <= 0)  # monotone non-increasing in depth
    # Bound from the module docstring: L1 error <= (N - K) * span / (K + 1), plus rounding.
    span = z.max(axis=1) - z.min(axis=1)
    err = _area_error(st, z, tau)
    bound = (n - k) * span / (k + 1)
    assert np.all(err <= bound * (1 + 1e-5) + 1e-5), (err / bound).max()


def test_removal_prefers_zero_cost():
    # tau = 1 fragments and repeated depths change nothing: compressing them is exact
    rng = np.random.default_rng(3)
    z, tau = _cases(rng, 8)
    z2 = np.concatenate([z, rng.uniform(1.0, 10.0, (B, 6))], axis=1)
    tau2 = np.concatenate([tau, np.ones((B, 6))], axis=1)
    perm = np.argsort(rng.random(z2.shape), axis=1)
    z2, tau2 = np.take_along_axis(z2, perm, 1), np.take_along_axis(tau2, perm, 1)
    st = _run(8, z2, tau2)
    q = _queries(z)
    np.testing.assert_allclose(np.asarray(_vis(st, jnp.asarray(q, jnp.float32))),
                               _exact_vis(z, tau, q), rtol=2e-6, atol=1e-7)


def test_degenerate_inputs():
    st = at_init(4)
    assert float(at_total(st)) == 1.0 and float(_vis1(st, 5.0)) == 1.0
    for z, tau in [(0.0, 0.0), (-0.0, 1.0), (0.0, 0.5), (jnp.inf, 0.5), (-jnp.inf, 0.5),
                   (2.0, 0.0), (2.0, 0.0), (jnp.nan, 0.5), (3.0, jnp.nan), (1e30, 0.3)]:
        st = _insert1(st, z, tau)
        assert all(not np.any(np.isnan(np.asarray(a))) for a in st)
    assert int(st.count) == 4
    assert float(at_total(st)) == 0.0
    for q in (-np.inf, -1.0, 0.0, 1.0, 2.0, 3.0, np.inf, np.nan):
        v = float(_vis1(st, q))
        assert 0.0 <= v <= 1.0


def test_state_layout():
    st = _insert1(_insert1(at_init(3), 2.0, 0.5), 1.0, 0.5)
    assert isinstance(st, ATState)
    np.testing.assert_array_equal(np.asarray(st.depth), [1.0, 2.0, np.inf])
    np.testing.assert_array_equal(np.asarray(st.trans), [0.5, 0.25, 0.25])
    assert st.depth.dtype == jnp.float32 and st.count.dtype == jnp.int32
    # A 4th node: costs 0.5, 0.25, (0.25 - 0.225) * 7, (0.225 - 0.1125) * 7: node 2 is deleted.
    a = _insert1(_insert1(st, 3.0, 0.9), 10.0, 0.5)
    np.testing.assert_allclose(np.asarray(a.depth), [1.0, 2.0, 10.0])
    np.testing.assert_allclose(np.asarray(a.trans), [0.5, 0.25, 0.1125], rtol=1e-6)
    # costs 0.5, 0.25, 0.125 * 0.01, 0.0125 * 0.01: the last step moves onto node 2's depth
    b = _insert1(_insert1(st, 3.0, 0.5), 3.01, 0.9)
    np.testing.assert_allclose(np.asarray(b.depth), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.asarray(b.trans), [0.5, 0.25, 0.1125], rtol=1e-6)
    assert int(b.count) == 3
