"""A stack of hair curtains, for the traversal tests that need many hits per ray.

x-aligned strands in ``layers`` curtains at y = 0..1, and rays from y = -3 through them, so a
ray crosses ~20 hairs: k-lists and AT overflow, and cut-off rules have work to do.
"""

import numpy as np


def curtain_segments(rng, layers=24, strands=12, segs=4):
    """(p0, p1, r) float64 [E, 3], [E, 3], [E]; draws from ``rng`` in a fixed order."""
    y = np.repeat(np.linspace(0.0, 1.0, layers), strands)
    z = rng.random(layers * strands)
    x0 = np.linspace(0.0, 1.0, segs + 1)
    p0 = np.stack([np.broadcast_to(x0[:-1], (y.size, segs)),
                   np.repeat(y[:, None], segs, 1), np.repeat(z[:, None], segs, 1)], -1)
    p0 = p0.reshape(-1, 3)
    p1 = p0 + np.array([1.0 / segs, 0.0, 0.0]) + 0.01 * rng.normal(size=p0.shape)
    return p0, p1, rng.uniform(0.02, 0.04, p0.shape[0])


def curtain_rays(rng, n):
    """(o, d) float64 [n, 3]: unit rays from y = -3 to random points behind the curtains."""
    o = np.column_stack([rng.uniform(0.1, 0.9, n), np.full(n, -3.0), rng.uniform(0.1, 0.9, n)])
    target = np.column_stack([rng.uniform(0.1, 0.9, n), np.full(n, 1.5), rng.uniform(0.1, 0.9, n)])
    d = target - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)
