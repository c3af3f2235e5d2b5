"""Cone/segment test cases and every per-segment cone kernel the coverage tests check, compiled
as one program.

Why one program: each kernel (analytic coverage with spiral or chord points, the 5-ray
estimate for k = 3, 4 with and without the paper's rule, the axis ray, the disc mask) costs a
compile of several seconds on its own, while together they share the ray/cylinder work, so
one compile of all of them costs about as much as one of them. Every batch is padded to PAD
rows (``padded``), so the program compiles once for all the tests.
"""

import jax
import numpy as np

from hairjax.geometry import Cone, cone_coverage_analytic, cone_coverage_rays5, ray_cylinder
from hairjax.renderer.mask import disc_mask, mask_offsets

TBIG = 1e30
PAD = 1024


def T(a):
    return tuple(a[..., k] for k in range(3))


def padded(jitted):
    """Call ``jitted`` on the args padded (by repeating row 0) to PAD rows; slice back."""

    def call(*args):
        n = np.shape(args[0])[0]
        assert n <= PAD
        pad = [np.concatenate([a, np.repeat(np.asarray(a)[:1], PAD - n, 0)]) for a in args]
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], jitted(*pad))

    return call


def _kernels(o, d, tan_a, r0, p0, p1, r, tmin, tmax, end0, end1):
    """One cone and segment (the ``cases`` columns): each kernel's result, by name."""
    cone = Cone(T(o), T(d), tan_a, r0)
    seg = (T(p0), T(p1), r, tmin, tmax)
    out = {
        "analytic": cone_coverage_analytic(cone, *seg, k=4, end0=end0, end1=end1),
        "chord": cone_coverage_analytic(cone, *seg, k=4, end0=end0, end1=end1, points="chord"),
        "axis_ray": ray_cylinder(T(o), T(d), T(p0), T(p1), r, 0.0, TBIG),
        "mask": disc_mask(Cone(T(o), T(d), tan_a, 0.0), T(p0), T(p1), r, mask_offsets(), end0,
                          end1),
    }
    for k in (3, 4):
        for rule in (True, False):
            out[f"rays5_k{k}_{rule}"] = cone_coverage_rays5(cone, *seg, k=k, paper_rule=rule)
    return out


KERNELS = padded(jax.jit(jax.vmap(_kernels)))


def kernel(name):
    """fn(*case columns) -> the result of kernel ``name`` of ``_kernels``."""
    return lambda *args: KERNELS(*args)[name]


ANALYTIC = kernel("analytic")  # k = 4 points
CHORD = kernel("chord")
RAYS5 = {(k, rule): kernel(f"rays5_k{k}_{rule}") for k in (3, 4) for rule in (True, False)}
AXIS_RAY = kernel("axis_ray")  # the axis ray's (hit, t, ...) against the cylinder
MASK = kernel("mask")  # [n, MASK_POINTS] bool


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def cases(
    rng, n, off, r, beta=0.0, s0=-4.0, s1=4.0, tau=100.0, tan_a=0.01, r0=0.0, end0=True, end1=True
):
    """n cones (random apex and axis) and segments given in the disc frame at depth tau: the
    segment axis passes at signed offset ``off`` from the cone axis, along cos(beta) e1 +
    sin(beta) d, from parameter s0 to s1 (the disc's u coordinate when beta = 0)."""
    bc = lambda x: np.broadcast_to(np.asarray(x, np.float64), (n,))
    o = rng.normal(size=(n, 3)) * 10
    d = unit(rng.normal(size=(n, 3)))
    e1 = unit(np.cross(d, rng.normal(size=(n, 3))))
    e2 = np.cross(d, e1)
    b = bc(beta)[:, None]
    w = np.cos(b) * e1 + np.sin(b) * d
    c = o + bc(tau)[:, None] * d + bc(off)[:, None] * e2
    p0, p1 = c + bc(s0)[:, None] * w, c + bc(s1)[:, None] * w
    arrs = [o, d, bc(tan_a), bc(r0), p0, p1, bc(r), np.zeros(n), np.full(n, TBIG)]
    return [a.astype(np.float32) for a in arrs] + [np.full(n, end0), np.full(n, end1)]


def finite(res):
    for x in res:
        assert np.isfinite(np.asarray(x, np.float64)).all()


def check_points(res, args, valid):
    """Valid shading points lie on the cylinder surface, with unit normals, at axial depth t."""
    o, d, p0, p1, r = (args[i].astype(np.float64) for i in (0, 1, 4, 5, 6))
    p = np.stack([np.asarray(x) for x in (res.px, res.py, res.pz)], -1)
    nrm = np.stack([np.asarray(x) for x in (res.nx, res.ny, res.nz)], -1)
    w = unit(p1 - p0)[:, None]
    rel = p - p0[:, None]
    z = np.sum(rel * w, -1)
    rad = np.linalg.norm(rel - z[..., None] * w, axis=-1)
    length = np.linalg.norm(p1 - p0, axis=1)[:, None]
    tol = 1e-4 * (1 + np.linalg.norm(p0 - o, axis=1))[:, None]
    on_side = np.abs(rad - r[:, None]) <= tol
    on_cap = (np.minimum(np.abs(z), np.abs(z - length)) <= tol) & (rad <= r[:, None] + tol)
    assert np.all((on_side | on_cap)[valid])
    assert np.all(np.abs(np.linalg.norm(nrm, axis=-1) - 1)[valid] < 1e-5)
    depth = np.sum((p - o[:, None]) * d[:, None], -1)
    assert np.all((np.abs(depth - np.asarray(res.t)) <= tol)[valid])
