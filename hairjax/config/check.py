"""The validation kit that render configs and experiment specs share.

A field declares its rule once with :func:`checked_field` (default, :class:`Check`, meaning); the
loader runs the checks, :class:`Context` turns a failed one into a ``ConfigError`` line naming the
file, the dotted key and the value, and the reference tables print the same ``doc`` strings, so
the error text and the documentation cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import field
from pathlib import Path
from typing import Any

from hairjax.errors import ConfigError

__all__ = [
    "BOOL",
    "FILE_NAME",
    "STRING",
    "BadValue",
    "Check",
    "Context",
    "check_table",
    "checked_field",
    "choice",
    "integer",
    "is_number",
    "number",
    "plain",
    "read_toml",
    "toml_repr",
    "vec3",
]


class BadValue(Exception):
    """A check's verdict; :class:`Context` turns it into a ConfigError naming file and key."""


def toml_repr(v: Any) -> str:
    """A value as TOML would spell it, kept on one line and at most 80 characters."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, str):
        s = '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    elif isinstance(v, float):
        s = repr(v)
    elif isinstance(v, (list, tuple)):
        s = "[" + ", ".join(toml_repr(x) for x in v) + "]"
    elif isinstance(v, dict):
        s = "{" + ", ".join(f"{k} = {toml_repr(x)}" for k, x in v.items()) + "}"
    else:
        s = str(v).replace("\n", " ")
    return s if len(s) <= 80 else s[:77] + "..."


def is_number(v: Any) -> bool:
    """A finite int or float; ``type()`` rather than isinstance, as a bool is not a number here."""
    return type(v) in (int, float) and math.isfinite(v)


class Check:
    """A field's rule: ``doc`` (for the error and the reference), ``ok`` and a normaliser."""

    def __init__(self, doc: str, ok, conv=lambda v: v):
        self.doc, self.ok, self.conv = doc, ok, conv

    def __call__(self, v):
        if not self.ok(v):
            raise BadValue(f"must be {self.doc}")
        return self.conv(v)


def integer(lo: int, hi: int | None = None) -> Check:
    """An int in ``lo..hi`` (``hi`` None: no upper bound)."""
    return Check(f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}",
                 lambda v: type(v) is int and v >= lo and (hi is None or v <= hi))


def number(lo=None, hi=None, lo_open=False, hi_open=False) -> Check:
    """A finite number in the (half-)open or closed range, normalised to float."""
    if lo is not None and hi is not None:
        doc = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    else:
        doc = f"{'>' if lo_open else '>='} {lo:g}" if lo is not None else ""
    return Check(f"a finite number {doc}".strip(), lambda v: is_number(v)
                 and (lo is None or (v > lo if lo_open else v >= lo))
                 and (hi is None or (v < hi if hi_open else v <= hi)), float)


def vec3(lo=None, hi=None, nonzero=False) -> Check:
    """Three numbers (each in ``[lo, hi]`` when given), normalised to a float tuple."""
    doc = "3 numbers" + (f" in [{lo:g}, {hi:g}]" if lo is not None else "")
    return Check(doc + (", not all zero" if nonzero else ""), lambda v: isinstance(v, list | tuple)
                 and len(v) == 3 and all(is_number(x) and (lo is None or lo <= x <= hi) for x in v)
                 and (not nonzero or any(v)), lambda v: tuple(float(x) for x in v))


def choice(*options) -> Check:
    """One of ``options``, type-exact, so that 3.0 or true never pass for an integer option."""
    return Check("one of " + ", ".join(toml_repr(o) for o in options),
                 lambda v: any(type(v) is type(o) and v == o for o in options))


BOOL = Check("true or false", lambda v: type(v) is bool)
STRING = Check("a non-empty string", lambda v: isinstance(v, str) and bool(v.strip()))
FILE_NAME = Check("a file name without path separators", lambda v: isinstance(v, str)
                  and bool(v.strip()) and not set(v) & set("/\\") and v not in (".", ".."))


def checked_field(default, check: Check, doc: str):
    """A dataclass field carrying its check and its one-line meaning in the metadata."""
    return field(default=default, metadata={"check": check, "doc": doc})


def plain(v):
    """Tuples as lists, recursively: ``dataclasses.asdict`` output as JSON-able data."""
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v


class Context:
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
        return ConfigError(f"{src}: {key} = {toml_repr(value)}: {reason}")

    def unknown(self, key: str, name: str, valid) -> ConfigError:
        prefix = key[: -len(name)]
        close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
        hint = f" (did you mean {prefix}{close[0]}?)" if close else ""
        return self.error(key, "unknown key" + hint)


def check_table(cls, raw: Any, prefix: str, ctx: Context):
    """``cls`` built from the TOML table ``raw``, each present key run through its check."""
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
            except BadValue as e:
                raise ctx.error(prefix + name, str(e), raw[name]) from None
    return cls(**kw)


def read_toml(path: Path) -> dict:
    """A TOML file's table; an unreadable or malformed file is one ConfigError line."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: invalid TOML: {str(e).splitlines()[0]}") from None
