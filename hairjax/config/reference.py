"""The reference of every render-config key, generated from the schema.

``reference_markdown()`` is the key table; ``configs_doc()`` is docs/configs.md (the table and
the notes it needs), which a test keeps current. Regenerate it with::

    python -m hairjax.config.reference > docs/configs.md
"""

from __future__ import annotations

import dataclasses

from hairjax.config.check import toml_repr
from hairjax.config.schema import SECTIONS, Config, LightConfig

__all__ = ["configs_doc", "reference_markdown"]

COMMAND = "python -m hairjax.config.reference > docs/configs.md"


def reference_markdown() -> str:
    """The config reference table: one row per key, its default, what it allows, its meaning."""
    lines = ["| key | default | allowed | meaning |", "|---|---|---|---|",
             ("| `lights` | two directional lights (docs/peer.md) | an array of 1..16 tables | "
              "`[[lights]]` entries replace the defaults |")]
    tables = [("", Config), *((k + ".", c) for k, c in SECTIONS.items()), ("lights[].",
                                                                          LightConfig)]
    for prefix, cls in tables:
        for f in dataclasses.fields(cls):
            if "check" not in f.metadata:
                continue
            default = "—" if f.default is None else f"`{toml_repr(f.default)}`"
            lines.append(f"| `{prefix}{f.name}` | {default} | {f.metadata['check'].doc} | "
                         f"{f.metadata['doc']} |")
    return "\n".join(lines) + "\n"


def configs_doc() -> str:
    """docs/configs.md: a header naming the generating command, then the reference table."""
    return ("# Render config reference\n\n"
            f"Generated from `hairjax/config/schema.py` by `{COMMAND}`; do not edit by hand.\n\n"
            "A render config is a TOML file (`configs/*.toml`); every key is optional, and "
            "`--set key.sub=value` overrides one on the command line. A bad key or value is one "
            "error line naming the file, the key and the value.\n\n"
            "`camera` frames the scene's bounding box automatically unless `position` is given; "
            "views are directions from the target toward the camera in a z-up world (`back` = +y, "
            "the peer benchmark's view of straight.hair, docs/peer.md; `front` = -y, the "
            "procedural grooms' face; `side` = +x; `top` = +z; or `+x`..`-z`, or 3 numbers). "
            "Paths in `scene.file` are relative to the config's folder.\n\n"
            + reference_markdown())


if __name__ == "__main__":
    print(configs_doc(), end="")
