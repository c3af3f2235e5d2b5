"""The closest-k kernels' hit buffer (``hit_buffer = B``) against the unbuffered kernel (B = 0).

The buffer only changes when hits enter AT (and, for the paper cut-off, the k-list): in found
order, in pool-wide flushes and once per ray at the end, instead of in the step that found them.
So fragment lists, AT states and counters must be bit-identical to B = 0. The scene is a stack
of hair curtains, so a ray crosses ~20 hairs: lists and AT overflow, and with small B the
buffers fill and are flushed many times during the walk (counted here, not assumed).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from curtains import curtain_rays, curtain_segments
from walks import FLUSHES, counted, run

from hairjax.bvh import build, hybrid, layout
from hairjax.traverse.closest import closest_kernel
from hairjax.traverse.cone import cone_kernel
from hairjax.traverse.prims import Prims

LAYERS, STRANDS, SEGS, R, K = 24, 12, 4, 96, 4


@functools.cache
def scene():
    """Curtains of x-aligned strands at y = 0..1, rays and cones from y = -3 through them."""
    rng = np.random.default_rng(3)
    p0, p1, r = curtain_segments(rng, LAYERS, STRANDS, SEGS)
    tau = rng.uniform(0.2, 0.95, p0.shape[0])
    p0, p1, r, tau = (a.astype(np.float32) for a in (p0, p1, r, tau))
    lo = np.minimum(p0, p1) - r[:, None]
    hi = np.maximum(p0, p1) + r[:, None]
    bvh = build.build(lo, hi, 0.5 * (p0 + p1))
    tree = layout.thread(bvh, hybrid.hybrid_leaves(bvh.perm, p0, p1, r))
    prims = Prims(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(r), jnp.asarray(tau), None)
    o, d = curtain_rays(rng, R)
    tan = rng.uniform(0.001, 0.01, R)
    return tree, prims, (jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32),
                         jnp.asarray(tan, jnp.float32))


@functools.cache
def walk(kind, cutoff, buf, plain=False):
    """(results as numpy, number of hit-buffer flushes) of one kernel run. The reference ray
    walk (B = 0) also leaves out the opaque cut: this hair has no opaque segment (tau >= 0.2),
    so the cut's lookup finds nothing, and both ray walks are test_opaque_cut's (shared)."""
    tree, prims, (o, d, tan) = scene()
    before = len(FLUSHES)
    if kind == "ray":
        res = run(counted(closest_kernel), tree, prims, o, d, capacity=R, plain=plain, k=K,
                  at_nodes=K, cutoff=cutoff, hit_buffer=buf, opaque_cut=buf > 0)
    else:
        res = run(counted(cone_kernel), tree, prims, o, d, tan, capacity=R, plain=plain, k=K,
                  at_nodes=K, cutoff=cutoff, coverage="rays5", q=2, hit_buffer=buf)
    return res, len(FLUSHES) - before


# The plain loop is slow: the pool is the renderer's scheduler and flushes the same buffer.
# The cone walk with the exact rule is slow: both kernels buffer in one sink
# (sinks.k_closest), covered by [ray-exact-B3-pool] (the exact rule) and [cone-paper-B3-pool]
# (the cone query and its coverage payload).
@pytest.mark.parametrize(("buf", "plain"), [(3, False), pytest.param(3, True, marks=pytest.mark.slow)],
                         ids=["B3-pool", "B3-plain"])
@pytest.mark.parametrize(("kind", "cutoff"), [
    ("ray", "paper"), ("ray", "exact"), ("cone", "paper"),
    pytest.param("cone", "exact", marks=pytest.mark.slow)], ids=lambda v: v)
def test_buffered_walk_is_bit_identical_to_the_unbuffered_one(kind, cutoff, buf, plain):
    want, _ = walk(kind, cutoff, 0)
    got, flushes = walk(kind, cutoff, buf, plain)
    assert type(got) is type(want)
    for key, g, w in zip(want._fields, got, want):
        jax.tree_util.tree_map(functools.partial(np.testing.assert_array_equal, err_msg=key), g, w)
    # The scene does what it is for: many hits per ray, full lists, compressed AT ...
    assert (want.overflow > 0).mean() > 0.25
    assert (np.asarray(want.at.count) == K).mean() > 0.5
    if cutoff == "exact":
        assert (want.culled_full > 0).any()
    # ... and buffers that fill during the walk, not only the end-of-walk flush. (The other
    # test files run the default buffer, HIT_BUFFER, against the float64 oracle.)
    assert flushes > 0


def test_hit_buffer_must_not_be_negative():
    tree, prims, (o, d, tan) = scene()
    with pytest.raises(ValueError, match="hit_buffer"):
        closest_kernel(tree, prims, o, d, hit_buffer=-1)
    with pytest.raises(ValueError, match="hit_buffer"):
        cone_kernel(tree, prims, o, d, tan, hit_buffer=-1)


@pytest.mark.parametrize("spread", ["few", "many"])
def test_final_drain_of_all_items_equals_each_items_drain(spread):
    # ``drain_all`` inserts slot j only into the items holding a j-th entry (gathered when at
    # most C / 8 do, else all under the mask). Against ``drain`` per item, with an insert that
    # depends on the order (a running hash) and on ``ok`` (a count): "few" has most items with
    # 0-2 entries (the gathered branch for most slots), "many" every item full (the masked one).
    from hairjax.traverse.hitbuffer import drain, drain_all

    rng = np.random.default_rng(5)
    c, b = 200, 6
    n = (rng.integers(0, 3, c) if spread == "few" else np.full(c, b)).astype(np.int32)
    n[:3] = b  # a few full buffers in both cases
    bufs = (jnp.asarray(rng.normal(size=(c, b)), jnp.float32),
            jnp.asarray(rng.integers(0, 100, (c, b)), jnp.int32))  # a pytree: (t, p) per slot
    state = {"h": jnp.asarray(rng.normal(size=c), jnp.float32), "cnt": jnp.zeros(c, jnp.int32)}

    def insert(s, ok, entry):
        t, p = entry
        h = jnp.where(ok, s["h"] * 1.5 + t - 0.25 * p, s["h"])
        return {"h": h, "cnt": s["cnt"] + ok.astype(jnp.int32)}

    got = jax.jit(lambda: drain_all(state, bufs, jnp.asarray(n), insert))()
    want = jax.jit(lambda: jax.vmap(lambda s, bb, m: drain(s, bb, m, insert))(
        state, bufs, jnp.asarray(n)))()
    np.testing.assert_array_equal(np.asarray(got["cnt"]), n)
    for f in state:
        np.testing.assert_array_equal(np.asarray(got[f]), np.asarray(want[f]))
    # the order matters to this insert: a reordered drain would not pass
    assert not np.array_equal(np.asarray(got["h"])[:3], np.asarray(state["h"])[:3])
