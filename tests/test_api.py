"""The public Python entry points: ``hairjax.render``, ``hairjax.prepare``, ``hairjax.load_config``,
and the README's Python example, run as it is written there."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hairjax

ROOT = Path(__file__).resolve().parents[1]


def readme_example() -> str:
    """The README's first ```python block."""
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.DOTALL)
    assert blocks, "README.md has no ```python block"
    return blocks[0]


def test_import_hairjax_does_not_start_jax():
    # the CLI sets XLA's host device count before jax starts; importing the package (and
    # naming its lazy attributes in __all__) must leave jax unimported
    code = "import sys, hairjax; hairjax.__all__; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"


def test_render_prepare_and_overrides_from_a_path_and_a_config():
    sets = ["image.width=64", "image.height=64", "scene.scale=0.02", "render.rate=1"]
    cfg = hairjax.load_config(ROOT / "configs" / "default.toml", sets)
    scene = hairjax.prepare(cfg)
    a = hairjax.render(cfg, scene)
    assert isinstance(a, hairjax.RenderResult) and isinstance(scene, hairjax.Scene)
    assert a.image.shape == (64, 64, 3) and a.image.dtype == np.float32
    assert 0.0 < a.alpha.mean() < 1.0  # hair and background both in frame
    b = hairjax.render(str(ROOT / "configs" / "default.toml"), scene, overrides=sets)
    np.testing.assert_array_equal(a.image, b.image)  # a path with overrides: the same render
    c = hairjax.render(cfg, scene, overrides=["image.background=[1,1,1]"])
    assert (c.image >= a.image).all() and (c.image > a.image).any()  # background shows through
    srgb = a.srgb()
    assert srgb.shape == (64, 64, 3) and srgb.min() >= 0.0 and srgb.max() <= 1.0


def test_differentiable_is_a_public_name():
    from hairjax.diff import api

    assert hairjax.differentiable is api.differentiable and "differentiable" in dir(hairjax)


def test_render_rejects_what_is_not_a_config():
    with pytest.raises(TypeError, match="a config is a hairjax.config.Config"):
        hairjax.render(42)
    with pytest.raises(AttributeError, match="no attribute 'rendr'"):
        hairjax.rendr  # noqa: B018


def test_the_readme_python_example_renders_the_default_job(monkeypatch):
    import matplotlib

    matplotlib.use("Agg")  # plt.show() does nothing without a display
    monkeypatch.chdir(ROOT)
    # The example runs as written; only the job is made small (a 64x64 frame of a tenth of the
    # strands, shapes the other tests of this file compile), since the code path is the same.
    full = hairjax.load_config
    small = ["image.width=64", "image.height=64", "scene.scale=0.02", "render.rate=1"]
    monkeypatch.setattr(hairjax, "load_config", lambda path, overrides=(): full(
        path, [*small, *overrides]))
    scope: dict = {}
    exec(compile(readme_example(), "README.md", "exec"), scope)  # noqa: S102 (our README)
    result = scope["result"]
    assert result.image.shape == (64, 64, 3) and isinstance(result, hairjax.RenderResult)
    assert result.alpha.max() > 0.5  # the groom is in the picture
