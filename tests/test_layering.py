"""The package's rooms import only from their own layer or the layers below it.

geometry < bvh < fragments < traverse < shadows < renderer < experiments < cli, on a base of data modules
(errors, hair I/O, scenes, config). Read from the source with ``ast``, function-level imports
included, so a lazy import cannot hide an upward dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "hairjax"

# Each room (a top-level module or package of hairjax) and its layer, lowest first.
LAYERS = {
    "errors": 0, "paths": 0, "hair": 0, "hairfile": 0, "scenes": 0,
    "config": 0, "scene": 0, "oracle": 0, "provenance": 0,
    "geometry": 1,
    "bvh": 2,
    "fragments": 3,
    "traverse": 4,
    "camera": 5, "shadows": 5,
    "renderer": 6,
    "experiments": 7, "bench": 7, "peer": 7, "diff": 7,
    "runtime": 8, "cluster": 8, "cli": 8, "api": 8,
    "__init__": 9,  # the public names, each loaded on first use
}


def room_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0].removesuffix(".py")


def imported_rooms(path: Path, text: str | None = None):
    """(line, room) of every ``hairjax.<room>`` import in ``path`` (or in ``text``, read as that
    file), relative ones resolved."""
    tree = ast.parse(path.read_text() if text is None else text, str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the file's own package
                names = [".".join(path.relative_to(PACKAGE.parent).parts[:-node.level]
                                  + ((node.module,) if node.module else ()))]
            else:
                names = [node.module or ""]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "hairjax" and len(parts) > 1:
                yield node.lineno, parts[1]


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_room_has_a_layer():
    rooms = {room_of(p) for p in SOURCES}
    assert rooms <= set(LAYERS), f"rooms without a layer: {sorted(rooms - set(LAYERS))}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_imports_from_a_layer_above_it(path):
    own = room_of(path)
    upward = [f"line {line}: hairjax.{room} (layer {LAYERS[room]} > {own}'s {LAYERS[own]})"
              for line, room in imported_rooms(path) if LAYERS.get(room, 99) > LAYERS[own]]
    assert not upward, f"{path.relative_to(PACKAGE)} imports upward: " + "; ".join(upward)


def test_the_check_sees_upward_imports():
    # the rule itself can fail: a traversal module importing the renderer, lazily or relatively
    probe = PACKAGE / "traverse" / "probe.py"
    src = "def f():\n    from hairjax.renderer import driver\n\nfrom ..cli import main\n"
    assert [room for _, room in sorted(imported_rooms(probe, src))] == ["renderer", "cli"]
    assert LAYERS["renderer"] > LAYERS["traverse"] and LAYERS["cli"] > LAYERS["traverse"]
