"""Experiment configs: one TOML per paper table, validated into a frozen ``Spec``.

A config names the table, the scenes, the rates, the BVH variants, the coverage modes, the
repeat counts and the image size, and holds ``[presets.NAME]`` tables (``ci``, ``cpu``,
``paper``) whose keys replace the top-level ones. Every key is checked the way render configs
are (``hairjax.config``): a fault is one ``ConfigError`` line naming the file and the dotted key,
``configs/experiments/table2.toml: presets.ci.rates = [0]: must be ...``.

Window: ``frame`` is the height in pixels of the full frame (the paper's 1024) and
``width`` x ``height`` the centred window of it that is rendered, so a small render keeps the
paper's pixel footprint (a hair about a pixel wide) rather than shrinking the hair below a
pixel, which would change what the cone's coverage estimate sees.

Windows: with ``windows = W`` the image is the whole ``width`` x ``height`` frame at full
density, rendered only on a seeded stratified sample of W windows of ``window`` x ``window``
pixels, each with ``window_margin`` rendered but uncounted pixels around it
(``hairjax.experiments.windows``); the metrics count the windows' interiors.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hairjax.config import procedural_names
from hairjax.config.check import (
    BOOL,
    BadValue,
    Check,
    Context,
    checked_field,
    integer,
    number,
    read_toml,
    toml_repr,
)
from hairjax.errors import ConfigError

__all__ = ["PRESETS", "SCENE_DIR", "TABLES", "Spec", "load_spec", "scene_names", "spec_from_dict"]

# cone variants (``coverage``) -> their render settings
CONE_VARIANTS = {"rays5": {"coverage": "rays5"}, "analytic": {"coverage": "analytic"},
                 "mask": {"coverage": "analytic", "composite": "mask"},
                 # the cone of docs/notes/cone-error-budget.md: the exact area, the chord's
                 # shading points, the mask composite, 16 fragments (thin hairs leave
                 # background between the paper's 8) and no shadow ray from a fragment adding
                 # at most 1% to its pixel
                 "skip16": {"coverage": "analytic", "composite": "mask", "cone_points": "chord",
                            "fragments": 16, "shadow_min_weight": 0.01}}
# light-transmittance options (``shadows``) -> their render settings
SHADOW_OPTIONS = {"rays": {"shadows": "rays"},
                  "grid": {"shadows": "rays", "shadow_rays": "grid"},
                  "bvh": {"shadows": "rays", "shadow_rays": "bvh"},
                  "avsm": {"shadows": "avsm"}, "volume": {"shadows": "volume"}}
TABLES = ("table2", "table3", "table4", "table5", "table6")
PRESETS = ("ci", "cpu", "paper")
SCENE_DIR = Path(__file__).resolve().parents[2] / "configs" / "scenes"
# The paper's rows (Table 1 order) and the scene names that stand for each.
PAPER_ROWS = {"curly": "Curly", "dark_straight": "Dark Straight", "natural": "Natural",
              "straight": "Straight", "straight_real": "Straight", "wavy": "Wavy",
              "wavy_thin": "Wavy Thin"}


def scene_names() -> tuple[str, ...]:
    """Names an experiment may list: configs/scenes/*.toml stems and the procedural scenes."""
    names = set(procedural_names())
    if SCENE_DIR.is_dir():
        names |= {p.stem for p in SCENE_DIR.glob("*.toml")}
    return tuple(sorted(names))


def _list_of(item: Check, doc: str, unique=True, nonempty=True) -> Check:
    def ok(v):
        if not isinstance(v, list) or (nonempty and not v):
            return False
        if not all(item.ok(x) for x in v):
            return False
        return not unique or len({repr(x) for x in v}) == len(v)

    doc = ("a non-empty " if nonempty else "an ") + f"array of {doc}" + (
        ", no repeats" if unique else "")
    return Check(doc, ok, lambda v: tuple(item.conv(x) for x in v))


def _member(options) -> Check:
    return Check("one of " + ", ".join(toml_repr(o) for o in options),
                  lambda v: isinstance(v, str) and v in options)


def _scene_check() -> Check:
    return Check("a scene name (" + ", ".join(scene_names()) + ")",
                  lambda v: isinstance(v, str) and v in scene_names())


_scales = Check("a table of scene name = fraction in (0, 1]",
                 lambda v: isinstance(v, dict) and all(
                     isinstance(k, str) and number(0.0, 1.0, lo_open=True).ok(x)
                     for k, x in v.items()),
                 lambda v: tuple(sorted((k, float(x)) for k, x in v.items())))
_sets = Check("an array of \"key.sub=value\" strings", lambda v: isinstance(v, list) and all(
    isinstance(x, str) and "=" in x for x in v), tuple)
_title = Check("a string", lambda v: isinstance(v, str))


_f = checked_field  # short, as it heads every declaration below


@dataclass(frozen=True)
class Spec:
    """One experiment after its preset is applied (see the module docstring)."""

    table: str = _f(None, _member(TABLES), "which paper table: table2 .. table6")
    title: str = _f("", _title, "heading of the markdown (default: the paper table's caption)")
    scenes: tuple[str, ...] = _f(("curly", "dark_straight", "natural", "straight_real", "wavy",
                                  "wavy_thin"), _list_of(_scene_check(), "scene names"),
                                 "configs/scenes/NAME.toml or procedural names; straight_real "
                                 "falls back to procedural straight when straight.hair is absent")
    scale: float = _f(1.0, number(0.0, 1.0, lo_open=True), "fraction of each scene's strands")
    scales: tuple = _f((), _scales, "per-scene strand fractions, replacing `scale`")
    width: int = _f(1024, integer(1, 16384), "rendered pixels across")
    height: int = _f(1024, integer(1, 16384), "rendered pixels down")
    frame: int = _f(0, integer(0, 16384), "height of the full frame whose centred window is "
                    "rendered (pixel footprint as at this size); 0: the image is the whole frame")
    windows: int = _f(0, integer(0, 1 << 16), "render only this many stratified windows of the "
                      "whole width x height frame (one per cell of a grid, jittered from "
                      "`seed`); 0: every pixel")
    window: int = _f(4, integer(1, 4096), "pixels across a window's counted interior")
    window_margin: int = _f(2, integer(0, 4096), "pixels rendered around each window but not "
                            "counted (FLIP and SSIM filter across the interior's edge)")
    rates: tuple[int, ...] = _f((1, 2, 3, 4), _list_of(integer(1, 8), "integers in 1..8"),
                                "cone rates N (NxN): table2/3 columns, table4 search, table5/6 "
                                "the compared rate")
    sweep: tuple[int, ...] = _f((), _list_of(integer(1, 8), "integers in 1..8", nonempty=False),
                                "table2/3: cone rates searched, lowest first, for the lowest one "
                                "equivalent to the reference (default 1..max(rates))")
    ray_rates: tuple[int, ...] = _f((), _list_of(integer(1, 32), "integers in 1..32",
                                                 nonempty=False),
                                    "stochastic rates besides the reference: table2/3 error-vs-"
                                    "time points, table5/6 the compared ray rate (first)")
    methods: tuple[str, ...] = _f(("ray", "cone"), _list_of(_member(("ray", "cone")),
                                                          "\"ray\" / \"cone\""),
                                  "table5/6: the tracers compared")
    bvh: tuple[str, ...] = _f(("aabb",), _list_of(_member(("aabb", "hybrid")),
                                                "\"aabb\" / \"hybrid\""),
                              "BVH variants: one for table2/3/4, both for table5/6")
    coverage: tuple[str, ...] = _f(("rays5",), _list_of(
        _member(CONE_VARIANTS), "\"rays5\" / \"analytic\" / \"mask\" / \"skip16\""),
        "cone variants: rays5 (the paper's 5 rays), analytic (the exact area), mask (the exact "
        "area with the coverage-mask composite), skip16 (mask with chord points, 16 fragments "
        "and shadow_min_weight 0.01); the first makes the table's columns, each other adds rows "
        "with its own rules (table2/3) and error-vs-time points")
    shadows: tuple[str, ...] = _f(("rays",), _list_of(_member(SHADOW_OPTIONS),
                                                    "\"rays\" / \"grid\" / \"bvh\" / "
                                                    "\"avsm\" / \"volume\""),
                                  "light transmittance: rays (shadow rays, the walk "
                                  "render.shadow_rays picks: the light grid for directional "
                                  "lights), grid or bvh (shadow rays through that walk), avsm or "
                                  "volume (a shadow map); table4 shows each option's phase shares "
                                  "side by side; the other tables use the first")
    reference_rate: int = _f(16, integer(1, 32), "stochastic reference rate N (NxN; paper 16)")
    repeats: int = _f(10, integer(1, 1000), "reference frames (seeds seed..seed+repeats-1): time "
                      "averaged, variation = standard deviation, seed-to-seed RMS")
    timing_repeats: int = _f(1, integer(1, 1000), "renders averaged per cone time")
    transfer_repeats: int = _f(7, integer(1, 1000), "table5: host-to-device copies timed (median)")
    seed: int = _f(0, integer(0, 2**31 - 1), "first stochastic seed")
    equivalence: str = _f("paper", _member(("paper", "strict")),
                          "the rule behind the Equiv. and Speedup columns (all three rules are "
                          "reported): paper: RMS against reference frame 0 <= "
                          "equivalence_threshold; strict: FLIP and RMS no farther from frame 0 "
                          "than the other reference frames")
    equivalence_threshold: float = _f(1.5, number(0.0, lo_open=True), "percent RMS of the paper "
                                      "rule")
    frame_samples: int = _f(1 << 18, integer(0, 1 << 26), "with windows: each render is also "
                            "timed on a strided sample of the whole frame holding at least this "
                            "many samples, scaled to the frame's pixels (the tables' times; "
                            "experiments/frame_time.py); 0: a render's times are its windows' own")
    share_tiles: bool = _f(False, BOOL, "pad every render of a method to the tile of its "
                           "highest rate, so that all its rates share compiled passes (far less "
                           "compiling; the padding adds ~1-3 us per padded sample to the lower "
                           "rates' times); false pads only tiles at least 80% full")
    detail_size: int = _f(128, integer(8, 1024), "figures on a window sample: a centred crop "
                          "this many pixels across of the full frame, every pixel rendered: the "
                          "detail sheets (every cone rate and the reference; the paper's Figures "
                          "2-5 crop 128) and Figures 9-10 (table5/6: per BVH and tracer)")
    figure1_size: int = _f(512, integer(16, 4096), "Figure 1's whole-frame renders: pixels per "
                           "side (the cone at each scene's equivalent rate)")
    overrides: tuple[str, ...] = _f((), _sets, "render-config overrides for every render, as "
                                    "--set takes them")

    def scale_of(self, scene: str) -> float:
        return dict(self.scales).get(scene, self.scale)

    @property
    def sweep_rates(self) -> tuple[int, ...]:
        return tuple(sorted(self.sweep or range(1, max(self.rates) + 1)))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["scales"] = dict(self.scales)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


_FIELDS = {f.name: f for f in dataclasses.fields(Spec)}
_TOP_ONLY = ("table", "presets")


def _checked(raw: dict, prefix: str, ctx: Context) -> dict:
    out = {}
    for k, v in raw.items():
        if k not in _FIELDS or (prefix and k in _TOP_ONLY):
            valid = [n for n in _FIELDS if not (prefix and n in _TOP_ONLY)]
            raise ctx.unknown(prefix + str(k), str(k), valid + ([] if prefix else ["presets"]))
        try:
            out[k] = _FIELDS[k].metadata["check"](v)
        except BadValue as e:
            raise ctx.error(prefix + k, str(e), v) from None
    return out


def _consistent(spec: Spec, ctx: Context, where: str) -> None:
    def bad(key, why):
        raise ctx.error(where + key, why, getattr(spec, key) if not isinstance(
            getattr(spec, key), tuple) else list(getattr(spec, key)))

    for name, _ in spec.scales:
        if name not in spec.scenes:
            raise ctx.error(f"{where}scales.{name}", "not one of the experiment's scenes")
    pair = spec.table in ("table5", "table6")
    if pair and sorted(spec.bvh) != ["aabb", "hybrid"]:
        bad("bvh", f'{spec.table} compares both: must be ["aabb", "hybrid"]')
    if not pair and len(spec.bvh) != 1:
        bad("bvh", f"{spec.table} uses one variant: must hold one of \"aabb\", \"hybrid\"")
    if pair and "ray" in spec.methods and not spec.ray_rates:
        bad("ray_rates", f"{spec.table} with methods \"ray\" needs the compared ray rate")
    if spec.frame and spec.frame < spec.height:
        bad("frame", f"must be 0 or >= height ({spec.height})")
    if spec.windows and spec.frame:
        bad("frame", "must be 0 with windows (the frame is width x height)")
    if spec.windows:
        from hairjax.experiments.windows import sample_windows

        try:
            sample_windows(spec.width, spec.height, spec.windows, spec.window,
                           spec.window_margin, spec.seed)
        except ValueError as e:
            bad("windows", str(e).removeprefix("windows: "))
    if spec.equivalence == "strict" and spec.repeats < 2:
        bad("repeats", "the strict rule compares reference frames: must be >= 2")


def spec_from_dict(raw: Any, preset: str | None = None, source: str = "<dict>") -> Spec:
    """Validate a parsed experiment config and apply ``preset`` (None: the top level alone)."""
    ctx = Context(source)
    if not isinstance(raw, dict):
        raise ctx.error("config", "must be a table")
    if "table" not in raw:
        raise ctx.error("table", "required: one of " + ", ".join(TABLES))
    presets = raw.get("presets", {})
    if not isinstance(presets, dict) or not all(isinstance(v, dict) for v in presets.values()):
        raise ctx.error("presets", "must be a table of [presets.NAME] tables")
    for name in presets:
        if name not in PRESETS:
            raise ctx.unknown(f"presets.{name}", name, PRESETS)
    top = _checked({k: v for k, v in raw.items() if k != "presets"}, "", ctx)
    checked = {name: _checked(p, f"presets.{name}.", ctx) for name, p in presets.items()}
    base = Spec(**top)
    _consistent(base, ctx, "")
    for name, over in checked.items():  # every preset is checked, not only the one asked for
        _consistent(dataclasses.replace(base, **over), ctx, f"presets.{name}.")
    if preset is None:
        return base
    if preset not in presets:
        have = ", ".join(presets) or "none"
        raise ConfigError(f"{source}: --preset {preset}: no [presets.{preset}] (has {have})")
    return dataclasses.replace(base, **checked[preset])


def load_spec(path, preset: str | None = None) -> Spec:
    """Read and validate an experiment config, applying ``preset`` (None: the top level alone)."""
    path = Path(path)
    return spec_from_dict(read_toml(path), preset, str(path))


def reference_markdown() -> str:
    """The experiment-config key table (docs/experiments.md, ``experiments_doc``)."""
    lines = ["| key | default | allowed | meaning |", "|---|---|---|---|"]
    for f in dataclasses.fields(Spec):
        default = "required" if f.default is None else f"`{toml_repr(f.default)}`"
        if isinstance(f.default, tuple):
            default = "`{}`" if f.name == "scales" else f"`{toml_repr(list(f.default))}`"
        lines.append(f"| `{f.name}` | {default} | {f.metadata['check'].doc} | "
                     f"{f.metadata['doc']} |")
    lines.append("| `[presets.NAME]` | — | ci, cpu, paper | tables of the keys above (all but "
                 "`table`) that replace the top-level values under `--preset NAME` |")
    return "\n".join(lines) + "\n"


DOC_COMMAND = "python -m hairjax.experiments.spec > docs/experiments.md"


def experiments_doc() -> str:
    """docs/experiments.md: a header naming the generating command, then the key table."""
    return ("# Experiment config reference\n\n"
            f"Generated from `hairjax/experiments/spec.py` by `{DOC_COMMAND}`; do not edit by "
            "hand.\n\n"
            "An experiment config (`configs/experiments/tableN.toml`) names one of the paper's "
            "tables, the scenes and the sweep; `hairjax experiment CONFIG --preset ci|cpu|paper` "
            "runs it. The top level is the paper's setting and a preset replaces the keys it "
            "names. A bad key or value is one error line naming the file, the key and the "
            "value.\n\n" + reference_markdown())


if __name__ == "__main__":
    print(experiments_doc(), end="")
