"""The bias of holding visibility fixed: the gradient path's gradient against central finite
differences that re-trace the forward walk (new fragments, new shadow rays) at every step.

    python -m hairjax.diff.bias CONFIG [--set KEY=VALUE ...] [--points-of N]

prints, per parameter group, the cosine between the two gradients (over the group's
components), their norm ratio, and the share of pixels whose fragment set changes over the
steps. The loss is a fixed random linear functional of the image (every pixel counts).

The gradient path holds two things fixed: visibility and the shadow rays' transmittance. Each
re-traced step is therefore evaluated twice: with its own shadow rays (the whole bias), and
with every fragment it shares with the recorded walk shaded by the recorded transmittance
(``held_shadows``: the bias of holding visibility fixed alone). The two cosines separate them.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.diff.params import Params

# Steps of the re-tracing differences, per field: large enough that visibility does change
# where it will (points: a twentieth of a pixel, in scene units per pixel ``pixel``).
STEPS = {"color": 1e-3, "strand_color": 1e-3, "ambient": 1e-3, "diffuse": 1e-3,
         "specular": 1e-3, "shininess": 0.1, "light_vec": 1e-3, "light_intensity": 1e-3,
         "radius_factor": 4e-3, "strand_radius": 1e-2, "points": 0.05}


class Bias(NamedTuple):
    cosine: float  # between the fixed-visibility gradient and the re-tracing differences
    ratio: float  # |fixed| / |re-traced|
    changed: float  # mean share of pixels whose fragment set changes over a step
    components: int
    # the same against re-tracing differences whose shared fragments keep the recorded shadows
    held_cosine: float = float("nan")
    held_ratio: float = float("nan")


def held_shadows(traced, base):
    """``traced`` (a re-traced ``Differentiable``) with each fragment it shares with ``base``'s
    record (same segment, same sample slot) shaded by ``base``'s recorded transmittance, as the
    gradient path holds it; fragments new to the re-trace keep their own."""
    from hairjax.diff.api import Differentiable

    def keys(rec):  # unique: a slot holds one fragment
        n = rec.fragments
        slot = np.asarray(rec.frag_slot)[:n].astype(np.int64)
        return slot * (2**31) + np.asarray(rec.frag_seg)[:n]

    new, old = traced.record, base.record
    _, i_old, i_new = np.intersect1d(keys(old), keys(new), assume_unique=True,
                                     return_indices=True)
    shadow = np.array(new.shadow)
    shadow[i_new] = np.asarray(old.shadow)[i_old]
    rec = dataclasses.replace(new, shadow=jnp.asarray(shadow))
    return Differentiable(traced.static, traced.consts, rec)


def linear_loss(f, seed=0):
    """A random linear functional of ``f``'s image, and its weights [H, W, 3]."""
    h, w = f.record.height, f.record.width
    weights = np.random.default_rng(seed).uniform(-1.0, 1.0, (h, w, 3))
    return lambda img: jnp.sum(img * jnp.asarray(weights, img.dtype))


def pixel_size(f) -> float:
    """Scene units per pixel at the recorded fragments' mean depth."""
    rec = f.record
    t = np.asarray(rec.frag_t)
    depth = float(np.mean(t[t < 1e29])) if np.any(t < 1e29) else 1.0
    return 2.0 * float(np.mean(np.asarray(rec.tan_half))) * depth * np.sqrt(rec.spp)


def visibility_bias(f, params: Params, components, loss=None) -> Bias:
    """``Bias`` over ``components``: (field, flat index) pairs of ``params``. Float64
    ``params`` (with x64 enabled) keep the differences' rounding far below the bias."""
    loss = loss or linear_loss(f)
    g = jax.grad(lambda p: loss(f(p)))(params)
    px = pixel_size(f)
    fixed, traced, held, changed = [], [], [], []
    for field, i in components:
        x0 = np.asarray(getattr(params, field), np.float64).reshape(-1)
        # points: a fraction of a pixel; light positions and directions: of their length
        h = STEPS[field] * (px if field == "points" else 1.0)
        if field == "light_vec":
            h *= float(np.linalg.norm(x0.reshape(-1, 3)[i // 3]))
        vals, kept = [], []
        for s in (1.0, -1.0):
            x = np.array(getattr(params, field), np.float64)
            x.reshape(-1)[i] += s * h
            p = params._replace(**{field: jnp.asarray(x, getattr(params, field).dtype)})
            ft = f.retrace(p)
            vals.append(float(loss(ft(p))))
            kept.append(float(loss(held_shadows(ft, f)(p))))
            changed.append(f.record.changed(ft.record))
        traced.append((vals[0] - vals[1]) / (2 * h))
        held.append((kept[0] - kept[1]) / (2 * h))
        fixed.append(float(np.asarray(getattr(g, field)).reshape(-1)[i]))
    a = np.array(fixed)

    def against(b):
        b = np.array(b)
        return (float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300)),
                float(np.linalg.norm(a) / max(np.linalg.norm(b), 1e-300)))

    (cos, ratio), (hcos, hratio) = against(traced), against(held)
    return Bias(cos, ratio, float(np.mean(changed)), len(components), hcos, hratio)


def group_components(params: Params, f, points_of: int = 2, seed=0):
    """Components per group: every appearance and radius component; the points of the
    ``points_of`` strands with the largest fixed-visibility gradient."""
    sizes = {k: int(np.size(v)) for k, v in params._asdict().items()}
    appearance = [(k, i) for k in ("color", "ambient", "diffuse", "specular", "shininess",
                                   "light_intensity") for i in range(sizes[k])]
    light = [("light_vec", i) for i in range(sizes["light_vec"])]
    radius = [("radius_factor", 0)] + [("strand_radius", i) for i in range(sizes["strand_radius"])]
    loss = linear_loss(f, seed)
    g = np.asarray(jax.grad(lambda p: loss(f(p)))(params).points)  # [P, 3]
    i0 = np.asarray(f.consts.i0)
    strand = np.asarray(f.consts.strand)
    owner = np.zeros(g.shape[0], np.int64)
    owner[i0] = strand[np.arange(i0.size)]
    owner[np.asarray(f.consts.i1)] = strand
    norms = np.bincount(owner, weights=np.sum(g * g, 1), minlength=int(owner.max()) + 1)
    top = np.argsort(-norms)[:points_of]
    points = [("points", 3 * p + c) for p in np.flatnonzero(np.isin(owner, top)) for c in range(3)]
    return {"appearance": appearance, "light": light, "radius": radius, "points": points}


def main(argv=None) -> int:
    from hairjax.config import load_config
    from hairjax.diff.api import differentiable

    ap = argparse.ArgumentParser(prog="python -m hairjax.diff.bias", description=__doc__)
    ap.add_argument("config")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--points-of", type=int, default=2, help="strands whose points are moved")
    args = ap.parse_args(argv)
    cfg = load_config(args.config, args.sets)
    f, params = differentiable(cfg, dtype=jnp.float64)
    print(f"{args.config}: {f.record.fragments} fragments, "
          f"{f.record.height}x{f.record.width} at {int(np.sqrt(f.record.spp))}x"
          f"{int(np.sqrt(f.record.spp))}")
    print("| group | components | cosine | norm ratio | cosine, shadows held | norm ratio, "
          "shadows held | pixels whose fragments change |")
    print("|---|---|---|---|---|---|---|")
    with jax.enable_x64(True):
        groups = group_components(params, f, args.points_of)
    for name, comps in groups.items():
        with jax.enable_x64(True):
            b = visibility_bias(f, params, comps)
        print(f"| {name} | {b.components} | {b.cosine:.4f} | {b.ratio:.3f} | "
              f"{b.held_cosine:.4f} | {b.held_ratio:.3f} | {100 * b.changed:.2f}% |")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
