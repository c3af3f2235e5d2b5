"""Mitsuba 3 as a peer renderer: hair export, the matching scene, and silhouette comparison.

``curve_text`` writes a ``Hair`` in Mitsuba's ``linearcurve`` text format: one control point
``x y z radius`` per line, a blank line between strands. The radius at a point is hairjax's rule,
``radius_factor x thickness`` (``segments_of``); a strand with fewer than two points has no
segment in hairjax and is left out (Mitsuba rejects one-point curves). Geometry differences that
remain by construction (see ``cap_estimate``):

* linearcurve joins and caps its tubes with spheres; hairjax intersects each segment as a
  capped cylinder (flat caps perpendicular to its own axis), so Mitsuba's hair is longer by r at
  each strand end and has no wedge gap on the outside of a bend;
* linearcurve interpolates the radius along a segment; hairjax uses the mean of the two ends
  (identical for hair without per-point thickness, e.g. straight.hair);
* Mitsuba culls backfaces, so a ray starting inside a curve misses it (no effect on camera rays
  from outside the hair; a shadow ray leaving a hit point is not blocked by its own strand).

``opaque_config`` turns a config into the one both renderers see: its hair made opaque (Mitsuba's
diffuse curves are) and written to a ``.hair`` file, rendered by hairjax's ray tracer.

``scene_dict`` builds the Mitsuba scene of a prepared hairjax ``Scene``'s camera and the config's
lights: ``direct`` integrator, ``diffuse`` BSDF, box filter, ``independent`` sampler, an ``rgba``
film whose alpha is the coverage. ``timed_load``, ``timed_render`` and ``ray_throughput`` time
Mitsuba for ``python -m hairjax.bench.peer``. Mitsuba is an optional extra (``pip install -e
".[peer]"``); ``import_mitsuba`` raises ``PeerMissing`` (one line) when it is absent. Only the
functions that take ``mi`` need it.
"""

from __future__ import annotations

import glob
import io
import os
import statistics
import time

import numpy as np

from hairjax.config import config_from_dict
from hairjax.errors import HairjaxError
from hairjax.hair import Hair
from hairjax.hairfile import write_hair
from hairjax.scene import load_hair

__all__ = ["PeerMissing", "cap_estimate", "coverage_stats", "curve_text", "find_libllvm",
           "import_mitsuba", "opaque_config", "parse_curves", "point_radii", "ray_throughput",
           "scene_dict", "set_variant", "timed_load", "timed_render", "write_curves"]

LLVM_ENV = "DRJIT_LIBLLVM_PATH"
REFLECTANCE = (0.8, 0.66, 0.4)  # the diffuse reflectance of the Mitsuba scene (docs/peer.md)


class PeerMissing(HairjaxError):
    """Mitsuba 3 (the optional ``peer`` extra) is not installed or cannot start."""


def point_radii(hair: Hair, radius_factor: float) -> np.ndarray:
    """[P] float32 radius at each point: ``radius_factor`` x thickness (``segments_of``'s rule)."""
    if hair.thickness is None:
        return np.full(hair.num_points, radius_factor * hair.default_thickness, np.float32)
    return (radius_factor * hair.thickness).astype(np.float32)


def curve_text(hair: Hair, radius_factor: float) -> str:
    """The hair as linearcurve text: ``x y z radius`` lines, a blank line between strands."""
    rows = np.concatenate([hair.points.astype(np.float32),
                           point_radii(hair, radius_factor)[:, None]], axis=1)
    counts = hair.points_per_strand
    buf = io.StringIO()
    first = True
    for s in np.flatnonzero(counts >= 2):
        a, b = int(hair.strand_offsets[s]), int(hair.strand_offsets[s + 1])
        if not first:
            buf.write("\n")
        first = False
        # %.9g round-trips float32 exactly
        np.savetxt(buf, rows[a:b], fmt="%.9g")
    return buf.getvalue()


def opaque_config(base, hair_path, *, rate: int, bvh: str, size: int):
    """(config, hair): ``base``'s hair with transparency 0 everywhere, written to ``hair_path``,
    and ``base`` rendering that file with the ray tracer at ``rate`` on the ``bvh`` tree at
    ``size`` x ``size`` (its camera, lights and radius factor kept)."""
    hair = load_hair(base.scene).replace(transparency=None, default_transparency=0.0)
    write_hair(hair_path, hair)
    d = base.to_dict()
    d["scene"] = {"file": str(hair_path), "radius_factor": base.scene.radius_factor}
    d["render"] = {**d["render"], "method": "ray", "rate": rate, "bvh": bvh}
    return config_from_dict(d, overrides=[f"image.width={size}", f"image.height={size}"]), hair


def write_curves(path, hair: Hair, radius_factor: float) -> None:
    with open(path, "w", encoding="ascii") as f:
        f.write(curve_text(hair, radius_factor))


def parse_curves(text: str) -> list[np.ndarray]:
    """The strands of linearcurve text: a list of [k, 4] float32 arrays (x, y, z, radius)."""
    strands, cur = [], []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            if cur:
                strands.append(np.array(cur, np.float32))
                cur = []
            continue
        vals = [float(x) for x in line.split()]
        if len(vals) != 4:
            raise ValueError(f"linearcurve line {line!r}: expected 4 numbers")
        cur.append(vals)
    if cur:
        strands.append(np.array(cur, np.float32))
    return strands


def find_libllvm() -> str | None:
    """A libLLVM >= 19 for Dr.Jit's LLVM backend (Debian's default 15 aborts; docs/peer.md)."""
    found = []
    for d in ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64",
              "/usr/lib", "/usr/local/lib"):
        for p in glob.glob(os.path.join(d, "libLLVM*.so*")):
            name = os.path.basename(p)
            digits = "".join(c if c.isdigit() else " " for c in name).split()
            if digits and int(digits[0]) >= 19:
                found.append((int(digits[0]), p))
    return max(found)[1] if found else None


def import_mitsuba():
    """``(mitsuba, drjit)``; sets ``DRJIT_LIBLLVM_PATH`` to a libLLVM >= 19 if it is unset.

    Raises PeerMissing with a one-line hint when the extra is not installed.
    """
    if not os.environ.get(LLVM_ENV):
        lib = find_libllvm()
        if lib:
            os.environ[LLVM_ENV] = lib
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as e:
        raise PeerMissing(f"mitsuba is not installed ({e}): pip install -e \".[peer]\" (and "
                          "apt-get install libllvm19 for llvm_ad_rgb)") from None
    return mi, dr


def set_variant(mi, variant: str) -> None:
    try:
        mi.set_variant(variant)
    except Exception as e:  # noqa: BLE001 - mitsuba raises plain Exceptions here
        raise PeerMissing(f"mitsuba variant {variant} unavailable: {e}") from None


def scene_dict(mi, curves_path, camera, lights, spp: int, reflectance=REFLECTANCE) -> dict:
    """The Mitsuba scene: hairjax ``camera`` (a ``hairjax.camera.Camera``; vertical fov, the
    same eye, target and up), the config's ``lights`` (``LightConfig``s), ``spp`` samples."""
    sensor = {
        "type": "perspective",
        "fov": float(camera.fov),
        "fov_axis": "y",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=[float(x) for x in camera.position],
            target=[float(x) for x in camera.target],
            up=[float(x) for x in camera.up]),
        "film": {"type": "hdrfilm", "width": int(camera.width), "height": int(camera.height),
                 "pixel_format": "rgba", "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": int(spp)},
    }
    d = {
        "type": "scene",
        "integrator": {"type": "direct"},
        "sensor": sensor,
        "hair": {"type": "linearcurve", "filename": str(curves_path),
                 "bsdf": {"type": "diffuse",
                          "reflectance": {"type": "rgb", "value": list(reflectance)}}},
    }
    for i, lc in enumerate(lights):
        if lc.kind == "directional":
            v = np.asarray(lc.direction, np.float64)
            d[f"light{i}"] = {"type": "directional",
                              "direction": (v / np.linalg.norm(v)).tolist(),
                              "irradiance": {"type": "rgb",
                                             "value": (np.asarray(lc.color) * lc.intensity)
                                             .tolist()}}
        else:
            d[f"light{i}"] = {"type": "point", "position": list(lc.position),
                              "intensity": {"type": "rgb",
                                            "value": (np.asarray(lc.color) * lc.intensity)
                                            .tolist()}}
    return d


def coverage_stats(alpha_a, alpha_b, threshold: float = 0.5) -> dict:
    """IoU of the ``alpha > threshold`` masks, mean |alpha_a - alpha_b|, and the mean alphas."""
    a, b = (np.asarray(x, np.float64) for x in (alpha_a, alpha_b))
    if a.shape != b.shape:
        raise ValueError(f"alpha shapes differ: {a.shape} vs {b.shape}")
    ma, mb = a > threshold, b > threshold
    union = int((ma | mb).sum())
    return {
        "iou": float((ma & mb).sum() / union) if union else 1.0,
        "mean_abs_diff": float(np.abs(a - b).mean()),
        "mean_alpha_a": float(a.mean()),
        "mean_alpha_b": float(b.mean()),
        "mask_a": int(ma.sum()),
        "mask_b": int(mb.sum()),
    }


def cap_estimate(hair: Hair, radius_factor: float) -> dict:
    """World-space projected-area estimate of what spheres add over capped cylinders.

    Per strand end a sphere sticks out by a half disc (pi r^2 / 2 seen side-on); per interior
    joint with bend angle theta the sphere fills the outer wedge, r^2 theta / 2. Both are given
    as a fraction of the tubes' side-on area, sum 2 r L. An upper-end estimate: it ignores
    foreshortening and overlap with other hair.
    """
    r = point_radii(hair, radius_factor).astype(np.float64)
    idx = hair.segment_indices()
    p = hair.points.astype(np.float64)
    seg = p[idx[:, 1]] - p[idx[:, 0]]
    length = np.linalg.norm(seg, axis=1)
    side = float((2.0 * 0.5 * (r[idx[:, 0]] + r[idx[:, 1]]) * length).sum())
    counts = hair.points_per_strand
    starts = hair.strand_offsets[:-1][counts >= 2]
    ends = hair.strand_offsets[1:][counts >= 2] - 1
    end_area = float(0.5 * np.pi * (r[starts] ** 2 + r[ends] ** 2).sum())
    # consecutive segments of one strand: idx[i, 1] == idx[i + 1, 0]
    join = idx[:-1, 1] == idx[1:, 0]
    u = seg / np.maximum(length, 1e-30)[:, None]
    cos = np.clip((u[:-1] * u[1:]).sum(axis=1), -1.0, 1.0)[join]
    theta = np.arccos(cos)
    rj = r[idx[:-1, 1][join]]
    joint_area = float((0.5 * rj ** 2 * theta).sum())
    side = max(side, 1e-30)
    return {"end_caps": end_area / side, "joints": joint_area / side,
            "mean_bend_deg": float(np.degrees(theta.mean())) if theta.size else 0.0}


def timed_load(mi, d, repeat):
    """(scene, median seconds of ``repeat`` ``load_dict`` calls: curve parse + BVH build)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        sc = mi.load_dict(d)
        times.append(time.perf_counter() - t0)
    return sc, statistics.median(times)


def timed_render(mi, dr, sc, spp, repeat, seed=0):
    """(alpha [H, W], median seconds, first-call seconds) of ``repeat`` renders after one more
    (the first llvm call compiles); timed as docs/peer.md says: render, eval, sync."""
    times = []
    for _ in range(repeat + 1):
        t0 = time.perf_counter()
        img = mi.render(sc, spp=spp, seed=seed)
        dr.eval(img)
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
    return np.array(img)[..., 3], statistics.median(times[1:] or times), times[0]


def ray_throughput(mi, dr, sc, camera, lights, per_pixel, repeat):
    """llvm only: nearest-hit rays/s of ``per_pixel`` jittered camera rays per pixel
    (``ray_intersect_preliminary``) and rays/s adding one any-hit shadow ray (``ray_test``,
    from ``spawn_ray``) per hit and light, the hits compacted first as hairjax's queue does."""
    w, h = camera.width, camera.height
    n = w * h * per_pixel
    idx = dr.arange(mi.UInt32, n)
    pix = idx // per_pixel
    rng = mi.PCG32(size=n)
    pos = mi.Point2f((mi.Float(pix % w) + rng.next_float32()) / w,
                     (mi.Float(pix // w) + rng.next_float32()) / h)
    ray, _ = sc.sensors()[0].sample_ray(0.0, 0.5, pos, mi.Point2f(0.5))
    dr.eval(ray)

    def timed(fn):
        out = []
        for _ in range(repeat + 1):
            t0 = time.perf_counter()
            res = fn()
            dr.eval(res)
            dr.sync_thread()
            out.append(time.perf_counter() - t0)
        return res, statistics.median(out[1:] or out)

    _, t_primary = timed(lambda: sc.ray_intersect_preliminary(ray).t)
    si = sc.ray_intersect(ray)
    dr.eval(si)
    hits = dr.compress(si.is_valid())
    nhit = dr.width(hits)
    si = dr.gather(mi.SurfaceInteraction3f, si, hits)
    t_shadow = 0.0
    for lc in lights:
        if lc.kind == "directional":
            v = -np.asarray(lc.direction, np.float64)
            d = mi.Vector3f(*[float(x) for x in v / np.linalg.norm(v)])
        else:
            d = dr.normalize(mi.Point3f(*[float(x) for x in lc.position]) - si.p)
        sray = si.spawn_ray(d)
        dr.eval(sray)
        t_shadow += timed(lambda r=sray: sc.ray_test(r))[1]
    shadow = nhit * len(lights)
    return {"primary_rps": n / t_primary, "total_rps": (n + shadow) / (t_primary + t_shadow),
            "rays": n, "hit_fraction": nhit / n, "shadow_rays": shadow}
