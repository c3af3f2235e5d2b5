"""``hairjax fit``: argument errors are one line and exit 2; a short colour fit on the tiny
scene lowers the loss and writes its files."""

import json

import numpy as np
import pytest
from test_grad import RAW

from hairjax.cli import main
from hairjax.config import config_from_dict
from hairjax.diff import differentiable
from hairjax.renderer.output import write_outputs


def _toml(path, hair_color):
    lights = "\n".join(
        "[[lights]]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in light.items())
        for light in RAW["lights"])
    path.write_text(f"""name = "grad"
[scene]
procedural = "straight"
scale = 0.002
[image]
width = 16
height = 16
background = [0.2, 0.3, 0.4]
[render]
method = "cone"
rate = 2
lanes = 128
[shading]
hair_color = {json.dumps(hair_color)}
{lights}
""")
    return path


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    cfg = config_from_dict({**RAW, "shading": {"hair_color": [0.7, 0.4, 0.2]}})
    f, p = differentiable(cfg)
    write_outputs(d, "target", np.asarray(f(p)), {})
    return d, d / "target.exr"


def test_fit_lowers_the_loss_and_writes_its_files(target, capsys):
    d, exr = target
    cfg = _toml(d / "start.toml", [0.5, 0.5, 0.5])
    out = d / "out"
    rc = main(["fit", str(cfg), "--target", str(exr), "--params", "colour", "--steps", "30",
               "--lr", "0.05", "--out", str(out), "--quiet"])
    assert rc == 0
    rec = json.loads((out / "params.json").read_text())
    assert rec["loss_final"] < 0.05 * rec["loss_initial"]
    assert np.allclose(rec["fitted"]["color"], [0.7, 0.4, 0.2], atol=0.05)
    for name in ("before", "after", "target"):
        assert (out / f"{name}.exr").is_file() and (out / f"{name}.png").is_file()
    assert len((out / "loss.csv").read_text().splitlines()) == 32


@pytest.mark.parametrize("extra, message", [
    (["--params", "colour,hue"], "--params 'colour,hue': unknown group 'hue'"),
    (["--params", "colour", "--steps", "0"], "--steps 0: must be at least 1"),
    (["--params", "colour", "--set", "image.width=8"], "image.width x image.height = 8x16"),
])
def test_fit_errors_are_one_line(target, capsys, extra, message):
    d, exr = target
    cfg = _toml(d / "start.toml", [0.5, 0.5, 0.5])
    rc = main(["fit", str(cfg), "--target", str(exr), "--out", str(d / "x"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("hairjax: error: ") and err.count("\n") == 1, err
    assert message in err, err


def test_fit_names_a_missing_target(tmp_path, capsys):
    cfg = _toml(tmp_path / "c.toml", [0.5, 0.5, 0.5])
    rc = main(["fit", str(cfg), "--target", str(tmp_path / "nope.exr"), "--params", "colour",
               "--out", str(tmp_path / "o")])
    assert rc == 2 and "--target" in capsys.readouterr().err


def test_params_index_picks_one_light():
    from hairjax.diff import Params
    from hairjax.diff.fit import group_mask, parse_groups

    p = Params(color=np.ones(3), strand_color=np.ones((4, 3)), ambient=np.ones(()),
               diffuse=np.ones(()), specular=np.ones(()), shininess=np.ones(()),
               light_vec=np.ones((2, 3)), light_intensity=np.ones(2), radius_factor=np.ones(()),
               strand_radius=np.ones(4), points=np.ones((8, 3)))
    names, mask = group_mask(p, parse_groups("light:1,colour"))
    assert names == ("light", "colour")
    assert mask.light_vec.tolist() == [[False] * 3, [True] * 3] and mask.color.all()
    assert mask.points is None and group_mask(p, parse_groups("light"))[1] is None
    with pytest.raises(Exception, match="light:2: light_vec has 2 entries"):
        group_mask(p, parse_groups("light:2"))
