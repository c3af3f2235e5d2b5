"""The coverage mask of a cone (``render.composite = "mask"``): who hides whom in the disc.

AT composites a cone's fragments as if each covered a random part of the cone's disc,
independently of the others; this module marks which of ``MASK_POINTS`` fixed points of the
disc each kept fragment covers (``disc_mask``, the rectangle ``cone_coverage_analytic``
integrates) and derives each fragment's visibility from them (``mask_visibility``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.geometry.cone import Cone
from hairjax.geometry.coverage import disc_frame
from hairjax.geometry.cylinder import dot3
from hairjax.geometry.obb import onb
from hairjax.traverse.cone import segment_of, strand_ends

# Points of the coverage mask. Measured with a prototype of this composite (straight.hair,
# 128x128, cone 2x2 against the 16x16 reference): 32 points gave RMS 1.52%, 64 gave 1.50% for
# twice the mask work.
MASK_POINTS = 32


def mask_offsets(m=MASK_POINTS):
    """``[m, 2]`` float32 points of the unit disc: a golden-angle spiral on equal-area rings
    (radius sqrt((i + 0.5) / m), angle 2 pi i / phi^2), so each stands for 1/m of the disc."""
    phi = 0.5 * (1.0 + math.sqrt(5.0))
    i = np.arange(m, dtype=np.float64)
    rho = np.sqrt((i + 0.5) / m)
    th = 2.0 * np.pi * i / phi**2
    return np.stack([rho * np.cos(th), rho * np.sin(th)], axis=1).astype(np.float32)


def disc_mask(cone: Cone, p0, p1, r, offsets, end0=False, end1=False):
    """``[M]`` bool: which of the mask points lie in the segment's projected rectangle.

    Point j is the ray from the apex through ``offsets[j]`` (unit-disc coordinates in the basis
    ``onb(d)``) scaled to the disc radius: at every depth it is at the same relative place, so
    the masks of fragments at different depths compare point by point (which hides which). The
    rectangle is the one ``cone_coverage_analytic`` integrates (``disc_frame``), at the segment's
    closest approach to the axis.
    """
    fr = disc_frame(cone, p0, p1, r, end0, end1)
    e1, e2 = onb(cone.d)
    ox, oy = jnp.asarray(offsets[:, 0]), jnp.asarray(offsets[:, 1])
    u = fr.big_r * (ox * dot3(e1, fr.wp) + oy * dot3(e2, fr.wp))
    v = fr.big_r * (ox * dot3(e1, fr.nh) + oy * dot3(e2, fr.nh))
    inside = (u >= fr.lo_u) & (u <= fr.hi_u) & (jnp.abs(v - fr.v_off) <= r)
    return inside & fr.seg_ok & (r > 0)


def mask_visibility(prims, origins, axes, tan_half, frag_prim, frag_f):
    """``[C, k]`` visibility of each kept fragment from a coverage mask (``composite = "mask"``).

    Why: AT composites a cone's fragments as if each covered a random part of the cone's disc,
    independently of the others, so it cannot tell two hairs side by side (both seen) from one
    behind the other (the back one hidden); where the front hair is lit and the one behind is
    in shadow the pixel comes out wrong. Here each fragment marks the mask points
    (``disc_mask``) its projection covers; walking the list front to back, each point keeps
    the transmittance of the fragments in front of it, and a fragment's visibility is the mean
    of those over its points, taken before it is multiplied in. A fragment between the points
    (a thin hair) takes the mean over all points: AT's assumption.

    What a fragment takes from the points is its analytic coverage ``frag_f`` [C, k], not its
    point count: its attenuation f (1 - tau) x M, summed over the M points, is laid on the
    points it covers (up to 1 - tau each) and what is left spread evenly over the others. So
    each fragment dims the points behind it by AT's mean, 1 - f (1 - tau), and the mask only
    says where. Counting points instead, a hair narrower than their spacing (most hairs of a
    dense groom at 1x1) covers one point or none and hides almost nothing behind it: on curly,
    table2's cpu windows, that made the composite's FLIP worse than AT's at every rate
    (``python -m hairjax.bench.cone_budget``). Where f = n / M the two agree exactly.
    Empty slots get 0. The loop over k carries [M] per cone, so no [C, k, M] array is made.
    """
    ends = strand_ends(prims)
    offsets = mask_offsets()
    m = offsets.shape[0]

    def one(o, d, tan_a, prims_k, f_k):
        oo, dd = (o[0], o[1], o[2]), (d[0], d[1], d[2])
        cone = Cone(oo, dd, tan_a, 0.0)

        def body(j, carry):
            trans, vis = carry
            prim = prims_k[j]
            pk = jnp.maximum(prim, 0)
            p0, p1, r, end0, end1 = segment_of(prims, ends, pk)
            cov = disc_mask(cone, p0, p1, r, offsets, end0, end1) & (prim >= 0)
            n = jnp.sum(cov.astype(jnp.float32))
            seen = jnp.where(n > 0, jnp.sum(jnp.where(cov, trans, 0.0)) / jnp.maximum(n, 1.0),
                             jnp.mean(trans))
            vis = vis.at[j].set(jnp.where(prim >= 0, seen, 0.0))
            opacity = 1.0 - prims.tau(pk)
            # the fragment's attenuation over the M points, in units of full points
            mass = jnp.where(prim >= 0, jnp.clip(f_k[j], 0.0, 1.0), 0.0) * m
            on = jnp.minimum(mass / jnp.maximum(n, 1.0), 1.0)  # share of each covered point
            off = jnp.maximum(mass - n * on, 0.0) / jnp.maximum(m - n, 1.0)
            trans = trans * (1.0 - opacity * jnp.where(cov, on, off))
            return trans, vis

        k = prims_k.shape[0]
        init = (jnp.ones((m,), jnp.float32), jnp.zeros((k,), jnp.float32))
        return jax.lax.fori_loop(0, k, body, init)[1]

    return jax.vmap(one)(origins, axes, tan_half, frag_prim, frag_f)
