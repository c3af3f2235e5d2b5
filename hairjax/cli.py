"""The ``hairjax`` command line.

Each subcommand is one ``Command`` in ``COMMANDS``: a name, a help line, a function that adds
its arguments to its parser and a function that runs it and returns the exit code. Adding
``bvh``, ``render`` or ``experiment`` means writing those two functions and one table entry;
``main`` needs no change. Run functions import what they need lazily, so ``hairjax info`` does
not pay for importing jax.

Every ``HairjaxError`` becomes one line ``hairjax: error: <message>`` on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hairjax import runtime
from hairjax.cluster import command as cluster_command
from hairjax.errors import ConfigError, HairjaxError

__all__ = ["COMMANDS", "Command", "main"]


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _source_config(source: str, scale: float | None, seed: int | None, sets=(),
                   label: str = "hairjax info"):
    """(Config, kind) for a procedural scene name, a .hair file or a .toml config; ``sets``
    are ``--set key=value`` overrides, applied before ``--scale`` / ``--seed``."""
    from hairjax.config import config_from_dict, load_config, procedural_names

    overrides = list(sets)
    overrides += [f"scene.scale={scale!r}"] if scale is not None else []
    overrides += [f"scene.seed={seed!r}"] if seed is not None else []
    if source.endswith(".toml"):
        return load_config(source, overrides), "config"
    if source in procedural_names() and not Path(source).exists():
        raw = {"name": source, "scene": {"procedural": source}}
        return config_from_dict(raw, overrides, label), "procedural"
    if Path(source).exists() or source.endswith(".hair"):
        raw = {"name": Path(source).stem, "scene": {"file": source}}
        return config_from_dict(raw, overrides, label), "file"
    names = ", ".join(procedural_names())
    raise HairjaxError(f"{source}: neither a file nor a procedural scene ({names})")


def _describe(source: str, kind: str, scene) -> dict:
    where = {"procedural": scene.procedural} if scene.file is None else {"file": str(scene.path())}
    return {"source": source, "kind": kind, **where, "scale": scene.scale, "seed": scene.seed}


def _load_source(source: str, scale: float | None, seed: int | None):
    """(Hair, description dict) for a procedural scene name, a .hair file or a .toml config."""
    from hairjax.scene import load_hair

    config, kind = _source_config(source, scale, seed)
    return load_hair(config.scene), _describe(source, kind, config.scene)


def _info_record(hair, desc: dict) -> dict:
    lo, hi = hair.bounds()
    nbytes = hair.nbytes()
    arrays = {}
    for name in ("points", "thickness", "transparency", "colors"):
        a = getattr(hair, name)
        if a is not None:
            arrays[name] = {"present": True, "dtype": str(a.dtype), "shape": list(a.shape),
                            "bytes": int(a.nbytes)}
        else:
            default = {"thickness": hair.default_thickness, "colors": list(hair.default_color),
                       "transparency": hair.default_transparency}[name]
            arrays[name] = {"present": False, "default": default}
    arrays["strand_offsets"] = {"present": True, "dtype": str(hair.strand_offsets.dtype),
                                "shape": list(hair.strand_offsets.shape),
                                "bytes": int(hair.strand_offsets.nbytes)}
    per = hair.points_per_strand
    return {
        **desc,
        "strands": hair.num_strands,
        "points": hair.num_points,
        "segments": hair.num_segments,
        "points_per_strand": {"min": int(per.min()), "max": int(per.max())} if per.size else None,
        "bbox": {"lo": [float(x) for x in lo], "hi": [float(x) for x in hi]},
        "arrays": arrays,
        "bytes": int(sum(nbytes.values())),
        "info": hair.info,
    }


def _mib(n: int) -> str:
    return f"{n / 2**20:.2f} MiB" if n >= 2**20 else f"{n / 2**10:.1f} KiB"


def _configure_info(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="SCENE_OR_FILE",
                   help="a procedural scene name, a .hair file, or a .toml config (its scene)")
    p.add_argument("--scale", type=float, help="fraction of strands (overrides the config's)")
    p.add_argument("--seed", type=int, help="scene seed (overrides the config's)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _run_info(args: argparse.Namespace) -> int:
    hair, desc = _load_source(args.source, args.scale, args.seed)
    rec = _info_record(hair, desc)
    if args.json:
        print(json.dumps(rec))
        return 0
    what = rec.get("file") or f"procedural {rec.get('procedural')}"
    lo, hi = rec["bbox"]["lo"], rec["bbox"]["hi"]
    lines = [
        f"{args.source}: {what} (scale {rec['scale']:g}, seed {rec['seed']})",
        f"  strands   {rec['strands']:,}",
        f"  points    {rec['points']:,}",
        f"  segments  {rec['segments']:,}",
        "  bbox      [" + ", ".join(f"{x:.4g}" for x in lo) + "] .. ["
        + ", ".join(f"{x:.4g}" for x in hi) + "]",
    ]
    for name, a in rec["arrays"].items():
        if a["present"]:
            lines.append(f"  {name:<14} {a['dtype']} {tuple(a['shape'])}  {_mib(a['bytes'])}")
        else:
            d = a["default"]
            d = "(" + ", ".join(f"{x:.6g}" for x in d) + ")" if isinstance(d, list) else f"{d:.6g}"
            lines.append(f"  {name:<14} absent, default {d}")
    lines.append(f"  memory    {_mib(rec['bytes'])}")
    if rec["info"]:
        lines.append(f"  info      {rec['info']}")
    print("\n".join(lines))
    return 0


_BVH_VARIANTS = ("aabb", "hybrid", "both")
_PROGRESS_SEGMENTS = 50_000  # builds at least this large report each run on stderr


def _configure_bvh(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="CONFIG_OR_SCENE",
                   help="a .toml config, a procedural scene name, or a .hair file")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (repeatable), e.g. render.trbvh_rounds=1")
    p.add_argument("--variant", help="aabb, hybrid or both (default: the config's render.bvh)")
    p.add_argument("--scale", type=float, help="fraction of strands (overrides the config's)")
    p.add_argument("--seed", type=int, help="scene seed (overrides the config's)")
    p.add_argument("--repeat", type=int, default=2,
                   help="builds to time (default 2: the first includes compilation, the rest "
                        "give the steady-state median)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _run_bvh(args: argparse.Namespace) -> int:

    if args.variant is not None and args.variant not in _BVH_VARIANTS:
        raise ConfigError(f"--variant {args.variant!r}: must be one of {', '.join(_BVH_VARIANTS)}")
    if args.repeat < 1:
        raise ConfigError(f"--repeat {args.repeat}: must be at least 1")
    config, kind = _source_config(args.source, args.scale, args.seed, args.sets, "hairjax bvh")
    from hairjax.bvh import stats
    from hairjax.hair import segments_of
    from hairjax.scene import load_hair

    desc = _describe(args.source, kind, config.scene)
    segments = segments_of(load_hair(config.scene), config.scene.radius_factor)
    if segments.count == 0:
        raise HairjaxError(f"{args.source}: the scene has no segments to build a BVH over")
    variant = args.variant or config.render.bvh
    variants = stats.VARIANTS if variant == "both" else (variant,)

    def progress(run: int, repeat: int) -> None:
        if segments.count >= _PROGRESS_SEGMENTS:
            what = "first, includes compilation" if run == 0 else "steady state"
            print(f"hairjax bvh: {segments.count:,} segments, {'+'.join(variants)}: build "
                  f"{run + 1}/{repeat} ({what})", file=sys.stderr, flush=True)

    built = stats.build_scene_bvhs(segments, variants, config.render.trbvh_rounds,
                                   config.render.obb_factor, timed=True, repeat=args.repeat,
                                   progress=progress, obb_storage=config.render.obb_storage)
    recs = {v: {**desc, **rec} for v, (_, rec) in built.items()}
    if variant == "both":
        overhead = stats.memory_overhead(recs["aabb"]["bytes"], recs["hybrid"]["bytes"])
        out = {**desc, "aabb": built["aabb"][1], "hybrid": built["hybrid"][1],
               "hybrid_memory_overhead_percent": overhead}
    else:
        out = recs[variant]
    if args.json:
        print(json.dumps(out))
        return 0
    what = desc.get("file") or f"procedural {desc.get('procedural')}"
    lines = [f"{args.source}: {what} (scale {desc['scale']:g}, seed {desc['seed']})"]
    for v, rec in recs.items():
        lines.append(f"{v} BVH" + (f" (OBB factor {rec['obb_factor']:g}, "
                                   f"{rec['obb_storage']} OBB storage)" if v == "hybrid" else ""))
        lines += [f"  {label:<16} {value}" for label, value in stats.summary_rows(rec)]
    if variant == "both":
        lines.append(f"hybrid memory overhead {out['hybrid_memory_overhead_percent']:+.1f}%")
    print("\n".join(lines))
    return 0


def _configure_render(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="CONFIG_OR_SCENE",
                   help="a .toml config, a procedural scene name, or a .hair file")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (repeatable), e.g. render.rate=4")
    p.add_argument("--out", help="output folder (default: the config's `output`)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    cluster_command.add_argument(p, "the render's tiles")


def _run_render(args: argparse.Namespace) -> int:
    config, _ = _source_config(args.source, None, None, args.sets, "hairjax render")
    from hairjax.renderer.driver import render
    from hairjax.renderer.output import write_outputs

    extra = {}
    with cluster_command.session(args) as cluster:
        if cluster is None:
            result = render(config, progress=not args.quiet)
        else:
            from hairjax.cluster.tiles import render_tiles

            result, extra = render_tiles(config, cluster, progress=not args.quiet)
    meta = {**result.meta(), **extra, "config": config.to_dict()}
    out = Path(args.out or config.output)
    paths = write_outputs(out, config.name, result.image, meta, result.channels())
    t = result.timings
    print(f"{config.name}: {config.render.method} {config.render.rate}x{config.render.rate} "
          f"{config.image.width}x{config.image.height} in {t['total']:.2f} s (trace "
          f"{t['trace']:.2f}, transmittance {t['transmittance']:.2f}, shading "
          f"{t['shading']:.2f}; scene and BVH {t['prepare']:.1f}, compile {t['compile']:.1f}, "
          f"wall {t['wall']:.1f}) -> {paths['png']}")
    status = result.status
    if not status.lost_any():
        return 0
    if status.fragment_overflow_samples:
        print(f"  note: {status.fragment_overflow_samples} of {status.samples} samples had "
              f"more hits than the {config.render.fragments}-fragment list (kept in AT only)",
              file=sys.stderr)
    if status.culled_beyond_k_samples:
        print(f"  note: {status.culled_beyond_k_samples} of {status.samples} samples culled "
              f"nodes beyond the {config.render.fragments}th hit (cutoff = \"exact\"; hits there "
              "reach neither the list nor AT)", file=sys.stderr)
    return 0


def _configure_experiment(p: argparse.ArgumentParser) -> None:
    p.add_argument("configs", nargs="*", metavar="CONFIG",
                   help="experiment configs (configs/experiments/table2.toml ...), run in order")
    p.add_argument("--preset", default="cpu",
                   help="the config's [presets.NAME]: ci, cpu (default) or paper")
    p.add_argument("--out", help="results folder (default: experiments/results/PRESET)")
    p.add_argument("--cache", metavar="DIR", help="render cache (default: "
                   "$HAIRJAX_EXPERIMENT_CACHE, else $XDG_CACHE_HOME/hairjax/experiments or "
                   "~/.cache/hairjax/experiments)")
    p.add_argument("--rerender", action="store_true",
                   help="render everything again, replacing what the cache holds")
    p.add_argument("--figures", action="store_true",
                   help="afterwards, draw the figures from every TABLE.json in the results folder")
    p.add_argument("--figures-only", action="store_true",
                   help="render nothing: only draw the figures from the results folder")
    p.add_argument("--figures-dir", metavar="DIR",
                   help="where the figures go (default: RESULTS/figures)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    cluster_command.add_argument(p, "the renders that miss the cache")


def _run_experiment(args: argparse.Namespace) -> int:
    from hairjax.experiments.experiment import default_out_dir, run_experiment

    if not args.configs and not args.figures_only:
        raise ConfigError("experiment: give at least one CONFIG (or --figures-only)")
    out = Path(args.out) if args.out else default_out_dir(args.preset)
    from hairjax.cluster.experiments import executor

    with cluster_command.session(args) as cluster:
        for config in [] if args.figures_only else args.configs:
            command = f"hairjax experiment {config} --preset {args.preset}" + "".join(
                f" {flag} {v}" for flag, v in (("--out", args.out), ("--cache", args.cache),
                                               ("--cluster", args.cluster)) if v
            ) + (" --rerender" if args.rerender else "")
            res = run_experiment(config, args.preset, out, cache_dir=args.cache,
                                 rerender=args.rerender, progress=not args.quiet,
                                 command=command, execute=executor(cluster))
            c = res["counts"]
            print(f"{res['table']} ({args.preset}): {c['rendered']} rendered, {c['cached']} "
                  f"cached, {res['wall_seconds']:.0f} s -> {res['files']['md']}")
    if args.figures or args.figures_only:
        from hairjax.experiments.figures import make_figures

        written = make_figures(out, args.figures_dir, args.cache)
        print(f"figures: {len(written)} files -> {Path(args.figures_dir or out / 'figures')}")
    return 0


def _fit():  # lazily: its module imports jax
    from hairjax.diff import fit

    return fit


COMMANDS: dict[str, Command] = {
    c.name: c
    for c in [
        Command("info", "describe a scene: counts, bounds, arrays and their memory",
                _configure_info, _run_info),
        Command("bvh", "build a scene's BVH (AABB and/or hybrid): sizes, depth, SAH, memory, "
                "pass times", _configure_bvh, _run_bvh),
        Command("render", "render a config: EXR, PNG and JSON (timings, counters, BVH stats)",
                _configure_render, _run_render),
        Command("experiment", "reproduce a paper table (2-6): renders, TABLE.json, TABLE.md, "
                "figures", _configure_experiment, _run_experiment),
        Command("fit", "fit parameters of a config to a target image by gradient descent",
                lambda p: _fit().configure_fit(p), lambda a: _fit().run_fit(a)),
    ]
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hairjax", description="Cone tracing for hair, in JAX.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in COMMANDS.values():
        cmd.configure(sub.add_parser(cmd.name, help=cmd.help, description=cmd.help))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; return its exit code (argparse's own usage errors exit 2 too)."""
    args = build_parser().parse_args(argv)
    try:
        if args.command in ("bvh", "render", "experiment"):
            runtime.one_device_per_core()
        if args.command in ("bvh", "render", "experiment", "fit"):
            runtime.enable_compilation_cache()
        return COMMANDS[args.command].run(args)
    except HairjaxError as e:
        print(f"hairjax: error: {str(e).splitlines()[0] if str(e) else type(e).__name__}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hairjax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
