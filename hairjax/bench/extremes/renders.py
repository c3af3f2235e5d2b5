"""End-to-end renders of a case through ``driver.render``, on the case's own tree."""

from __future__ import annotations

import json

import numpy as np

from hairjax.bench.extremes.cases import CASE
from hairjax.bench.extremes.geo import BACKGROUND, IMAGE, LANES, RATE, ROUNDS, K, unit
from hairjax.bench.extremes.kernels import geo_of, prims_of, render_tree, segments_of_geo
from hairjax.camera import camera_from_config
from hairjax.config import config_from_dict
from hairjax.geometry.lights import Lights
from hairjax.renderer import driver, prepare


def render_config(name, method="ray", tile_pixels=0, fov=None, cutoff="exact"):
    g = geo_of(name)
    pos, tgt = g.cam
    view = unit(tgt - pos)
    up = [0.0, 0.0, 1.0] if abs(view[2]) < 0.9 else [0.0, 1.0, 0.0]
    raw = {
        "name": name,
        "image": {"width": IMAGE, "height": IMAGE, "background": list(BACKGROUND)},
        "camera": {"position": [float(c) for c in pos], "target": [float(c) for c in tgt],
                   "up": up, "fov": fov or g.fov},
        "render": {"method": method, "rate": RATE if method == "ray" else 1, "cutoff": cutoff,
                   "lanes": LANES, "bvh": "aabb", "trbvh_rounds": ROUNDS,  # unused: own tree
                   "tile_pixels": tile_pixels, "fragments": K},
        "lights": [json.loads(json.dumps(lt)) for lt in g.lights],
    }
    return config_from_dict(raw)


def render_case(name, method="ray", tile_pixels=0, fov=None, cutoff="exact"):
    g = geo_of(name)
    cfg = render_config(name, method, tile_pixels, fov, cutoff)
    tree, stats = render_tree(name)
    lo, hi = segments_of_geo(g).bounds()
    cam = camera_from_config(cfg.camera, cfg.image.width, cfg.image.height, lo.min(0), hi.max(0))
    scene = prepare.Scene(prims=prims_of(name), tree=tree, camera=cam,
                         lights=Lights.from_config(cfg.lights),
                         num_strands=int(np.unique(g.strand).size), bvh=stats)
    return driver.render(cfg, scene)


def measure_render(name, method=None, fov=None):
    method = method or CASE[name].render
    out = render_case(name, method, fov=fov)
    probs = []
    for key, v in out.arrays().items():
        bad = np.size(v) - int(np.isfinite(v).sum())
        if bad:
            probs.append(f"{key} has {bad} non-finite values")
    img, alpha = out.image, out.alpha
    if (img < 0).any():
        probs.append("negative image values")
    if ((alpha < 0) | (alpha > 1)).any():
        probs.append(f"alpha outside [0, 1]: {alpha.min()} .. {alpha.max()}")
    return {"problems": probs, "alpha_mean": float(np.mean(alpha)),
            "hair_pixels": int((alpha > 0).sum()), "out": out,
            "overflow_samples": out.status.fragment_overflow_samples}
