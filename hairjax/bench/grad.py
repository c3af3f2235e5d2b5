"""Time and memory of the gradient path against the forward render alone.

    python -m hairjax.bench.grad                       # the default job and straight.hair
    python -m hairjax.bench.grad --jobs default --repeat 3
    python -m hairjax.bench.grad --quick               # a tiny groom at 32x32 (seconds)

Per job, in one process and after compiling (medians over ``--repeat`` runs): the render
(``renderer.driver.render``: trace, shadow rays, shading), the recorded walk
(``Differentiable.retrace``: the same trace and shadow rays, plus the host's compaction), the
gradient path's image ``f(params)``, and ``jax.value_and_grad`` of a mean-squared loss of it,
with and without ``jax.checkpoint``. Memory: XLA's own figure for the compiled gradient-path
programs (arguments + temporaries + outputs, ``compiled.memory_analysis()``), and the peak
resident memory of a fresh process doing the render alone against one doing the walk and
value-and-grad. Writes ``experiments/results/bench/grad.md`` (``--out`` moves it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from hairjax.bench import ROOT, parse_jobs
from hairjax.errors import HairjaxError

JOBS = {
    "default": ("configs/default.toml", []),
    # the scene file renders at 4x4 (4x the default job's samples per pixel); at 2x2, as the
    # default job, the two compare per fragment
    "straight.hair": ("configs/scenes/straight_real.toml",
                      ["image.width=256", "image.height=256", "render.rate=2"]),
    "quick": ("configs/default.toml", ["scene.scale=0.02", "image.width=32",
                                       "image.height=32"]),
}


def _config(job):
    from hairjax.config import load_config
    from hairjax.diff import gradient_config

    path, sets = JOBS[job]
    return gradient_config(load_config(ROOT / path, sets))


def _median_time(fn, repeat):
    import jax

    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _program_bytes(fn, *args) -> int:
    import jax

    m = jax.jit(fn).lower(*args).compile().memory_analysis()
    return int(m.argument_size_in_bytes + m.temp_size_in_bytes + m.output_size_in_bytes)


def measure(job: str, repeat: int) -> dict:
    import jax
    import jax.numpy as jnp

    from hairjax.diff import differentiable
    from hairjax.diff.image import render_image
    from hairjax.renderer.driver import render

    cfg = _config(job)
    render(cfg)  # compile
    t_render = _median_time(lambda: render(cfg).image, repeat)
    f, params = differentiable(cfg)
    t_record = _median_time(lambda: f.retrace(params).record.frag_t, repeat)
    target = jnp.zeros((cfg.image.height, cfg.image.width, 3), jnp.float32)
    out = {"job": job, "pixels": cfg.image.width * cfg.image.height,
           "rate": cfg.render.rate, "fragments": f.record.fragments,
           "render_s": t_render, "record_s": t_record}
    for ck in (True, False):
        image = lambda p, ck=ck: render_image(p, f.consts, f.record, checkpoint=ck)
        loss = lambda p, image=image: jnp.mean((image(p) - target) ** 2)
        fwd, vg = jax.jit(image), jax.jit(jax.value_and_grad(loss))
        jax.block_until_ready(fwd(params))
        jax.block_until_ready(vg(params))
        tag = "ckpt" if ck else "plain"
        out[f"image_s_{tag}"] = _median_time(lambda fwd=fwd: fwd(params), repeat)
        out[f"vg_s_{tag}"] = _median_time(lambda vg=vg: vg(params), repeat)
        out[f"image_bytes_{tag}"] = _program_bytes(image, params)
        out[f"vg_bytes_{tag}"] = _program_bytes(jax.value_and_grad(loss), params)
    return out


def peak_rss(job: str, what: str) -> float:
    """Peak resident MiB of a fresh process that renders (``render``) or records and takes
    value-and-grad (``grad``)."""
    code = (
        "import resource, jax, jax.numpy as jnp\n"
        "from hairjax.bench.grad import _config\n"
        f"cfg = _config({job!r})\n"
        + ("from hairjax.renderer.driver import render\nrender(cfg)\n" if what == "render" else
           "from hairjax.diff import differentiable\n"
           "f, p = differentiable(cfg)\n"
           "jax.block_until_ready(jax.value_and_grad(lambda q: jnp.mean(f(q) ** 2))(p))\n")
        + "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    return float(res.stdout.split()[-1])


def to_markdown(rows, command) -> str:
    lines = [
        "# The gradient path: time and memory against the forward render",
        "",
        f"`{command}` (wall times, medians). The",
        "render is `hairjax render`'s passes (trace, shadow rays, shading); the walk is the same",
        "trace and shadow rays recorded for the gradient path; `f` the gradient path's image from",
        "the record; value-and-grad a mean-squared loss of it. Ratios: value-and-grad over `f`",
        "(backward + forward over forward, the goal <= 4, i.e. backward <= 3x forward) and over",
        "the render. Memory: XLA's figure for the compiled program (arguments, temporaries,",
        "outputs), and the peak resident memory of a fresh process that renders, and of one that",
        "records the walk and takes value-and-grad (where the two are equal, that figure does not",
        "separate them: both peak in work they share). \"checkpoint\": the fragments' coverage and",
        "shading in chunks of 16,384 under `lax.map`, each rematerialised in the reverse pass",
        "(`render_image(checkpoint=True)`).",
        "",
        ("| job | fragments | render s | walk s | f s | value-and-grad s | vg / f | vg / render "
         "| f MiB | vg MiB | vg / f memory | peak RSS render / grad MiB |"),
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    mib = lambda b: b / 2**20
    for r in rows:
        for tag, label in (("ckpt", "checkpoint"), ("plain", "no checkpoint")):
            lines.append(
                f"| {r['job']} ({label}) | {r['fragments']:,} | {r['render_s']:.2f} | "
                f"{r['record_s']:.2f} | {r[f'image_s_{tag}']:.3f} | {r[f'vg_s_{tag}']:.3f} | "
                f"{r[f'vg_s_{tag}'] / r[f'image_s_{tag}']:.2f} | "
                f"{r[f'vg_s_{tag}'] / r['render_s']:.2f} | {mib(r[f'image_bytes_{tag}']):.0f} | "
                f"{mib(r[f'vg_bytes_{tag}']):.0f} | "
                f"{r[f'vg_bytes_{tag}'] / r[f'image_bytes_{tag}']:.2f} | "
                f"{r['rss_render']:.0f} / {r['rss_grad']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hairjax.bench.grad", description=__doc__)
    ap.add_argument("--jobs", default="default,straight.hair",
                    help="comma-separated: " + ", ".join(JOBS))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="the quick job, one repeat")
    ap.add_argument("--out", default=str(ROOT / "experiments/results/bench/grad.md"))
    args = ap.parse_args(argv)
    try:
        jobs = ["quick"] if args.quick else parse_jobs(args.jobs, JOBS)
    except HairjaxError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    repeat = 1 if args.quick else args.repeat
    rows = []
    for job in jobs:
        r = measure(job, repeat)
        r["rss_render"], r["rss_grad"] = peak_rss(job, "render"), peak_rss(job, "grad")
        rows.append(r)
        print(json.dumps(r))
    command = "python -m hairjax.bench.grad" + (" --quick" if args.quick else
                                                 f" --jobs {args.jobs} --repeat {repeat}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(to_markdown(rows, command))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
