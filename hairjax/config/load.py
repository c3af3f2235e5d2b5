"""Config loading: TOML or a plain dict, overridden, validated and resolved into a ``Config``.

Resolution fills the defaults that depend on other fields (``render.rate`` by method,
``camera.auto`` from ``position``, ``camera.view``, ``scene.procedural``) and checks the rules
that span fields; a fault is one ``ConfigError`` line naming the file, the dotted key and the
value: ``configs/x.toml: render.rate = 0: must be an integer in 1..32``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from pathlib import Path
from typing import Any

from hairjax.config.check import Context, check_table, read_toml
from hairjax.config.overrides import with_overrides
from hairjax.config.schema import (
    DATA_PREFIXES,
    DEFAULT_LIGHTS,
    DIRECTIONAL_ONLY,
    SECTIONS,
    TOP_KEYS,
    Config,
    LightConfig,
)

__all__ = ["config_from_dict", "default_config", "load_config"]


def _resolve(raw: dict, ctx: Context, base_dir: Path, default_name: str) -> Config:
    if not isinstance(raw, dict):
        raise ctx.error("config", "must be a table")
    for k in raw:
        if k not in TOP_KEYS:
            raise ctx.unknown(str(k), str(k), TOP_KEYS)
    top = check_table(Config, {k: raw[k] for k in ("name", "output") if k in raw}, "", ctx)
    name = top.name if "name" in raw else default_name
    sec = {k: check_table(cls, raw.get(k, {}), k + ".", ctx) for k, cls in SECTIONS.items()}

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
    cfg = Config(name=name, output=top.output, scene=s, camera=c, image=sec["image"], render=r,
                 lights=lights, shading=sec["shading"])
    if r.shadow_rays == "auto":  # resolved here, so a config says the walk it renders with
        walk = "grid" if all(lt.kind == "directional" for lt in lights) else "bvh"
        r = dataclasses.replace(r, shadow_rays=walk)
        cfg = dataclasses.replace(cfg, render=r)
    if cfg.shadow_source in DIRECTIONAL_ONLY:  # light-space grids are orthographic
        key, other = (("shadow_rays", "bvh") if r.shadows == "rays" else ("shadows", "rays"))
        for i, lt in enumerate(lights):
            if lt.kind != "directional":
                raise ctx.error(f"lights.{i}.kind", f'render.{key} = "{getattr(r, key)}" needs '
                                f'directional lights (use {key} = "{other}")', lt.kind)
    return cfg


def _light(raw: Any, prefix: str, ctx: Context) -> LightConfig:
    light = check_table(LightConfig, raw, prefix, ctx)
    need, other = ("direction", "position") if light.kind == "directional" else ("position",
                                                                                 "direction")
    if getattr(light, need) is None:
        raise ctx.error(prefix + need, f'required for kind = "{light.kind}"')
    if getattr(light, other) is not None:
        raise ctx.error(prefix + other, f'not used by kind = "{light.kind}"',
                        list(getattr(light, other)))
    return light


def load_config(path, overrides=()) -> Config:
    """Read, override (``--set`` strings) and validate a TOML config; ConfigError on any fault."""
    path = Path(path)
    raw, keys = with_overrides(read_toml(path), overrides, str(path))
    return _resolve(raw, Context(str(path), keys), path.resolve().parent, path.stem)


def config_from_dict(d: dict, overrides=(), source: str = "<dict>", base_dir=None) -> Config:
    """Validate a plain dict (e.g. ``Config.to_dict()`` or a JSON record) into a Config."""
    raw, keys = with_overrides(copy.deepcopy(d), overrides, source)
    if isinstance(raw, dict):
        # JSON has null where TOML has absence; to_dict writes null for unset optionals.
        raw = {k: ({a: b for a, b in v.items() if b is not None} if isinstance(v, dict) else v)
               for k, v in raw.items() if v is not None}
        if isinstance(raw.get("lights"), list):
            raw["lights"] = [{a: b for a, b in x.items() if b is not None}
                             if isinstance(x, dict) else x for x in raw["lights"]]
    return _resolve(raw, Context(source, keys), Path(base_dir or os.getcwd()), "render")


def default_config() -> Config:
    """The config an empty TOML file gives (``Config()`` leaves ``rate``, ``auto`` unresolved)."""
    return config_from_dict({})

