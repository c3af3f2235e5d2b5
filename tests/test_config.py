"""Config loading: defaults, one-line errors naming file and key, overrides, round trips."""

import json
from pathlib import Path

import numpy as np
import pytest

from hairjax import ConfigError, Hair
from hairjax.config import DEFAULT_LIGHTS, config_from_dict, default_config, load_config
from hairjax.config.reference import COMMAND, configs_doc, reference_markdown
from hairjax.scene import load_hair, subsample_strands

ROOT = Path(__file__).resolve().parents[1]
# Render configs; configs/experiments/ holds experiment specs (tests/test_experiments.py).
SHIPPED = sorted(p for p in (ROOT / "configs").rglob("*.toml") if "experiments" not in p.parts)


def write(tmp_path, text: str, name: str = "x.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def error_of(tmp_path, text: str, overrides=()) -> str:
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(p, overrides)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(p)), msg
    return msg


def test_empty_file_gives_the_documented_defaults(tmp_path):
    cfg = load_config(write(tmp_path, "", "my_job.toml"))
    assert cfg.name == "my_job"  # from the file stem
    assert cfg.output == "out"
    assert cfg.scene.procedural == "straight" and cfg.scene.file is None
    assert cfg.scene.radius_factor == 0.4
    assert cfg.camera.auto is True and cfg.camera.view == "back" and cfg.camera.fov == 40.0
    assert (cfg.render.method, cfg.render.rate, cfg.render.bvh) == ("cone", 4, "aabb")
    r = cfg.render
    assert (r.fragments, r.at_nodes, r.cutoff, r.cutoff_factor) == (8, 8, "paper", 1.13)
    assert (r.shadow_threshold, r.obb_factor, r.trbvh_rounds) == (0.05, 15.0, 3)
    assert (r.coverage, r.coverage_rule, r.shading_points) == ("rays5", True, 4)
    assert (r.lanes, r.refill_every, r.tile_pixels) == (2048, 4, 0)
    assert cfg.lights == DEFAULT_LIGHTS
    assert [lt.direction for lt in cfg.lights] == [(-0.4, -0.8, -0.45), (0.7, -0.6, 0.1)]
    assert [lt.intensity for lt in cfg.lights] == [3.0, 1.0]
    assert (cfg.shading.ambient, cfg.shading.diffuse, cfg.shading.specular) == (0.05, 0.8, 0.3)
    assert cfg.shading.shininess == 40.0 and cfg.shading.hair_color is None
    assert default_config().render == cfg.render


def test_ray_method_defaults_to_16x16(tmp_path):
    assert load_config(write(tmp_path, '[render]\nmethod = "ray"')).render.rate == 16


def test_message_format_matches_the_documented_example(tmp_path):
    msg = error_of(tmp_path, "[render]\nrate = 0")
    assert msg == f"{tmp_path / 'x.toml'}: render.rate = 0: must be an integer in 1..32"


BAD = [
    ("[render]\nrate = true", "render.rate = true"),  # a bool is not an int
    ("[render]\nrate = 4.0", "render.rate = 4.0"),
    ("[render]\nrate = 33", "render.rate = 33"),
    ('[render]\nmethod = "cone"\nrate = 9', "render.rate = 9: must be an integer in 1..8"),
    ('[render]\nmethod = "path"', 'render.method = "path"'),
    ('[render]\nbvh = "obb"', 'render.bvh = "obb"'),
    ("[render]\ncutoff_factor = 0.9", "render.cutoff_factor = 0.9"),
    ("[render]\nshadow_threshold = 1.0", "render.shadow_threshold = 1.0"),
    ("[render]\nshading_points = 5", "render.shading_points = 5"),
    ("[render]\nshading_points = 3.0", "render.shading_points = 3.0"),
    ("[render]\ncoverage_rule = 1", "render.coverage_rule = 1"),
    ("[render]\nlanes = 0", "render.lanes = 0"),
    ("[render]\nseed = -1", "render.seed = -1"),
    ("[camera]\nfov = -10", "camera.fov = -10"),
    ("[camera]\nfov = 180", "camera.fov = 180"),
    ("[camera]\nfov = nan", "camera.fov = nan"),
    ("[camera]\nfov = inf", "camera.fov = inf"),
    ("[camera]\nup = [0, 0, 0]", "camera.up = [0, 0, 0]"),
    ("[camera]\nup = [0, 1]", "camera.up = [0, 1]"),
    ('[camera]\nview = "under"', 'camera.view = "under"'),
    ("[camera]\nposition = [0, 1, 0]\nauto = true", "camera.position = [0.0, 1.0, 0.0]"),
    ("[camera]\nauto = false", "camera.auto = false: needs camera.position"),
    ('[camera]\nposition = [0, 1, 0]\nview = "top"', 'camera.view = "top"'),
    ("[camera]\nposition = [0, 1, 0]\ntarget = [0, 1, 0]", "camera.target"),
    ("[camera]\nposition = [0, 5, 0]\ntarget = [0, 0, 0]\nup = [0, 2, 0]", "camera.up"),
    ("[image]\nwidth = 0", "image.width = 0"),
    ("[image]\nheight = 16385", "image.height = 16385"),
    ('[image]\nwidth = "512"', 'image.width = "512"'),
    ("[image]\nbackground = [0, 0, 2]", "image.background = [0, 0, 2]"),
    ("[image]\nbackground = [0, 0, nan]", "image.background"),
    ("[scene]\nscale = 0", "scene.scale = 0"),
    ("[scene]\nscale = 1.5", "scene.scale = 1.5"),
    ("[scene]\nseed = -3", "scene.seed = -3"),
    ("[scene]\nradius_factor = 0", "scene.radius_factor = 0"),
    ("[scene]\ntransparency = 1.5", "scene.transparency = 1.5"),
    ("[scene]\ntransparency = -0.1", "scene.transparency = -0.1"),
    ('[scene]\nprocedural = "bald"', 'scene.procedural = "bald"'),
    ('[scene]\nprocedural = "straight"\nfile = "a.hair"', "scene.file"),
    ('[scene]\nfile = ""', 'scene.file = ""'),
    ("scene = 3", "scene = 3: must be a table"),
    ('name = "a/b"', 'name = "a/b"'),
    ("output = 7", "output = 7"),
    ("[shading]\nshininess = 0", "shading.shininess = 0"),
    ("[shading]\nambient = -1", "shading.ambient = -1"),
    ("[shading]\nhair_color = [1, 1, 1.5]", "shading.hair_color"),
    ("lights = []", "lights = []"),
    ("lights = 3", "lights = 3"),
    ("[[lights]]\ndirection = [0, 0, -1]\nintensity = 0", "lights.0.intensity = 0"),
    ('[[lights]]\nkind = "spot"', 'lights.0.kind = "spot"'),
    ("[[lights]]\nintensity = 2", 'lights.0.direction: required for kind = "directional"'),
    ('[[lights]]\nkind = "point"\ndirection = [0, 0, 1]', "lights.0.position: required"),
    ('[[lights]]\nkind = "point"\nposition = [0, 0, 1]\ndirection = [1, 0, 0]',
     "lights.0.direction = [1.0, 0.0, 0.0]: not used"),
    ("[[lights]]\ndirection = [0, 0, -1]\n[[lights]]\ncolor = [2, 0, 0]", "lights.1.color"),
]


@pytest.mark.parametrize("text,expected", BAD, ids=[b[1][:40] for b in BAD])
def test_bad_values_are_one_line_naming_key_and_value(tmp_path, text, expected):
    assert expected in error_of(tmp_path, text)


@pytest.mark.parametrize("text,expected", [
    ("[render]\nrat = 4", "render.rat: unknown key (did you mean render.rate?)"),
    ("[rendr]\nrate = 4", "rendr: unknown key (did you mean render?)"),
    ("[camera]\nfovy = 30", "camera.fovy: unknown key (did you mean camera.fov?)"),
    ("[[lights]]\ndirection = [0, 0, -1]\nintesity = 2",
     "lights.0.intesity: unknown key (did you mean lights.0.intensity?)"),
    ("[render]\nzzzz = 1", "render.zzzz: unknown key"),
])
def test_unknown_keys_name_the_dotted_path_and_suggest(tmp_path, text, expected):
    msg = error_of(tmp_path, text)
    assert msg.endswith(expected), msg
    if "zzzz" in text:
        assert "did you mean" not in msg


@pytest.mark.parametrize("content", [b"[render\nrate = 1", b"rate = = 2", b"\xff\xfe\x00garbage"])
def test_toml_syntax_errors_are_one_line(tmp_path, content):
    p = tmp_path / "bad.toml"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match=r"bad\.toml: invalid TOML") as e:
        load_config(p)
    assert "\n" not in str(e.value)


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: cannot read") as e:
        load_config(tmp_path / "nope.toml")
    assert "\n" not in str(e.value)


def test_overrides_are_toml_or_bare_strings(tmp_path):
    p = write(tmp_path, "[render]\nrate = 3")
    cfg = load_config(p, ["render.method=ray", "image.background=[1, 1, 0.5]",
                          'name="job"', "render.coverage=analytic", "camera.fov=30"])
    assert cfg.render.method == "ray" and cfg.render.rate == 3  # explicit rate kept
    assert cfg.image.background == (1.0, 1.0, 0.5)
    assert (cfg.name, cfg.render.coverage, cfg.camera.fov) == ("job", "analytic", 30.0)
    assert load_config(p, ['render.method="ray"', "render.rate=16"]).render.rate == 16


def test_overrides_are_validated_and_name_the_key(tmp_path):
    p = write(tmp_path, "")
    assert "(--set): render.rate = 0: must be" in error_of(tmp_path, "", ["render.rate=0"])
    msg = error_of(tmp_path, "", ["render.rat=2"])
    assert msg.endswith("render.rat: unknown key (did you mean render.rate?)")
    for bad in ("render.rate", "=3", "render..rate=2"):
        with pytest.raises(ConfigError, match="expected key.sub=value"):
            load_config(p, [bad])
    with pytest.raises(ConfigError, match="name is not a table"):
        load_config(write(tmp_path, 'name = "a"'), ["name.x=1"])


def test_light_overrides_index_into_the_default_lights(tmp_path):
    p = write(tmp_path, "")
    cfg = load_config(p, ["lights.0.intensity=5"])
    assert cfg.lights[0].intensity == 5.0 and cfg.lights[0].direction == (-0.4, -0.8, -0.45)
    assert cfg.lights[1] == DEFAULT_LIGHTS[1]
    cfg = load_config(p, ['lights.2.kind="point"', "lights.2.position=[0, 0, 30]"])
    assert len(cfg.lights) == 3 and cfg.lights[2].position == (0.0, 0.0, 30.0)
    cfg = load_config(p, ['lights.1={kind="point", position=[0, 0, 9], intensity=50}'])
    assert cfg.lights[0] == DEFAULT_LIGHTS[0] and cfg.lights[1].kind == "point"
    assert load_config(p, ["lights=[{direction=[0, 0, -1]}]"]).lights[0].direction == (0, 0, -1)
    with pytest.raises(ConfigError, match=r"--set lights.5.color: lights has 2 entries"):
        load_config(p, ["lights.5.color=[1, 0, 0]"])


def test_scene_file_paths_resolve_against_the_config_folder(tmp_path, monkeypatch):
    sub = tmp_path / "cfgs"
    sub.mkdir()
    cfg = load_config(write(sub, '[scene]\nfile = "../data/a.hair"'))
    assert cfg.scene.path() == (tmp_path / "data" / "a.hair").resolve()
    monkeypatch.setenv("HAIRJAX_DATA", str(tmp_path / "hd"))
    for spelling in ("hairjax-data:s.hair", "${HAIRJAX_DATA}/s.hair"):
        cfg = load_config(write(sub, f'[scene]\nfile = "{spelling}"'))
        assert cfg.scene.file == spelling  # kept symbolic: the config stays portable
        assert cfg.scene.path() == tmp_path / "hd" / "s.hair"


CUSTOM = """
name = "custom"
output = "results"
[scene]
file = "/tmp/some.hair"
scale = 0.25
seed = 7
[camera]
position = [1, 2, 3]
up = [0, 1, 0]
fov = 25
[image]
width = 64
height = 32
background = [0.1, 0.2, 0.3]
[render]
method = "ray"
cutoff = "exact"
shadows = "rays"
[[lights]]
kind = "point"
position = [0, 10, 0]
color = [1, 0.5, 0.25]
intensity = 100
[shading]
hair_color = [0.2, 0.1, 0.05]
"""


@pytest.mark.parametrize("text", ["", CUSTOM, '[camera]\nview = [1, 1, 0]\nfov = 10'])
def test_to_dict_round_trips_through_json(tmp_path, text):
    cfg = load_config(write(tmp_path, text))
    d = json.loads(json.dumps(cfg.to_dict()))
    assert config_from_dict(d) == cfg
    assert d["render"]["rate"] == cfg.render.rate  # resolved, not null


@pytest.mark.parametrize("path", SHIPPED, ids=[str(p.relative_to(ROOT)) for p in SHIPPED])
def test_every_shipped_config_loads_and_round_trips(path):
    cfg = load_config(path)
    assert config_from_dict(cfg.to_dict()) == cfg


def test_shipped_scene_configs_cover_the_six_scenes():
    names = {p.stem for p in (ROOT / "configs" / "scenes").glob("*.toml")}
    assert {"curly", "dark_straight", "natural", "straight", "wavy", "wavy_thin"} <= names
    assert load_config(ROOT / "configs" / "scenes" / "straight_real.toml").scene.file == (
        "hairjax-data:straight.hair")


def test_shipped_scene_configs_render_with_the_default_tree():
    # The AABB tree renders faster (README, "AABB leaves by default"); a scene config naming the
    # hybrid would hand its users, and gpu_check.py, the slower one.
    default = config_from_dict({}).render.bvh
    for p in sorted((ROOT / "configs" / "scenes").glob("*.toml")):
        assert load_config(p).render.bvh == default == "aabb", p.name


def test_readme_points_to_the_generated_config_reference():
    assert "docs/configs.md" in (ROOT / "README.md").read_text()


def test_docs_configs_md_is_generated_from_the_current_schema():
    doc = (ROOT / "docs" / "configs.md").read_text()
    assert doc == configs_doc(), f"regenerate with: {COMMAND}"
    assert COMMAND in doc and reference_markdown() in doc
    # every key of every table has its row
    for key in ("`render.rate`", "`scene.file`", "`lights[].intensity`", "`shading.shininess`"):
        assert f"| {key} |" in doc


def _hair(counts, seed=0):
    rng = np.random.default_rng(seed)
    off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    p = int(off[-1])
    return Hair(points=rng.normal(size=(p, 3)).astype(np.float32), strand_offsets=off,
                thickness=rng.uniform(0.1, 1, p).astype(np.float32),
                colors=rng.uniform(size=(p, 3)).astype(np.float32))


def test_subsample_strands_keeps_whole_strands_deterministically():
    hair = _hair([3, 5, 2, 4, 6, 3, 2, 7, 4, 5])
    sub = subsample_strands(hair, 0.3, seed=1)
    assert sub.num_strands == 3 and sub.strand_offsets[-1] == sub.num_points
    same = subsample_strands(hair, 0.3, seed=1)
    np.testing.assert_array_equal(sub.points, same.points)
    starts = {tuple(hair.points[o]): s for s, o in enumerate(hair.strand_offsets[:-1])}
    for s in range(sub.num_strands):
        a, b = sub.strand_offsets[s], sub.strand_offsets[s + 1]
        orig = starts[tuple(sub.points[a])]
        o0, o1 = hair.strand_offsets[orig], hair.strand_offsets[orig + 1]
        np.testing.assert_array_equal(sub.points[a:b], hair.points[o0:o1])
        np.testing.assert_array_equal(sub.thickness[a:b], hair.thickness[o0:o1])
        np.testing.assert_array_equal(sub.colors[a:b], hair.colors[o0:o1])
    assert subsample_strands(hair, 1e-6, 0).num_strands == 1


def test_with_render_replaces_only_render_fields():
    cfg = default_config()
    swept = cfg.with_render(method="ray", rate=3)
    assert (swept.render.method, swept.render.rate) == ("ray", 3)
    assert swept.render.fragments == cfg.render.fragments
    assert (swept.scene, swept.image, swept.lights) == (cfg.scene, cfg.image, cfg.lights)
    assert (cfg.render.method, cfg.render.rate) == ("cone", 4)  # the original is unchanged


def test_scene_transparency_replaces_the_files_and_the_grooms(tmp_path):
    from hairjax.hairfile import write_hair

    hair = _hair([3, 5, 2, 4]).replace(
        transparency=np.linspace(0.1, 0.9, 14).astype(np.float32))
    write_hair(tmp_path / "h.hair", hair)
    cfg = config_from_dict({"scene": {"file": str(tmp_path / "h.hair")}})
    np.testing.assert_allclose(load_hair(cfg.scene).transparency, hair.transparency)
    opaque = load_hair(config_from_dict({"scene": {"file": str(tmp_path / "h.hair"),
                                                   "transparency": 0}}).scene)
    assert opaque.transparency is None and opaque.default_transparency == 0.0
    np.testing.assert_array_equal(opaque.points, hair.points)
    groom = load_hair(config_from_dict({"scene": {"procedural": "straight", "scale": 0.01,
                                                  "transparency": 0.5}}).scene)
    assert groom.transparency is None and groom.default_transparency == 0.5
