"""How fast can this BVH walk go as native code? A ceiling for issue 8's primary-ray target.

    python experiments/ceiling_native_walk.py                  # opaque straight.hair, 256x256, 4x4
    python experiments/ceiling_native_walk.py --scene groom    # bench_peer's groom (scale 0.1)
    python experiments/ceiling_native_walk.py --quick          # a small groom, 64x64, 2x2

Issue 8 asks for hairjax's primary-ray throughput at >= 0.5x Mitsuba's. This measures what the
same algorithm reaches when it is not run as XLA loops over lanes: the nearest-hit walk over
the renderer's own tree (``render.bvh = "aabb"``: the threaded layout, near-first order) with the
renderer's ray/cylinder test, compiled as scalar code by numba on all cores, on the same
jittered camera rays. Two walks:

* threaded: the renderer's stackless walk, node by node in layout order (box hit: i + 1; miss:
  ``skip[i]``), the cut-off the nearest hit so far;
* ordered: a 64-entry stack (``STACK``), both children's boxes tested and the nearer entered
  first (node i's children are i + 1 and ``skip[i + 1]`` in the threaded layout), popped
  entries culled by the nearest hit. An overflowing stack is counted and reported, never
  dropped silently.

Both are checked against hairjax's own walk here (the share of rays with the same nearest
segment) and against the float64 oracle in ``tests/test_native_walk.py``. Beside them, in the
same process: hairjax's trace pass (the renderer's rays/s: ``render``'s ``rays_per_second``,
the K closest fragments per ray on all host devices) and, with the ``peer`` extra, Mitsuba 3's
``ray_intersect_preliminary`` on its own jittered camera rays (``hairjax.peer``, as
``bench_peer.py``). Medians of ``--repeat`` runs after a warm-up.

Needs numba (``pip install -e ".[test]"`` brings it); numba is used by this benchmark and its
test only, never by the renderer.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count()}")
ROOT = Path(__file__).resolve().parents[1]

import jax
import jax.numpy as jnp
import numba as nb
import numpy as np

from hairjax.camera import tile_rays
from hairjax.config import config_from_dict, data_dir, load_config

STACK = 64
FAR = np.float32(3.0e38)
EPS32 = 2.0**-24
GAMMA3 = np.float32(3 * EPS32 / (1 - 3 * EPS32))  # the slab test's slack (geometry/aabb.py)
RIM = np.float32(1e-6)  # geometry/cylinder.py's RIM_TOL


@nb.njit(inline="always")
def _inv(d):
    """geometry/aabb.py's safe_inv: |d| < 1e-20 becomes +-1e-20 (zero: +)."""
    if abs(d) < 1e-20:
        return np.float32(1.0) / (np.float32(-1e-20) if d < 0 else np.float32(1e-20))
    return np.float32(1.0) / d


@nb.njit(inline="always")
def _box(o, inv, lo, hi, j, tcut):
    """The renderer's slab test of node j to ``tcut``: (hit, t_enter)."""
    tn = np.float32(0.0)
    tf = FAR
    for a in range(3):
        t0 = (lo[j, a] - o[a]) * inv[a]
        t1 = (hi[j, a] - o[a]) * inv[a]
        tn = max(tn, min(t0, t1))
        tf = min(tf, max(t0, t1))
    tf = min(tf + 2 * GAMMA3 * abs(tf), tcut)
    return tn <= tf, tn


@nb.njit(inline="always")
def _cylinder(o, d, a, b, r, tmax):
    """Nearest t in [0, tmax] of the capped cylinder a-b of radius r (geometry/cylinder.py's
    formulation: origin shifted to the point nearest a, factored discriminant), or -1.
    Scalars throughout: numba would allocate a temporary for every small-array expression."""
    w0, w1, w2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    length = np.float32(np.sqrt(w0 * w0 + w1 * w1 + w2 * w2))
    if length <= 0 or r <= 0:
        return np.float32(-1.0)
    w0, w1, w2 = w0 / length, w1 / length, w2 / length
    d0, d1, d2 = d[0], d[1], d[2]
    f0, f1, f2 = a[0] - o[0], a[1] - o[1], a[2] - o[2]
    s = f0 * d0 + f1 * d1 + f2 * d2
    q0, q1, q2 = s * d0 - f0, s * d1 - f1, s * d2 - f2
    c0, c1, c2 = d1 * w2 - d2 * w1, d2 * w0 - d0 * w2, d0 * w1 - d1 * w0
    m0, m1, m2 = q1 * w2 - q2 * w1, q2 * w0 - q0 * w2, q0 * w1 - q1 * w0
    a2 = c0 * c0 + c1 * c1 + c2 * c2
    b2 = m0 * c0 + m1 * c1 + m2 * c2
    ml = np.float32(np.sqrt(m0 * m0 + m1 * m1 + m2 * m2))
    c2q = (ml - r) * (ml + r)
    qw = q0 * w0 + q1 * w1 + q2 * w2
    dw = d0 * w0 + d1 * w1 + d2 * w2
    tol = RIM * length
    best = np.float32(np.inf)
    if a2 > 0:
        h = abs(q0 * c0 + q1 * c1 + q2 * c2) / np.float32(np.sqrt(a2))
        if h <= r:
            sq = np.float32(np.sqrt(a2 * max((r - h) * (r + h), np.float32(0.0))))
            qq = -(b2 + (sq if b2 >= 0 else -sq))
            ta = qq / a2
            tb = c2q / qq if qq != 0 else ta
            for tp in (ta, tb):
                z = qw + tp * dw
                t = s + tp
                if -tol <= z <= length + tol and 0 <= t <= tmax and t < best:
                    best = t
    if dw != 0:
        r2 = r * r * (np.float32(1.0) + 2 * RIM)
        for zc in (np.float32(0.0), length):
            tp = (zc - qw) / dw
            e0, e1, e2 = m0 + tp * c0, m1 + tp * c1, m2 + tp * c2
            t = s + tp
            if e0 * e0 + e1 * e1 + e2 * e2 <= r2 and 0 <= t <= tmax and t < best:
                best = t
    return best if best < np.inf else np.float32(-1.0)


@nb.njit(parallel=True)
def threaded_walk(o, d, lo, hi, skip, prim, p0, p1, rad):
    """Nearest hit of rays ``o, d`` [R, 3]: (t [R] (FAR: none), segment [R] (-1), visits [R])."""
    n_rays, n = d.shape[0], skip.shape[0]
    out_t = np.full(n_rays, FAR, np.float32)
    out_p = np.full(n_rays, -1, np.int32)
    out_v = np.zeros(n_rays, np.int32)
    for r in nb.prange(n_rays):
        oo, dd = o[r], d[r]
        inv = np.array([_inv(dd[0]), _inv(dd[1]), _inv(dd[2])], np.float32)
        tcut, hit, i, visits = FAR, -1, 0, 0
        while i < n:
            visits += 1
            box, _ = _box(oo, inv, lo, hi, i, tcut)
            if box:
                p = prim[i]
                if p >= 0:
                    t = _cylinder(oo, dd, p0[p], p1[p], rad[p], tcut)
                    if t >= 0:
                        tcut, hit = t, p
                i += 1
            else:
                i = skip[i]
        out_t[r], out_p[r], out_v[r] = tcut, hit, visits
    return out_t, out_p, out_v


@nb.njit(parallel=True)
def ordered_walk(o, d, lo, hi, skip, prim, p0, p1, rad, stack_size=STACK):
    """``threaded_walk`` with a stack of ``stack_size``, nearer child first: (t, segment, box
    tests, overflow: far children dropped because the stack was full, per ray)."""
    n_rays = d.shape[0]
    out_t = np.full(n_rays, FAR, np.float32)
    out_p = np.full(n_rays, -1, np.int32)
    out_v = np.zeros(n_rays, np.int32)
    out_o = np.zeros(n_rays, np.int32)
    for r in nb.prange(n_rays):
        oo, dd = o[r], d[r]
        inv = np.array([_inv(dd[0]), _inv(dd[1]), _inv(dd[2])], np.float32)
        stack = np.empty(stack_size, np.int32)
        enter = np.empty(stack_size, np.float32)
        tcut, hit, sp, overflow = FAR, -1, 0, 0
        box, _ = _box(oo, inv, lo, hi, 0, tcut)
        tests = 1
        node = 0 if box else -1
        while node >= 0:
            p = prim[node]
            if p >= 0:
                t = _cylinder(oo, dd, p0[p], p1[p], rad[p], tcut)
                if t >= 0:
                    tcut, hit = t, p
                node = -1
            else:
                a = node + 1
                b = skip[a]
                ha, ta = _box(oo, inv, lo, hi, a, tcut)
                hb, tb = _box(oo, inv, lo, hi, b, tcut)
                tests += 2
                node = -1
                if ha and hb:
                    if tb < ta:
                        a, b, ta, tb = b, a, tb, ta
                    if sp < stack_size:
                        stack[sp], enter[sp] = b, tb
                        sp += 1
                    else:
                        overflow += 1
                    node = a
                elif ha:
                    node = a
                elif hb:
                    node = b
            while node < 0 and sp > 0:
                sp -= 1
                if enter[sp] <= tcut:
                    node = stack[sp]
        out_t[r], out_p[r], out_v[r], out_o[r] = tcut, hit, tests, overflow
    return out_t, out_p, out_v, out_o


def hairjax_nearest(scene, o, d):
    """[R] the nearest segment hairjax's closest-k walk finds on these rays (-1: none)."""
    from hairjax.traverse.closest import closest_kernel
    from hairjax.traverse.pool import run_pool

    n = d.shape[0]

    def walk(tree, prims, o, d):
        return run_pool(closest_kernel(tree, prims, o, d), n, n)[0]["frag_prim"][:, 0]

    return np.asarray(jax.jit(walk)(scene.tree, scene.prims, jnp.asarray(o), jnp.asarray(d)))


def tree_arrays(scene):
    """The AABB tree's and the segments' arrays, host side, for the walks."""
    t, p = scene.tree, scene.prims
    if t.hybrid:
        raise SystemExit("ceiling_native_walk: needs the AABB tree (render.bvh = \"aabb\")")
    return [np.ascontiguousarray(np.asarray(a)) for a in (t.lo, t.hi, t.skip, t.prim, p.p0,
                                                            p.p1, p.radius)]


def camera_rays(scene, per_side, seed=0):
    """Origins and directions [R, 3] of per_side x per_side jittered rays per pixel (the
    renderer's ``tile_rays``)."""
    cam = scene.camera
    ids = np.arange(cam.width * cam.height)
    px, py = (jnp.asarray(a, jnp.int32) for a in (ids % cam.width, ids // cam.width))
    origin, dirs = jax.jit(lambda x, y: tile_rays(cam, x, y, per_side, seed=seed))(px, py)
    d = np.ascontiguousarray(np.asarray(dirs, np.float32).reshape(-1, 3))
    o = np.ascontiguousarray(np.broadcast_to(np.asarray(origin, np.float32), d.shape))
    return o, d


def timed(fn, repeat):
    fn()  # numba compiles / XLA warms up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times)


def opaque_config(args, tmp):
    """(config with opaque hair in a temp .hair file, hair, label): bench_peer's scenes."""
    from hairjax import peer

    if args.scene == "groom":
        base = config_from_dict({"scene": {"procedural": "straight", "scale": args.scale}})
        label = f"procedural straight x{args.scale:g}"
    else:
        path = data_dir() / "straight.hair"
        if not path.exists():
            raise SystemExit(f"ceiling_native_walk: {path} not found (set HAIRJAX_DATA, or "
                             "--quick)")
        base = load_config(ROOT / "configs" / "scenes" / "straight_real.toml",
                           [f'scene.file="{path}"'])
        label = "straight.hair"
    cfg, hair = peer.opaque_config(base, Path(tmp) / "opaque.hair", rate=args.per_side,
                                   bvh="aabb", size=args.size)
    return cfg, hair, label


def mitsuba_rps(cfg, scene, hair, tmp, args):
    """Mitsuba llvm nearest-hit rays/s on the same view, or None (with a line) without it."""
    from hairjax import peer

    try:
        mi, dr = peer.import_mitsuba()
        peer.set_variant(mi, "llvm_ad_rgb")
    except peer.PeerMissing as e:
        print(f"# mitsuba: not measured ({e})", file=sys.stderr)
        return None
    curves = Path(tmp) / "opaque.txt"
    peer.write_curves(curves, hair, cfg.scene.radius_factor)
    sc = mi.load_dict(peer.scene_dict(mi, curves, scene.camera, cfg.lights, 1))
    res = peer.ray_throughput(mi, dr, sc, scene.camera, cfg.lights, args.per_side ** 2,
                              args.repeat)
    return res["primary_rps"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=None, help="image side (256; quick 64)")
    ap.add_argument("--per-side", type=int, default=None, help="rays per pixel side (4; quick 2)")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs per row (median)")
    ap.add_argument("--scene", choices=("straight", "groom"), default="straight",
                    help="straight.hair, or the procedural straight groom (bench_peer's)")
    ap.add_argument("--scale", type=float, default=None, help="the groom's scale (0.1; quick 0.05)")
    ap.add_argument("--quick", action="store_true", help="a small groom at 64x64 (seconds)")
    ap.add_argument("--no-peer", action="store_true", help="skip Mitsuba")
    args = ap.parse_args(argv)
    args.size = args.size or (64 if args.quick else 256)
    args.per_side = args.per_side or (2 if args.quick else 4)
    args.scene = "groom" if args.quick else args.scene
    args.scale = args.scale or (0.05 if args.quick else 0.1)
    if args.size < 1 or args.per_side < 1 or args.repeat < 1:
        print("ceiling_native_walk: --size, --per-side and --repeat must be >= 1",
              file=sys.stderr)
        return 2
    if not 0 < args.scale <= 1:
        print(f"ceiling_native_walk: --scale {args.scale:g}: must be in (0, 1]", file=sys.stderr)
        return 2
    from hairjax.render import driver

    with tempfile.TemporaryDirectory(prefix="hairjax-ceiling-") as tmp:
        cfg, hair, label = opaque_config(args, tmp)
        scene = driver.prepare(cfg)
        arrays = tree_arrays(scene)
        o, d = camera_rays(scene, args.per_side)
        n = d.shape[0]
        rows = {}
        (_, jp, jv), s = timed(lambda: threaded_walk(o, d, *arrays), args.repeat)
        rows["numba threaded walk (the renderer's order)"] = (n / s, jv.mean())
        (_, kp, kv, ko), s = timed(lambda: ordered_walk(o, d, *arrays), args.repeat)
        rows["numba ordered walk (stack, nearer child first)"] = (n / s, kv.mean())
        runs = [driver.render(cfg, scene) for _ in range(args.repeat + 1)][1:]
        hj = statistics.median(r["rays_per_second"] for r in runs)
        rows["hairjax trace pass (K closest, lane pool)"] = (
            hj, runs[0]["counters"]["node_tests_per_pixel"] / args.per_side ** 2)
        near = hairjax_nearest(scene, o, d)
        peer_rps = None if args.no_peer else mitsuba_rps(cfg, scene, hair, tmp, args)
    same = float(np.mean(jp == kp))
    print(f"# ceiling_native_walk: {label}, {args.size}x{args.size}, {args.per_side}x"
          f"{args.per_side} jittered rays per pixel ({n} rays), opaque, AABB tree "
          f"({scene.bvh['nodes']} nodes); {nb.get_num_threads()} numba threads, "
          f"{len(jax.devices())} host devices; medians of {args.repeat}")
    print(f"{'walk':50s} {'M rays/s':>9s} {'nodes/ray':>10s} {'vs Mitsuba':>11s}")
    for name, (rps, visits) in rows.items():
        ratio = f"{rps / peer_rps:.3f}x" if peer_rps else "-"
        print(f"{name:50s} {rps / 1e6:9.3f} {visits:10.2f} {ratio:>11s}")
    if peer_rps:
        print(f"{'Mitsuba llvm ray_intersect_preliminary':50s} {peer_rps / 1e6:9.3f} "
              f"{'-':>10s} {'1.000x':>11s}")
    print(f"# same nearest segment as hairjax's walk: threaded {np.mean(near == jp):.5f}, "
          f"ordered {np.mean(near == kp):.5f}; the two numba walks agree for {same:.5f} of "
          f"the rays; "
          f"ordered-walk stack overflows: {int(ko.sum())}; hit fraction {np.mean(jp >= 0):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
