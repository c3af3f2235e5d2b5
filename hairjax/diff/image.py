"""The cone-traced image as a pure, fixed-shape function of ``Params`` and a ``Record``.

Per recorded fragment (F of them, padding included): the cone's analytic coverage f of its
segment and the segment's chord shading points, from the parameters (``diff.coverage``); the
Kajiya-Kay colour of each point, with the recorded shadow transmittance (``diff.shade``); the
fragment's colour, the mean over its real points. Per sample: the exact transparency
composite of its K kept fragments, fragment j weighed by f_j (1 - transparency) and by the
product of the transmittances (1 - f_i) + f_i transparency of the fragments recorded in front
of it (strictly nearer: AT's tie rule), and the background by the product of all of them times
the recorded share of the unlisted ones. That is what adaptive transparency computes when a
sample holds no more fragments than nodes; beyond, AT's compressed curve differs from the
exact product, and the recorded ratio of the two (``Record.vis_ratio``) is held fixed, so the
image at the recorded parameters is the render's. Pixels: the mean of their
rate x rate samples.

Why not the coverage mask's composite ("mask"): its visibilities are counts of sample points,
piecewise constant in the geometry, so occlusion would get a zero gradient.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from hairjax.diff.coverage import chord_coverage, safe_normalize3
from hairjax.diff.params import Constants, Params
from hairjax.diff.record import Record
from hairjax.diff.shade import kajiya_kay, towards_lights
from hairjax.geometry.cone import Cone


def fragment(params: Params, consts: Constants, rec: Record, i, dtype):
    """(f, colour [3], transparency) of recorded fragment ``i``."""
    e = rec.frag_seg[i]
    s = jnp.minimum(rec.frag_slot[i] // rec.k, rec.dirs.shape[0] - 1)  # padding: any sample
    a, b = params.points[consts.i0[e]], params.points[consts.i1[e]]
    p0, p1 = (a[0], a[1], a[2]), (b[0], b[1], b[2])
    strand = consts.strand[e]
    r = params.radius_factor * consts.thickness[e] * params.strand_radius[strand]
    o = tuple(consts.eye[j] for j in range(3))
    d = rec.dirs[s].astype(dtype)
    cone = Cone(o, (d[0], d[1], d[2]), rec.tan_half[s].astype(dtype), 0.0)
    q = rec.point_ok.shape[1]
    f, pts = chord_coverage(cone, p0, p1, r, consts.end0[e], consts.end1[e], q)
    tangent, _, _ = safe_normalize3(tuple(p1[j] - p0[j] for j in range(3)))
    base = params.color * params.strand_color[strand] * consts.seg_color[e]
    radiance = consts.light_color * params.light_intensity[:, None]
    view = (-d[0], -d[1], -d[2])

    def point(j):
        p = tuple(pts[c][j] for c in range(3))
        dirs, arriving = towards_lights(consts.light_is_point, params.light_vec, radiance, p)
        return kajiya_kay(tangent, view, base, dirs, arriving, rec.shadow[i, j].astype(dtype),
                          params.ambient, params.diffuse, params.specular, params.shininess)

    cols = jax.vmap(point)(jnp.arange(q))  # [Q, 3]
    w = rec.point_ok[i].astype(dtype)
    col = jnp.sum(cols * w[:, None], axis=0) / jnp.maximum(jnp.sum(w), 1.0)
    return f, col, consts.transparency[e]


def _visibility(tau, t):
    """([S, K] the product of the transmittances ``tau`` of the fragments strictly in front of
    each, [S] the product of all) for slots sorted nearest first (``Record``'s order).

    With the slots sorted, the fragments strictly in front of j are those before it, less the
    ones at j's own depth: so vis_j = vis_{j-1} when t_{j-1} = t_j, else the inclusive product
    up to j - 1. K steps of [S] products: the [S, K, K] mask product costs its reverse pass 6x
    more on the default job.
    """
    k = tau.shape[1]
    vis, run = [jnp.ones_like(tau[:, 0])], tau[:, 0]
    for j in range(1, k):
        vis.append(jnp.where(t[:, j - 1] < t[:, j], run, vis[-1]))
        run = run * tau[:, j]
    return jnp.stack(vis, axis=1), run


# Fragments per rematerialised chunk (``render_image(checkpoint=True)``): the reverse pass then
# holds one chunk's intermediates at a time, not every fragment's.
CHUNK = 1 << 14


def _fragments(one, n: int, checkpoint: bool):
    """(f [n], colour [n, 3], transparency [n]) of fragments 0..n-1 by ``one``. With
    ``checkpoint``, in chunks of ``CHUNK`` under ``lax.map`` (a scan: reverse mode goes through
    it, as it does not through a while loop), each chunk rematerialised in the backward pass, so
    that what the reverse pass keeps is a chunk's intermediates, not all F fragments'. The last
    chunk repeats the last fragment; its copies are cut off, so they get no gradient."""
    if not checkpoint or n <= CHUNK:
        return jax.vmap(one)(jnp.arange(n))
    m = -(-n // CHUNK)
    ids = jnp.minimum(jnp.arange(m * CHUNK, dtype=jnp.int32), n - 1).reshape(m, CHUNK)
    f, col, tr = jax.lax.map(jax.checkpoint(jax.vmap(one)), ids)
    return f.reshape(-1)[:n], col.reshape(-1, 3)[:n], tr.reshape(-1)[:n]


@functools.partial(jax.jit, static_argnames=("checkpoint",))
def render_image(params: Params, consts: Constants, rec: Record, checkpoint=False):
    """The image [H, W, 3] (linear RGB, the dtype of ``params.color``).

    ``checkpoint``: the fragments' coverage and shading in rematerialised chunks
    (``_fragments``), for a reverse pass whose memory does not grow with every fragment's
    intermediates; ``python -m hairjax.bench.grad`` measures both ways.
    """
    dtype = params.color.dtype
    one = functools.partial(fragment, params, consts, rec, dtype=dtype)
    f, col, tr = _fragments(one, rec.frag_seg.shape[0], checkpoint)
    s_all, k = rec.frag_t.shape
    slots = s_all * k
    put = lambda init, x: init.at[rec.frag_slot].set(x, mode="drop")
    tau = put(jnp.ones((slots,), dtype), (1.0 - f) + f * tr).reshape(s_all, k)
    weight = put(jnp.zeros((slots,), dtype), f * (1.0 - tr) * rec.vis_ratio.astype(dtype))
    weight = weight.reshape(s_all, k)
    color = put(jnp.zeros((slots, 3), dtype), col).reshape(s_all, k, 3)
    vis, total = _visibility(tau, rec.frag_t)
    total = total * rec.rest.astype(dtype)
    rgb = jnp.sum(color * (weight * vis)[:, :, None], axis=1) + consts.background[None, :] * \
        total[:, None]
    pix = rgb.reshape(rec.height * rec.width, rec.spp, 3)
    return (jnp.sum(pix, axis=1) / rec.spp).reshape(rec.height, rec.width, 3)
