"""hairjax vs Mitsuba 3 on the same hair, camera, lights and resolution, in one process.

    python -m hairjax.bench.peer --quick     # procedural groom at 32x32, a few minutes
    python -m hairjax.bench.peer             # straight.hair + procedural at 256, IoU at 512
    python -m hairjax.bench.peer --ref-rate 16 --scenes straight   # measure the 16x16 ref

Needs the ``peer`` extra (``pip install -e ".[peer]"``) and, for ``llvm_ad_rgb``, libLLVM >= 19
(``apt-get install libllvm19``; found automatically or via DRJIT_LIBLLVM_PATH): docs/peer.md.

Both renderers see opaque hair (transparency 0: Mitsuba's diffuse curves are opaque), the same
curves (``hairjax.peer``: linearcurve points at radius = radius_factor x thickness), the
hairjax camera (straight.hair: configs/scenes/straight_real.toml, docs/peer.md's view) and the
config's two directional lights. Every figure is the median of --repeat runs after the
compiling call; ratios are hairjax / Mitsuba from this one run (the machine is noisy):

* scene build: Mitsuba ``load_dict`` (curve parse + Embree BVH) vs hairjax ``prepare`` (file
  read + BVH build + layout); hairjax's BVH build alone on its own row.
* primary rays/s: Mitsuba ``ray_intersect_preliminary`` on jittered camera rays (nearest hit);
  hairjax's trace pass (its K closest fragments per ray) = samples / trace seconds.
* rays/s incl. shadow rays: Mitsuba adds one ``ray_test`` per hit and light; hairjax its
  transmittance pass (one shadow ray per fragment point and light) = the driver's total rays/s.
* time to a 16x16-quality image: Mitsuba ``direct`` at --spp 256 vs hairjax's stochastic
  reference (method "ray", 16x16) and its cone tracer at --cone-rate. With --ref-rate R < 16
  the reference is rendered at RxR and its 16x16 time is ESTIMATED as time x 256 / R^2 (marked
  "est."): its cost per sample does not depend on the rate. Each --cone-set adds a cone row
  with those render settings (e.g. the analytic coverage, or ``shadows=volume``). Whether a
  cone row is of 16x16 quality is not measured here: ``python -m hairjax.bench.cone --set
  scene.transparency=0`` measures its RMS against the 16x16 reference on the same opaque hair
  (opaque straight.hair at 256x256: no cone setting reaches it at 2x2; the tuned analytic cone
  does at 4x4; docs/notes/cone-on-opaque-hair.md).
* hairjax's BVH is --bvh for both scenes (default "aabb", the config default: the faster tree
  to render, as the paper's Table 5 found; the scene configs name it too).
* geometry: IoU of the alpha > 0.5 masks and mean |alpha difference| at --iou-size, hairjax ray
  (--iou-rate) and cone against Mitsuba at iou-rate^2 spp, and Mitsuba seed 0 vs seed 1 at the
  same spp as the noise floor.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hairjax import peer
from hairjax.bench import ROOT, host_devices
from hairjax.camera import make_camera
from hairjax.config import config_from_dict, load_config
from hairjax.errors import HairjaxError
from hairjax.scene import data_dir

PEER_VIEW = {"position": (-0.7984524, 145.086549, 20.484703),
             "target": (-0.7984524, -4.913451, 20.484703), "up": (0.0, 0.0, 1.0), "fov": 40.0}


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def med(xs):
    return statistics.median(xs)


def scene_config(args, which, tmp):
    """(hairjax Config at --size with the opaque hair in a temp .hair file, hair, label)."""
    if which == "straight":
        path = data_dir() / "straight.hair"
        if not path.exists():
            raise HairjaxError(f"{path} not found (set HAIRJAX_DATA, or --scenes procedural)")
        base = load_config(ROOT / "configs" / "scenes" / "straight_real.toml",
                           [f'scene.file="{path}"'])
        c = base.camera
        same = (c.position == PEER_VIEW["position"] and c.target == PEER_VIEW["target"]
                and c.up == PEER_VIEW["up"] and c.fov == PEER_VIEW["fov"])
        verdict = "matches" if same else "DIFFERS FROM"
        log(f"# straight_real.toml camera {verdict} docs/peer.md's view")
        label = "straight.hair"
    else:
        base = config_from_dict({"name": "peer_procedural", "scene": {
            "procedural": args.procedural, "scale": args.procedural_scale}})
        label = f"procedural {args.procedural} x{args.procedural_scale:g}"
    cfg, hair = peer.opaque_config(base, Path(tmp) / f"{which}.hair", rate=args.ref_rate,
                                   bvh=args.bvh, size=args.size)
    return cfg, hair, label



def cone_config(cfg, rate, extra):
    """``cfg`` as a cone render at ``rate`` with ``extra``'s "key=value,..." render overrides
    (validated as config overrides: a bad key or value is a one-line ConfigError)."""
    return cfg.with_render(method="cone", rate=rate).with_render_sets(extra, "--cone-set")


def with_size(cfg, scene, size):
    cam = scene.camera
    cam = make_camera(cam.position, cam.target, cam.up, cam.fov, size, size)
    cfg = dataclasses.replace(cfg, image=dataclasses.replace(cfg.image, width=size, height=size))
    return cfg, dataclasses.replace(scene, camera=cam)


# ---------------------------------------------------------------- hairjax


def hairjax_build(cfg, repeat):
    from hairjax.renderer.driver import prepare

    times, bvh = [], []
    for _ in range(repeat + 1):  # the first call compiles the builder
        t0 = time.perf_counter()
        scene = prepare(cfg)
        times.append(time.perf_counter() - t0)
        bvh.append(sum(scene.bvh["build_seconds"].values()))
    return scene, {"prepare_s": med(times[1:]), "bvh_s": med(bvh[1:]), "first_s": times[0]}


def hairjax_render(cfg, scene, repeat):
    from hairjax.renderer.driver import render

    runs = [render(cfg, scene) for _ in range(repeat)]
    tm = lambda k: med(r.timings[k] for r in runs)
    return {"seconds": tm("total"), "compile_s": runs[0].timings["compile"],
            "trace_s": tm("trace"), "transmittance_s": tm("transmittance"),
            "shading_s": tm("shading"),
            "primary_rps": med(r.rays_per_second for r in runs),
            "total_rps": med(r.total_rays_per_second for r in runs),
            "samples": runs[0].status.samples,
            "shadow_rays": runs[0].counters["shadow_rays"],
            "alpha": runs[0].alpha}


# ---------------------------------------------------------------- Mitsuba


def mitsuba_all(args, mi, dr, curves, scene, cfg):
    out = {}
    for variant in args.variants:
        peer.set_variant(mi, variant)
        d = peer.scene_dict(mi, curves, scene.camera, cfg.lights, args.spp)
        sc, load_s = peer.timed_load(mi, d, args.repeat)
        alpha, render_s, first_s = peer.timed_render(mi, dr, sc, args.spp, args.repeat)
        r = {"load_s": load_s, "render_s": render_s, "first_s": first_s, "alpha": alpha,
             "samples_rps": scene.camera.width * scene.camera.height * args.spp / render_s}
        if variant.startswith("llvm"):
            r.update(peer.ray_throughput(mi, dr, sc, scene.camera, cfg.lights,
                                  min(args.ref_rate ** 2, 16), args.repeat))
        log(f"# mitsuba {variant}: load {load_s:.3f} s, {args.spp} spp {render_s:.2f} s "
            f"(first {first_s:.2f} s)")
        out[variant] = r
    return out


# ---------------------------------------------------------------- tables


def fmt(v, kind):
    if v is None:
        return "-"
    return f"{v / 1e6:.3f} M" if kind == "rate" else f"{v:.3f}"


def ratio_table(label, mits, hj, args):
    vs = args.variants
    ref = hj["ref"]
    scale = 256 / args.ref_rate ** 2
    est = "" if args.ref_rate == 16 else f" (est. x{scale:g} from {args.ref_rate}x"\
        f"{args.ref_rate})"
    rows = [
        ("scene build s (Mitsuba load_dict / hairjax prepare)", "time",
         {v: mits[v]["load_s"] for v in vs}, hj["build"]["prepare_s"]),
        ("  hairjax BVH build alone, s", "time", {v: mits[v]["load_s"] for v in vs},
         hj["build"]["bvh_s"]),
        ("primary rays/s (nearest hit / hairjax trace pass)", "rate",
         {v: mits[v].get("primary_rps") for v in vs}, ref["primary_rps"]),
        ("rays/s incl. shadow rays", "rate", {v: mits[v].get("total_rps") for v in vs},
         ref["total_rps"]),
        ((f"samples/s in a render (Mitsuba {args.spp} spp / hairjax ray {args.ref_rate}x"
         f"{args.ref_rate})"), "rate", {v: mits[v]["samples_rps"] for v in vs},
         ref["samples"] / ref["seconds"]),
        (f"16x16 image s: Mitsuba {args.spp} spp / hairjax ray 16x16{est}", "time",
         {v: mits[v]["render_s"] for v in vs}, ref["seconds"] * scale),
    ]
    for extra, c in hj["cones"]:
        rows.append(((f"image s: Mitsuba {args.spp} spp / hairjax cone {c['rate']}x{c['rate']}"
                      + (f" [{extra}]" if extra else "")), "time",
                     {v: mits[v]["render_s"] for v in vs}, c["seconds"]))
    head = ["metric"] + [f"Mitsuba {v}" for v in vs] + ["hairjax"] + [f"hairjax/{v}" for v in vs]
    lines = [(f"\n## {label}, {args.size}x{args.size} (median of {args.repeat}; ratio > 1: hairjax "
             "higher, which is better for rays/s and worse for seconds)"),
             "| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for name, kind, m, h in rows:
        cells = [fmt(m[v], kind) for v in vs] + [fmt(h, kind)]
        cells += ["-" if m[v] is None else f"{h / m[v]:.3f}" for v in vs]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append(f"compile / first call s: hairjax prepare {hj['build']['first_s']:.1f}, ray "
                 f"{ref['compile_s']:.1f}, cone {hj['cones'][0][1]['compile_s']:.1f}; " + ", ".join(
                     f"Mitsuba {v} first render {mits[v]['first_s']:.2f}" for v in vs))
    lines.append("a cone row is of 16x16 quality only at or above its equivalent rate on this "
                 "hair: python -m hairjax.bench.cone --set scene.transparency=0 measures it")
    lines.append(f"shadow rays per camera sample: hairjax {ref['shadow_rays'] / ref['samples']:.2f}"
                 + "".join(f", Mitsuba {v} {mits[v]['shadow_rays'] / mits[v]['rays']:.2f}"
                           for v in vs if "rays" in mits[v]))
    return lines


# ---------------------------------------------------------------- main


def run_scene(args, which, mi, dr, tmp, results):
    cfg, hair, label = scene_config(args, which, tmp)
    curves = Path(tmp) / f"{which}.txt"
    peer.write_curves(curves, hair, cfg.scene.radius_factor)
    log(f"# {label}: {hair.num_strands} strands, {hair.num_segments} segments, radius factor "
        f"{cfg.scene.radius_factor:g}")
    scene, build = hairjax_build(cfg, args.repeat)
    log(f"# hairjax prepare {build['prepare_s']:.3f} s (BVH {build['bvh_s']:.3f} s)")
    mits = mitsuba_all(args, mi, dr, curves, scene, cfg)
    ref = hairjax_render(cfg, scene, args.repeat)
    log(f"# hairjax ray {args.ref_rate}x{args.ref_rate}: {ref['seconds']:.2f} s")
    cones = []
    for extra in ["", *args.cone_set]:
        ccfg = cone_config(cfg, args.cone_rate, extra)
        cones.append((extra, {**hairjax_render(ccfg, scene, args.repeat),
                              "rate": ccfg.render.rate}))
        log(f"# hairjax cone {ccfg.render.rate}x{ccfg.render.rate} {extra}: "
            f"{cones[-1][1]['seconds']:.2f} s")
    hj = {"build": build, "ref": ref, "cones": cones}  # cones[0]: the config's own cone
    lines = ratio_table(label, mits, hj, args)
    print("\n".join(lines), flush=True)
    geo = geometry(args, mi, dr, curves, cfg, scene, hj, mits, hair)
    results.append({"scene": label, "size": args.size, "mitsuba": strip(mits),
                    "hairjax": strip(hj), "geometry": geo})


def geometry(args, mi, dr, curves, cfg, scene, hj, mits, hair):
    """Alpha of hairjax's ray and cone renders against Mitsuba at --iou-spp (renders of the
    timing runs are reused where the size and rate agree)."""
    size, rate, spp = args.iou_size, args.iou_rate, args.iou_spp
    llvm = next((v for v in args.variants if v.startswith("llvm")), args.variants[0])
    reuse = size == args.size
    cfg2, scene2 = (cfg, scene) if reuse else with_size(cfg, scene, size)
    peer.set_variant(mi, llvm)
    sc = mi.load_dict(peer.scene_dict(mi, curves, scene2.camera, cfg.lights, spp))
    if reuse and spp == args.spp and llvm in mits:
        m_ref = mits[llvm]["alpha"]
    else:
        m_ref = peer.timed_render(mi, dr, sc, spp, 0)[0]
    if reuse and rate == args.ref_rate:
        ray_a = hj["ref"]["alpha"]
    else:
        ray_a = hairjax_render(cfg2.with_render(rate=rate), scene2, 1)["alpha"]
    pairs = [(f"hairjax ray {rate}x{rate}", ray_a)]
    cr = args.cone_rate
    for cov in args.iou_cone:
        if reuse and cov == cfg.render.coverage:
            a = hj["cones"][0][1]["alpha"]
        else:
            a = hairjax_render(cfg2.with_render(method="cone", rate=cr, coverage=cov), scene2,
                               1)["alpha"]
        pairs.append((f"hairjax cone {cov} {cr}x{cr}", a))
    pairs.append((f"Mitsuba {rate * rate} spp seed 1 (noise floor)",
                  peer.timed_render(mi, dr, sc, rate * rate, 0, seed=1)[0]))
    rows = [(name, peer.coverage_stats(a, m_ref)) for name, a in pairs]
    caps = peer.cap_estimate(hair, cfg.scene.radius_factor)
    print(f"\ngeometry at {size}x{size} against Mitsuba {llvm} {spp} spp seed 0 (alpha > 0.5):")
    print("| render | IoU | mean abs alpha diff | mean alpha | mean alpha Mitsuba |")
    print("|---|---:|---:|---:|---:|")
    for name, s in rows:
        print(f"| {name} | {s['iou']:.4f} | {s['mean_abs_diff']:.4f} | {s['mean_alpha_a']:.4f} "
              f"| {s['mean_alpha_b']:.4f} |")
    for line in dropped_hair_notes(rows):
        print(line)
    print(f"spheres vs capped cylinders (world-space estimate, fraction of the tubes' side-on "
          f"area): end caps +{100 * caps['end_caps']:.3f}%, bend wedges +"
          f"{100 * caps['joints']:.4f}% (mean bend {caps['mean_bend_deg']:.2f} deg)", flush=True)
    return {"size": size, "spp": spp, "pairs": dict(rows), "caps": caps}


def dropped_hair_notes(rows):
    """A line under the geometry table for each cone rays5 row that covers under half of
    Mitsuba's mean alpha, so that a reader of a small (``--quick``) run does not take the
    paper's coverage rule for a geometry bug. ``rows``: (name, ``peer.coverage_stats``)."""
    return [f"note: {name} covers {s['mean_alpha_a']:.3f} of the image against Mitsuba's "
            f"{s['mean_alpha_b']:.3f}: the paper's coverage rule drops a hair that meets at most "
            "1 of a cone's 5 rays, so where a cone is far wider than a hair (small images) most "
            "hair is dropped; the analytic row is the geometry check there (README: Experiments, Window)"
            for name, s in rows
            if "rays5" in name and s["mean_alpha_a"] < 0.5 * s["mean_alpha_b"]]


def strip(d):
    """Drop the image arrays for the JSON record."""
    if isinstance(d, dict):
        return {k: strip(v) for k, v in d.items() if k != "alpha"}
    if isinstance(d, list | tuple):
        return [strip(v) for v in d]
    return d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="procedural scene at 32x32, IoU at the "
                    "same size (a few minutes)")
    ap.add_argument("--scenes", nargs="+", choices=("straight", "procedural"))
    ap.add_argument("--procedural", default="straight", help="procedural groom name")
    ap.add_argument("--procedural-scale", type=float, default=None, help="strand fraction "
                    "(0.1; quick 0.05)")
    ap.add_argument("--size", type=int, help="timing image width = height (256; quick 32)")
    ap.add_argument("--iou-size", type=int, help="geometry check size (512; quick = --size)")
    ap.add_argument("--iou-rate", type=int, help="hairjax ray rate of the geometry check "
                    "(4; quick = --ref-rate); the noise floor is Mitsuba at rate^2 spp")
    ap.add_argument("--iou-spp", type=int, default=256, help="Mitsuba spp of the geometry "
                    "check's reference alpha (256)")
    ap.add_argument("--iou-cone", nargs="*", choices=("rays5", "analytic"), help="cone coverage "
                    "modes in the geometry check (rays5 analytic). At --quick's 32x32 a cone is far "
                    "wider than a hair, so rays5 under the paper's coverage rule (a hair on at most "
                    "1 of the 5 rays is dropped) misses most of the hair: analytic is the check")
    ap.add_argument("--ref-rate", type=int, help="hairjax stochastic reference rate actually "
                    "rendered (16 = measured; less: the 16x16 time is estimated; default 4, "
                    "quick 16)")
    ap.add_argument("--cone-rate", type=int, default=2, help="cone tracer rate (2)")
    ap.add_argument("--cone-set", action="append", default=[], metavar="KEY=VALUE,...",
                    help="an extra cone row with these render settings, e.g. 'coverage=analytic,"
                    "shadows=volume', or 'rate=4,...' for another rate (repeatable)")
    ap.add_argument("--bvh", default="aabb", choices=("aabb", "hybrid"),
                    help="hairjax's BVH for both scenes (aabb: its faster one, the config default)")
    ap.add_argument("--spp", type=int, default=256, help="Mitsuba samples per pixel (256)")
    ap.add_argument("--repeat", type=int, default=3, help="median of this many runs (3)")
    ap.add_argument("--variants", nargs="+", default=["llvm_ad_rgb", "scalar_rgb"])
    ap.add_argument("--json", type=Path, help="write the numbers here")
    args = ap.parse_args(argv)
    q = args.quick
    args.scenes = args.scenes or (["procedural"] if q else ["straight", "procedural"])
    args.procedural_scale = args.procedural_scale or (0.05 if q else 0.1)
    args.size = args.size or (32 if q else 256)
    args.ref_rate = args.ref_rate or (16 if q else 4)
    args.iou_size = args.iou_size or (args.size if q else 512)
    args.iou_rate = args.iou_rate or (args.ref_rate if q else 4)
    if args.iou_cone is None:
        args.iou_cone = ["rays5", "analytic"]
    try:  # a bad --cone-set fails now, not after the Mitsuba renders
        for extra in args.cone_set:
            cone_config(config_from_dict({}), args.cone_rate, extra)
    except HairjaxError as e:
        print(f"bench_peer: {e}", file=sys.stderr)
        return 2
    try:
        mi, dr = peer.import_mitsuba()
        if any(v.startswith("llvm") for v in args.variants) and not peer.find_libllvm() \
                and not os.environ.get(peer.LLVM_ENV):
            raise peer.PeerMissing("llvm_ad_rgb needs libLLVM >= 19 (apt-get install libllvm19, "
                                   "or set DRJIT_LIBLLVM_PATH), or use --variants scalar_rgb")
    except peer.PeerMissing as e:
        print(f"bench_peer: {e}", file=sys.stderr)
        return 2
    host_devices()
    import jax

    print(f"# bench_peer {'quick' if q else 'full'}: mitsuba {mi.__version__}, jax "
          f"{jax.__version__} on {jax.device_count()} {jax.default_backend()} device(s), "
          f"{os.cpu_count()} CPUs; opaque hair on both; {args.variants}; hairjax bvh "
          f"{args.bvh}", flush=True)
    results = []
    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="bench_peer_") as tmp:
            for which in args.scenes:
                run_scene(args, which, mi, dr, tmp, results)
                if args.json:  # after every scene, so a long run keeps what it measured
                    args.json.write_text(json.dumps({"args": {k: str(v) for k, v in
                                                              vars(args).items()},
                                                     "results": results}, indent=1))
    except HairjaxError as e:
        print(f"bench_peer: {e}", file=sys.stderr)
        return 2
    print(f"\n# total wall {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
