"""TOML render configs as frozen, validated dataclasses.

Every field is declared once, with its default, its check and its meaning (``_f``); the loader,
the error messages and the README's reference table (:func:`reference_markdown`) all read those
declarations, so they cannot drift apart. A bad config is one ``ConfigError`` line naming the
file, the dotted key and the value:
``configs/x.toml: render.rate = 0: must be an integer in 1..32``.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hairjax.errors import ConfigError

__all__ = [
    "CameraConfig",
    "Config",
    "ImageConfig",
    "LightConfig",
    "RenderConfig",
    "SceneConfig",
    "ShadingConfig",
    "config_from_dict",
    "data_dir",
    "default_config",
    "load_config",
    "load_hair",
    "procedural_names",
    "reference_markdown",
    "subsample_strands",
]

# Used when hairjax.scenes cannot be imported; scenes.scene_names() is the authority otherwise.
SCENE_NAMES = ("curly", "dark_straight", "natural", "straight", "wavy", "wavy_thin")
DATA_PREFIXES = ("hairjax-data:", "${HAIRJAX_DATA}")
# Directions from the target toward the camera, for a z-up world. scenes.py's grooms face -y
# ("front"); PEER.md's reference view of straight.hair looks from +y, hence the default "back".
VIEWS = {"front": (0.0, -1.0, 0.0), "back": (0.0, 1.0, 0.0), "side": (1.0, 0.0, 0.0),
         "top": (0.0, 0.0, 1.0), "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
         "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0), "+z": (0.0, 0.0, 1.0),
         "-z": (0.0, 0.0, -1.0)}


class _Bad(Exception):
    """A check's verdict; the loader turns it into a ConfigError that names file and key."""


def _fmt(v: Any) -> str:
    """A value as TOML would spell it, kept on one line and short."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, str):
        s = '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    elif isinstance(v, float):
        s = repr(v)
    elif isinstance(v, (list, tuple)):
        s = "[" + ", ".join(_fmt(x) for x in v) + "]"
    elif isinstance(v, dict):
        s = "{" + ", ".join(f"{k} = {_fmt(x)}" for k, x in v.items()) + "}"
    else:
        s = str(v).replace("\n", " ")
    return s if len(s) <= 80 else s[:77] + "..."


def _is_num(v: Any) -> bool:
    return type(v) in (int, float) and math.isfinite(v)  # type(): a bool is not a number here


class _Check:
    """A field's rule: ``doc`` (for the error and the README), ``ok`` and a normaliser."""

    def __init__(self, doc: str, ok, conv=lambda v: v):
        self.doc, self.ok, self.conv = doc, ok, conv

    def __call__(self, v):
        if not self.ok(v):
            raise _Bad(f"must be {self.doc}")
        return self.conv(v)


def _int(lo: int, hi: int | None = None) -> _Check:
    return _Check(f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}",
                  lambda v: type(v) is int and v >= lo and (hi is None or v <= hi))


def _num(lo=None, hi=None, lo_open=False, hi_open=False) -> _Check:
    if lo is not None and hi is not None:
        doc = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    else:
        doc = f"{'>' if lo_open else '>='} {lo:g}" if lo is not None else ""
    return _Check(f"a finite number {doc}".strip(), lambda v: _is_num(v)
                  and (lo is None or (v > lo if lo_open else v >= lo))
                  and (hi is None or (v < hi if hi_open else v <= hi)), float)


def _vec3(lo=None, hi=None, nonzero=False) -> _Check:
    doc = "3 numbers" + (f" in [{lo:g}, {hi:g}]" if lo is not None else "")
    return _Check(doc + (", not all zero" if nonzero else ""), lambda v: isinstance(v, list | tuple)
                  and len(v) == 3 and all(_is_num(x) and (lo is None or lo <= x <= hi) for x in v)
                  and (not nonzero or any(v)), lambda v: tuple(float(x) for x in v))


def _choice(*options) -> _Check:
    # type-exact, so that 3.0 or true never pass for an integer option
    return _Check("one of " + ", ".join(_fmt(o) for o in options),
                  lambda v: any(type(v) is type(o) and v == o for o in options))


def procedural_names() -> tuple[str, ...]:
    """The procedural scene names (``hairjax.scenes``'s, or the paper's six before it exists)."""
    try:
        from hairjax.scenes import scene_names
    except ImportError:
        return SCENE_NAMES
    return tuple(scene_names())


_bool = _Check("true or false", lambda v: type(v) is bool)
_string = _Check("a non-empty string", lambda v: isinstance(v, str) and bool(v.strip()))
_file_name = _Check("a file name without path separators", lambda v: isinstance(v, str)
                    and bool(v.strip()) and not set(v) & set("/\\") and v not in (".", ".."))
_scene_name = _Check("one of " + ", ".join(_fmt(n) for n in SCENE_NAMES),
                     lambda v: isinstance(v, str) and v in procedural_names())
_view = _Check(", ".join(_fmt(n) for n in VIEWS) + " or 3 numbers, not all zero (the "
               "target-to-camera direction)",
               lambda v: v in VIEWS if isinstance(v, str) else _vec3(nonzero=True).ok(v),
               lambda v: v if isinstance(v, str) else tuple(float(x) for x in v))


def _f(default, check, doc: str):
    return field(default=default, metadata={"check": check, "doc": doc})


@dataclass(frozen=True)
class SceneConfig:
    """``[scene]``: what to render: a procedural groom or a ``.hair`` file."""

    procedural: str | None = _f(None, _scene_name, "procedural groom name (default "
                                "\"straight\" when `file` is absent too)")
    file: str | None = _f(None, _string, "path to a .hair file; relative to the config's folder; "
                          "a `hairjax-data:` or `${HAIRJAX_DATA}` prefix means the data folder")
    scale: float = _f(1.0, _num(0.0, 1.0, lo_open=True), "fraction of the strands to keep "
                      "(procedural: fewer strands grown; file: a seeded random subset)")
    seed: int = _f(0, _int(0, 2**31 - 1), "seed of the groom (or of the file's strand subset)")
    radius_factor: float = _f(0.4, _num(0.0, lo_open=True), "radius = factor x thickness (0.4 as "
                              "the paper's original code)")
    transparency: float | None = _f(None, _num(0.0, 1.0), "replaces every segment's "
                                    "transparency (0: opaque hair, as Mitsuba's curves); absent: "
                                    "the file's or the groom's")

    def path(self) -> Path:
        """The resolved ``.hair`` path; ConfigError if it needs a data folder that is absent."""
        if self.file is None:
            raise ConfigError("scene: procedural scene has no file")
        for prefix in DATA_PREFIXES:
            if self.file.startswith(prefix):
                try:
                    return data_dir() / self.file[len(prefix):].lstrip("/\\")
                except ConfigError as e:
                    raise ConfigError(f"scene.file = {_fmt(self.file)}: {e}") from None
        return Path(self.file)


@dataclass(frozen=True)
class CameraConfig:
    """``[camera]``: a pinhole camera; placed automatically around the scene unless positioned."""

    position: tuple[float, float, float] | None = _f(None, _vec3(), "eye position (absent: auto)")
    target: tuple[float, float, float] | None = _f(None, _vec3(), "look-at point (absent: the "
                                                   "scene's bounding-box centre)")
    up: tuple[float, float, float] = _f((0.0, 0.0, 1.0), _vec3(nonzero=True), "up direction")
    fov: float = _f(40.0, _num(0.0, 180.0, True, True), "vertical field of view, degrees")
    auto: bool | None = _f(None, _bool, "frame the scene's bounding box (default: true when "
                           "`position` is absent)")
    view: str | tuple[float, float, float] | None = _f(None, _view, "auto framing: side to look "
                                                       "from (default \"back\" = +y)")


@dataclass(frozen=True)
class ImageConfig:
    """``[image]``: output size and the colour behind the hair."""

    width: int = _f(512, _int(1, 16384), "pixels")
    height: int = _f(512, _int(1, 16384), "pixels")
    background: tuple[float, float, float] = _f((0.0, 0.0, 0.0), _vec3(0.0, 1.0),
                                                "linear RGB (black as PEER.md's Mitsuba view)")


@dataclass(frozen=True)
class RenderConfig:
    """``[render]``: the method and the paper's constants, each a named field."""

    method: str = _f("cone", _choice("ray", "cone"), "stochastic ray-traced reference or cone "
                     "tracing")
    rate: int | None = _f(None, _int(1, 32), "N for NxN super-sampling (default 16 for ray, 4 for "
                          "cone; cone allows 1..8, the paper uses 1..6)")
    # "aabb" by default: the hybrid is slower to render (the paper's Table 5: 0.71-0.78x on its
    # GPU; under vmap a step computes a cylinder test whether or not the leaf's box was hit:
    # README, "AABB leaves by default"), and the Tables 2-4 runners use AABB too.
    bvh: str = _f("aabb", _choice("aabb", "hybrid"), "BVH leaves: AABBs only, or AABB/OBB mix "
                  "(the paper's hybrid: fewer primitive tests, slower renders)")
    seed: int = _f(0, _int(0, 2**31 - 1), "seed of the sub-pixel jitter")
    fragments: int = _f(8, _int(1, 64), "closest fragments kept per sample")
    at_nodes: int = _f(8, _int(1, 64), "adaptive-transparency nodes per sample")
    cutoff: str = _f("paper", _choice("paper", "exact"), "culling: nearest hit x factor, or the "
                     "k-th closest hit")
    cutoff_factor: float = _f(1.13, _num(1.0), "the paper's cut-off factor")
    shadow_threshold: float = _f(0.05, _num(0.0, 1.0, True, True), "shadow rays stop below this "
                                 "transmittance")
    shadow_min_weight: float = _f(0.0, _num(0.0, 1.0), "shadow rays only from fragments that "
                                  "add more than this to the pixel (weight x visibility); 0 skips "
                                  "exactly the hidden ones: the image is unchanged")
    obb_factor: float = _f(15.0, _num(0.0, lo_open=True), "hybrid BVH: OBB leaf when AABB volume "
                           "> factor x OBB volume")
    obb_storage: str = _f("derived", _choice("derived", "matrix"), "hybrid BVH: OBB leaf frames "
                          "rebuilt from the leaf's segment (1 B/node), or stored 3x4 matrices "
                          "(the paper's, 56 B/OBB leaf + 4 B/node)")
    trbvh_rounds: int = _f(3, _int(0, 64), "treelet-reconstruction rounds")
    coverage: str = _f("rays5", _choice("rays5", "analytic"), "cone coverage: the paper's 5 rays, "
                       "or the exact area")
    coverage_rule: bool = _f(True, _bool, "original code's rule: discard coverage <= 0.3, store "
                             "(hits + 0.2) / 5")
    shading_points: int = _f(4, _choice(3, 4), "hit points shaded per cone fragment")
    cone_points: str = _f("spiral", _choice("spiral", "chord"), "where a cone fragment is "
                          "shaded: at the spiral rays' hits (the paper's), or spread evenly along "
                          "the covered stretch of hair (analytic coverage only)")
    composite: str = _f("at", _choice("at", "mask"), "cone: each fragment's visibility from the "
                        "adaptive-transparency curve (the paper's), or from a 32-point coverage "
                        "mask of the cone's disc (who hides whom), scaled to AT's alpha")
    shadows: str = _f("rays", _choice("rays", "volume", "avsm"), "light transmittance: shadow "
                      "rays from every shading point (the paper's), a volumetric shadow map per "
                      "directional light, or an adaptive volumetric shadow map per directional "
                      "light (texel rays with compressed transmittance curves)")
    shadow_grid: int = _f(128, _int(4, 512), "shadows = \"volume\": grid nodes (slices) per "
                          "light-space axis; memory 4 N^3 bytes per light")
    avsm_resolution: int = _f(256, _int(2, 4096), "shadows = \"avsm\": texels per light-space "
                              "axis; one BVH walk per texel and light")
    avsm_nodes: int = _f(8, _int(1, 64), "shadows = \"avsm\": transmittance-curve nodes per "
                         "texel; memory 8 R^2 N bytes per light")
    lanes: int = _f(2048, _int(1, 1 << 20), "traversal lane-pool size")
    refill_every: int = _f(4, _int(1, 1024), "steps between lane refills")
    tile_pixels: int = _f(0, _int(0, 1 << 26), "pixels per tile (0: choose from memory_budget_mb)")
    tile_samples: int = _f(0, _int(0, 1 << 26), "samples a tile holds (0: its pixels x rate^2); "
                           "renders of any rate with the same value share compiled passes, the "
                           "unused samples are padding that costs no traversal")
    memory_budget_mb: int = _f(2048, _int(1, 1 << 20), "memory a tile may use, MiB")


@dataclass(frozen=True)
class LightConfig:
    """``[[lights]]``: one light; the default config has PEER.md's two directional lights."""

    kind: str = _f("directional", _choice("directional", "point"), "light type")
    direction: tuple[float, float, float] | None = _f(None, _vec3(nonzero=True), "directional: "
                                                      "direction the light travels (any length)")
    position: tuple[float, float, float] | None = _f(None, _vec3(), "point: light position")
    color: tuple[float, float, float] = _f((1.0, 1.0, 1.0), _vec3(0.0, 1.0), "linear RGB")
    intensity: float = _f(1.0, _num(0.0, lo_open=True), "irradiance (directional) or intensity")


DEFAULT_LIGHTS = (
    LightConfig(direction=(-0.4, -0.8, -0.45), intensity=3.0),
    LightConfig(direction=(0.7, -0.6, 0.1), intensity=1.0),
)


@dataclass(frozen=True)
class ShadingConfig:
    """``[shading]``: the Phong model's weights."""

    ambient: float = _f(0.05, _num(0.0), "ambient weight")
    diffuse: float = _f(0.8, _num(0.0), "diffuse weight")
    specular: float = _f(0.3, _num(0.0), "specular weight")
    shininess: float = _f(40.0, _num(0.0, lo_open=True), "Phong exponent")
    hair_color: tuple[float, float, float] | None = _f(None, _vec3(0.0, 1.0), "overrides the "
                                                       "hair's own colours (linear RGB)")


@dataclass(frozen=True)
class Config:
    """A whole render config: top-level ``name`` and ``output`` plus one object per table.

    Build it with :func:`load_config` or :func:`config_from_dict`, which resolve the defaults that
    depend on other fields (``render.rate``, ``camera.auto``, ``camera.view``,
    ``scene.procedural``).
    """

    name: str = _f("render", _file_name, "output file stem (default: the config file's stem)")
    output: str = _f("out", _string, "output folder (relative to the working directory)")
    scene: SceneConfig = SceneConfig()
    camera: CameraConfig = CameraConfig()
    image: ImageConfig = ImageConfig()
    render: RenderConfig = RenderConfig()
    lights: tuple[LightConfig, ...] = DEFAULT_LIGHTS
    shading: ShadingConfig = ShadingConfig()

    def to_dict(self) -> dict:
        """The full resolved config as plain JSON-able data (``config_from_dict`` inverts it)."""
        return _plain(dataclasses.asdict(self))

    def with_render(self, **changes) -> Config:
        """This config with ``[render]`` fields replaced, unvalidated: for sweeps in code over
        values the caller knows are valid (``config_from_dict`` checks user input)."""
        return dataclasses.replace(self, render=dataclasses.replace(self.render, **changes))

    def with_render_sets(self, text: str, source: str) -> Config:
        """This config with ``text``'s "key=value,..." ``[render]`` overrides, validated as
        ``--set render.key=value`` is (a bad key or value is a one-line ConfigError naming
        ``source``): for benchmark flags that take a list of render settings."""
        sets = [f"render.{x.strip()}" for x in text.split(",") if x.strip()]
        return config_from_dict(self.to_dict(), overrides=sets, source=source)


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


_SECTIONS = {"scene": SceneConfig, "camera": CameraConfig, "image": ImageConfig,
             "render": RenderConfig, "shading": ShadingConfig}
_TOP = ("name", "output", "lights", *_SECTIONS)


class _Ctx:
    """Where values came from, so an error names the file (and says when --set gave the value)."""

    def __init__(self, source: str, overridden: set[str] = frozenset()):
        self.source, self.overridden = source, overridden

    def error(self, key: str, reason: str, value: Any = dataclasses.MISSING) -> ConfigError:
        src = self.source
        if any(key == k or key.startswith(k + ".") or k.startswith(key + ".")
               for k in self.overridden):
            src += " (--set)"
        if value is dataclasses.MISSING:
            return ConfigError(f"{src}: {key}: {reason}")
        return ConfigError(f"{src}: {key} = {_fmt(value)}: {reason}")

    def unknown(self, key: str, name: str, valid) -> ConfigError:
        prefix = key[: -len(name)]
        close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
        hint = f" (did you mean {prefix}{close[0]}?)" if close else ""
        return self.error(key, "unknown key" + hint)


def _build(cls, raw: Any, prefix: str, ctx: _Ctx):
    if not isinstance(raw, dict):
        raise ctx.error(prefix.rstrip("."), "must be a table", raw)
    checked = {f.name: f for f in dataclasses.fields(cls) if "check" in f.metadata}
    for k in raw:
        if k not in checked:
            raise ctx.unknown(prefix + str(k), str(k), checked)
    kw = {}
    for name, f in checked.items():
        if raw.get(name) is not None:
            try:
                kw[name] = f.metadata["check"](raw[name])
            except _Bad as e:
                raise ctx.error(prefix + name, str(e), raw[name]) from None
    return cls(**kw)


def _resolve(raw: dict, ctx: _Ctx, base_dir: Path, default_name: str) -> Config:
    if not isinstance(raw, dict):
        raise ctx.error("config", "must be a table")
    for k in raw:
        if k not in _TOP:
            raise ctx.unknown(str(k), str(k), _TOP)
    top = _build(Config, {k: raw[k] for k in ("name", "output") if k in raw}, "", ctx)
    name = top.name if "name" in raw else default_name
    sec = {k: _build(cls, raw.get(k, {}), k + ".", ctx) for k, cls in _SECTIONS.items()}

    s = sec["scene"]
    if s.procedural is not None and s.file is not None:
        raise ctx.error("scene.file", "give scene.procedural or scene.file, not both", s.file)
    if s.procedural is None and s.file is None:
        s = dataclasses.replace(s, procedural="straight")
    elif s.file is not None and not s.file.startswith(DATA_PREFIXES):
        s = dataclasses.replace(s, file=str((base_dir / os.path.expanduser(s.file)).resolve()))

    c = sec["camera"]
    auto = c.position is None if c.auto is None else c.auto
    if auto and c.position is not None:
        raise ctx.error("camera.position", "conflicts with camera.auto = true", list(c.position))
    if not auto and c.position is None:
        raise ctx.error("camera.auto", "needs camera.position", False)
    if not auto and c.view is not None:
        raise ctx.error("camera.view", "only used with camera.auto = true", c.view)
    if c.position is not None and c.target is not None:
        d = [t - p for t, p in zip(c.target, c.position)]
        if not any(d):
            raise ctx.error("camera.target", "equals camera.position", list(c.target))
        cross = (d[1] * c.up[2] - d[2] * c.up[1], d[2] * c.up[0] - d[0] * c.up[2],
                 d[0] * c.up[1] - d[1] * c.up[0])
        if math.hypot(*cross) <= 1e-9 * math.hypot(*d) * math.hypot(*c.up):
            raise ctx.error("camera.up", "parallel to the view direction", list(c.up))
    c = dataclasses.replace(c, auto=auto, view=(c.view or "back") if auto else None)

    r = sec["render"]
    if r.rate is None:
        r = dataclasses.replace(r, rate=16 if r.method == "ray" else 4)
    elif r.method == "cone" and r.rate > 8:
        raise ctx.error("render.rate", 'must be an integer in 1..8 for method "cone" (the paper '
                        "uses 1..6)", r.rate)
    if r.method == "cone" and r.cone_points == "chord" and r.coverage != "analytic":
        raise ctx.error("render.cone_points", 'needs render.coverage = "analytic" (the chord is '
                        "the covered stretch the exact area measures)", r.cone_points)

    lights = DEFAULT_LIGHTS
    if "lights" in raw:
        if not isinstance(raw["lights"], list) or not 1 <= len(raw["lights"]) <= 16:
            raise ctx.error("lights", "must be an array of 1..16 tables", raw["lights"])
        lights = tuple(_light(x, f"lights.{i}.", ctx) for i, x in enumerate(raw["lights"]))
    if r.shadows in ("volume", "avsm"):  # light-space grids are orthographic: directional only
        for i, lt in enumerate(lights):
            if lt.kind != "directional":
                raise ctx.error(f"lights.{i}.kind", f'render.shadows = "{r.shadows}" needs '
                                'directional lights (use shadows = "rays")', lt.kind)
    return Config(name=name, output=top.output, scene=s, camera=c, image=sec["image"], render=r,
                  lights=lights, shading=sec["shading"])


def _light(raw: Any, prefix: str, ctx: _Ctx) -> LightConfig:
    light = _build(LightConfig, raw, prefix, ctx)
    need, other = ("direction", "position") if light.kind == "directional" else ("position",
                                                                                 "direction")
    if getattr(light, need) is None:
        raise ctx.error(prefix + need, f'required for kind = "{light.kind}"')
    if getattr(light, other) is not None:
        raise ctx.error(prefix + other, f'not used by kind = "{light.kind}"',
                        list(getattr(light, other)))
    return light


def _apply_override(raw: dict, text: str, source: str) -> str:
    """Set one ``key.sub=value`` in ``raw``; the value is TOML, or else a bare string."""
    key, eq, value_text = text.partition("=")
    key = key.strip()
    parts = key.split(".")
    if not eq or not all(p.strip() for p in parts):
        raise ConfigError(f"{source}: --set {text}: expected key.sub=value")
    try:
        value = tomllib.loads(f"v = {value_text}")["v"]
    except tomllib.TOMLDecodeError:
        value = value_text.strip()
    node: Any = raw
    for i, p in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not p.isdigit() or int(p) > len(node):
                where = ".".join(parts[:i])
                raise ConfigError(f"{source}: --set {key}: {where} has {len(node)} entries "
                                  f"(index 0..{len(node)} to add one)")
            p = int(p)
            if p == len(node):
                node.append({})
        elif not isinstance(node, dict):
            raise ConfigError(f"{source}: --set {key}: {'.'.join(parts[:i])} is not a table")
        elif p == "lights" and "lights" not in node and i == 0 and not last:
            node["lights"] = [{k: v for k, v in _plain(dataclasses.asdict(lt)).items()
                               if v is not None} for lt in DEFAULT_LIGHTS]
        if last:
            node[p] = value
        else:
            if isinstance(node, dict) and p not in node:
                node[p] = {}
            node = node[p]
    return key


def _with_overrides(raw: dict, overrides, source: str) -> tuple[dict, set[str]]:
    return raw, {_apply_override(raw, text, source) for text in overrides}


def load_config(path, overrides=()) -> Config:
    """Read, override (``--set`` strings) and validate a TOML config; ConfigError on any fault."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: invalid TOML: {str(e).splitlines()[0]}") from None
    raw, keys = _with_overrides(raw, overrides, str(path))
    return _resolve(raw, _Ctx(str(path), keys), path.resolve().parent, path.stem)


def config_from_dict(d: dict, overrides=(), source: str = "<dict>", base_dir=None) -> Config:
    """Validate a plain dict (e.g. ``Config.to_dict()`` or a JSON record) into a Config."""
    raw, keys = _with_overrides(copy.deepcopy(d), overrides, source)
    if isinstance(raw, dict):
        # JSON has null where TOML has absence; to_dict writes null for unset optionals.
        raw = {k: ({a: b for a, b in v.items() if b is not None} if isinstance(v, dict) else v)
               for k, v in raw.items() if v is not None}
        if isinstance(raw.get("lights"), list):
            raw["lights"] = [{a: b for a, b in x.items() if b is not None}
                             if isinstance(x, dict) else x for x in raw["lights"]]
    return _resolve(raw, _Ctx(source, keys), Path(base_dir or os.getcwd()), "render")


def default_config() -> Config:
    """The config an empty TOML file gives (``Config()`` leaves ``rate``, ``auto`` unresolved)."""
    return config_from_dict({})


def data_dir() -> Path:
    """The shared hair-data folder: ``$HAIRJAX_DATA``, else the first ``shared/data/hair`` found
    in the working directory, the package's folder, or any folder above them."""
    env = os.environ.get("HAIRJAX_DATA")
    if env:
        return Path(env).expanduser()
    for start in (Path.cwd(), Path(__file__).resolve().parent):
        for d in (start, *start.parents):
            if (d / "shared" / "data" / "hair").is_dir():
                return d / "shared" / "data" / "hair"
    raise ConfigError("no hair data folder: set HAIRJAX_DATA or provide ../shared/data/hair")


def load_hair(scene: SceneConfig):
    """The scene's ``Hair``: grown procedurally, or read from its file (and strand-subsampled)."""
    if scene.file is None:
        from hairjax.scenes import make_scene
        hair = make_scene(scene.procedural or "straight", scale=scene.scale, seed=scene.seed)
    else:
        from hairjax.hairfile import read_hair
        hair = read_hair(scene.path())
        if scene.scale < 1.0:
            hair = subsample_strands(hair, scene.scale, scene.seed)
    if scene.transparency is not None:  # one value for all: no per-point array is kept
        hair = hair.replace(transparency=None, default_transparency=scene.transparency)
    return hair


def subsample_strands(hair, scale: float, seed: int):
    """A seeded random ``scale`` fraction of the strands (at least one), in their file order."""
    s = hair.num_strands
    keep = np.sort(np.random.default_rng(seed).choice(s, max(1, round(scale * s)), replace=False))
    counts = np.diff(hair.strand_offsets)[keep]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(hair.strand_offsets.dtype)
    idx = np.repeat(hair.strand_offsets[keep] - offsets[:-1], counts) + np.arange(offsets[-1])
    pick = {n: getattr(hair, n)[idx] for n in ("thickness", "transparency", "colors")
            if getattr(hair, n) is not None}
    return hair.replace(points=hair.points[idx], strand_offsets=offsets, **pick)


def reference_markdown() -> str:
    """The config reference table (the README embeds it; a test keeps the two equal)."""
    lines = ["| key | default | allowed | meaning |", "|---|---|---|---|",
             ("| `lights` | PEER.md's two directional lights | an array of 1..16 tables | "
              "`[[lights]]` entries replace the defaults |")]
    tables = [("", Config), *((k + ".", c) for k, c in _SECTIONS.items()), ("lights[].",
                                                                           LightConfig)]
    for prefix, cls in tables:
        for f in dataclasses.fields(cls):
            if "check" not in f.metadata:
                continue
            default = "—" if f.default is None else f"`{_fmt(f.default)}`"
            lines.append(f"| `{prefix}{f.name}` | {default} | {f.metadata['check'].doc} | "
                         f"{f.metadata['doc']} |")
    return "\n".join(lines) + "\n"
