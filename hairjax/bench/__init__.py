"""The benchmarks users run, one module each: ``python -m hairjax.bench.<name> --help``.

    bvh             BVH build time per phase, and its SAH cost, per scene
    cone            cone tracer vs the stochastic reference: time, RMS, equivalent rate
    cone_budget     the cone's error budget: each approximation swapped for its exact one
    equal_error     cones against stochastic rays at equal error, whole-frame times
    extremes_report every extreme case of the oracle suite, with its largest error
    first_render    ``hairjax render`` timed in fresh processes, cold and warm XLA cache
    frame_time      the whole-frame time estimate of the tables against every pixel rendered
    gpu_check       a short GPU run of the paper's scenes (timings and status per job)
    peer            hairjax vs Mitsuba 3 on the same hair, camera and lights
    profile_passes  exclusive XLA op times of each render pass, from profiler events
    render          render time per pass and BVH variant on straight.hair
    scenes          procedural groom generation time per scene
    shadow_maps     shadow rays vs uniform and adaptive shadow maps: RMS, transmittance time
    shadow_visits   where a shadow ray's node visits go, by tree depth and leaf box
    shadow_walk     the shadow-ray walk with and without its leaf AABB gate, per scene
    shadows         deep-opacity shadows vs shadow rays: time and RMS
    tile_padding    a render in the shared tile of its method's top rate vs its own tiles
    windows         a window sample's error estimate against the whole frame's

Each ``main(argv)`` returns an exit status (2 and a one-line message for bad input). Importing
a module has no side effects: XLA's host device count is asked for in ``main`` (``host_devices``).
The benchmarks read the checkout's ``configs/`` (``ROOT``), so run them from a source checkout.
"""

from __future__ import annotations

import os
from pathlib import Path

from hairjax.provenance import git_commit  # imported now: the commit the benchmark starts from

# The checkout: configs/ and experiments/results/ live beside the package.
ROOT = Path(__file__).resolve().parents[2]


def _jax_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started and started())


def host_devices() -> None:
    """Ask XLA for one host device per CPU core, as the CLI does (the renderer splits a tile
    over the devices). A user's own XLA_FLAGS device count, or HAIRJAX_DEVICES, wins; once jax
    has started its backends the count is fixed and this does nothing."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags or _jax_started():
        return
    count = os.environ.get("HAIRJAX_DEVICES") or str(os.cpu_count() or 1)
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


def parse_jobs(text: str, known, flag: str = "--jobs", noun: str = "job") -> list[str]:
    """``flag`` "a,b" -> ["a", "b"]; a ConfigError naming the first unknown ``noun`` (or an
    empty list) and the known ones."""
    from hairjax.errors import ConfigError

    names = [j.strip() for j in text.split(",") if j.strip()]
    bad = [j for j in names if j not in known]
    if bad or not names:
        raise ConfigError(f"{flag}: unknown {noun} {bad[0] if bad else text!r} "
                          f"(known: {', '.join(known)})")
    return names


def result_header(name: str, argv, **fields) -> dict:
    """The fields every benchmark's result starts with: the command that made it (``python -m
    hairjax.bench.NAME`` and its arguments), the git commit the process started from
    (``hairjax.provenance``, read when the benchmark started), the date and the device count."""
    import sys
    import time

    import jax

    args = argv if argv is not None else sys.argv[1:]
    return {"command": f"python -m hairjax.bench.{name} " + " ".join(args),
            "commit": git_commit(), "date": time.strftime("%Y-%m-%d %H:%M"),
            "devices": len(jax.devices()), **fields}


def repo_path(path) -> str:
    """``path`` relative to the checkout (posix), or its file name outside it: results name no
    machine's folders."""
    p = Path(path).resolve()
    return p.relative_to(ROOT).as_posix() if p.is_relative_to(ROOT) else p.name


def publish(result: dict, md: str, md_path=None, json_path=None) -> None:
    """Print a benchmark's markdown and write it and its result's JSON where asked."""
    import json

    print(md)
    if md_path:
        Path(md_path).write_text(md)
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=1, default=str))


def log_stderr(msg: str) -> None:
    """A benchmark's progress line, on stderr (stdout holds its markdown)."""
    import sys

    print(msg, file=sys.stderr, flush=True)


def parse_rates(text: str, flag: str, max_rate: int) -> list[int]:
    """``"1,2"`` -> [1, 2]; ConfigError (one line, naming ``flag``) unless each is an integer in
    1..``max_rate``."""
    from hairjax.errors import ConfigError

    try:
        rates = [int(r) for r in text.split(",")]
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: comma-separated integers") from None
    if not rates or min(rates) < 1 or max(rates) > max_rate:
        raise ConfigError(f"{flag} {text!r}: each in 1..{max_rate}")
    return rates


def window_spec(spec_path, preset: str, scenes_text: str, rates_text: str, *, quick: bool,
                quick_rates: str, max_rate: int):
    """``(spec, preset, scenes, rates, frame_samples)`` of a benchmark on a table's window sample:
    the spec at ``preset`` (the ci one with ``quick``, all its scenes and ``quick_rates``),
    ``--scenes`` and ``--rates`` parsed. ConfigError (one line) for an unknown scene, a rate
    outside 1..``max_rate`` or a preset without windows."""
    from hairjax.errors import ConfigError
    from hairjax.experiments import frame_time
    from hairjax.experiments.spec import load_spec

    preset = "ci" if quick else preset
    spec = load_spec(spec_path, preset)
    scenes = spec.scenes if quick else parse_jobs(scenes_text, spec.scenes, "--scenes", "scene")
    rates = parse_rates(quick_rates if quick else rates_text, "--rates", max_rate)
    if not spec.windows:
        raise ConfigError(f"{spec_path} preset {preset}: no window sample (windows = 0)")
    return spec, preset, scenes, rates, spec.frame_samples or frame_time.MIN_SAMPLES


def window_errors(ref, image, wins) -> dict:
    """RMS, SSIM and FLIP (``experiments.metrics.error_metrics``) of a render's ``image`` over
    the window sample ``wins``, as its mosaic, against the reference mosaic ``ref``."""
    from hairjax.experiments.metrics import error_metrics

    return error_metrics(ref, wins.mosaic(image), wins)


def window_args(doc: str, spec, scenes: str, rates: str, quick_help: str):
    """The argument parser a window-sample benchmark starts from: --spec, --preset, --scenes,
    --rates, --cache (the references' render cache), --quick, --md and --json."""
    import argparse

    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--spec", default=str(spec))
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--scenes", default=scenes)
    ap.add_argument("--rates", default=rates)
    ap.add_argument("--cache", default=None, help="render cache for the references (default: "
                    "a temporary folder)")
    ap.add_argument("--quick", action="store_true", help=quick_help)
    ap.add_argument("--md", default=None)
    ap.add_argument("--json", default=None)
    return ap


def windows_runner(spec, cache, log):
    """A context manager: the experiments ``Runner`` of ``spec`` over the render cache
    ``cache`` (a temporary folder when None), after asking XLA for one host device per core."""
    import contextlib
    import tempfile

    from hairjax.experiments.cache import RenderCache
    from hairjax.experiments.runner import Runner

    @contextlib.contextmanager
    def opened():
        host_devices()
        with tempfile.TemporaryDirectory() as tmp:
            yield Runner(spec, RenderCache(Path(cache or tmp)), log=log)

    return opened()
