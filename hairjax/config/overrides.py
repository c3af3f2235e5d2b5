"""``--set key.sub=value`` overrides, applied to the raw TOML table before validation."""

from __future__ import annotations

import dataclasses
import tomllib
from typing import Any

from hairjax.config.check import plain
from hairjax.config.schema import DEFAULT_LIGHTS
from hairjax.errors import ConfigError

__all__ = ["apply_override", "with_overrides"]


def apply_override(raw: dict, text: str, source: str) -> str:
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
            node["lights"] = [{k: v for k, v in plain(dataclasses.asdict(lt)).items()
                               if v is not None} for lt in DEFAULT_LIGHTS]
        if last:
            node[p] = value
        else:
            if isinstance(node, dict) and p not in node:
                node[p] = {}
            node = node[p]
    return key


def with_overrides(raw: dict, overrides, source: str) -> tuple[dict, set[str]]:
    """``raw`` with every override applied in place, and the set of dotted keys they set."""
    return raw, {apply_override(raw, text, source) for text in overrides}

