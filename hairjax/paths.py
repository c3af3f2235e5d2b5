"""Where hairjax keeps its caches: ``$XDG_CACHE_HOME/hairjax/NAME``, else ``~/.cache/hairjax/NAME``.

A cache's own variable (``HAIRJAX_XLA_CACHE``, ``HAIRJAX_EXPERIMENT_CACHE``) names its folder
outright and wins over both.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir"]


def cache_dir(name: str, env: str | None = None) -> Path:
    """The folder of cache ``name``: ``$env`` when set and non-empty, else under the user's cache
    home (``$XDG_CACHE_HOME`` when set to an absolute path, as the XDG spec asks, else
    ``~/.cache``)."""
    if env and os.environ.get(env):
        return Path(os.environ[env]).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    home = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return home / "hairjax" / name
