"""The render config's schema: frozen dataclasses, one per TOML table.

Every field is declared once, with its default, its check and its meaning
(:func:`~hairjax.config.check.checked_field`); the loader (:mod:`hairjax.config.load`), its error
messages and the key reference (:mod:`hairjax.config.reference`, docs/configs.md) all read those
declarations.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from hairjax.config.check import (
    BOOL,
    FILE_NAME,
    STRING,
    Check,
    checked_field,
    choice,
    integer,
    number,
    plain,
    toml_repr,
    vec3,
)
from hairjax.errors import ConfigError

__all__ = [
    "DATA_PREFIXES",
    "DEFAULT_LIGHTS",
    "SCENE_NAMES",
    "SECTIONS",
    "TOP_KEYS",
    "VIEWS",
    "CameraConfig",
    "Config",
    "ImageConfig",
    "LightConfig",
    "RenderConfig",
    "SceneConfig",
    "ShadingConfig",
    "procedural_names",
]

# The paper's six scenes, as the error messages list them (scenes.scene_names() decides).
SCENE_NAMES = ("curly", "dark_straight", "natural", "straight", "wavy", "wavy_thin")
DATA_PREFIXES = ("hairjax-data:", "${HAIRJAX_DATA}")
# Directions from the target toward the camera, for a z-up world. scenes.py's grooms face -y
# ("front"); the peer benchmark's view of straight.hair (docs/peer.md) looks from +y, hence the
# default "back".
VIEWS = {"front": (0.0, -1.0, 0.0), "back": (0.0, 1.0, 0.0), "side": (1.0, 0.0, 0.0),
         "top": (0.0, 0.0, 1.0), "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
         "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0), "+z": (0.0, 0.0, 1.0),
         "-z": (0.0, 0.0, -1.0)}


def procedural_names() -> tuple[str, ...]:
    """The procedural scene names (``hairjax.scenes``'s; imported here, not at the top, since
    the grooms' module reads configs too)."""
    from hairjax.scenes import scene_names

    return tuple(scene_names())


_f = checked_field  # short, as it heads every declaration below

_scene_name = Check("one of " + ", ".join(toml_repr(n) for n in SCENE_NAMES),
                    lambda v: isinstance(v, str) and v in procedural_names())
_view = Check(", ".join(toml_repr(n) for n in VIEWS) + " or 3 numbers, not all zero (the "
              "target-to-camera direction)",
              lambda v: v in VIEWS if isinstance(v, str) else vec3(nonzero=True).ok(v),
              lambda v: v if isinstance(v, str) else tuple(float(x) for x in v))


@dataclass(frozen=True)
class SceneConfig:
    """``[scene]``: what to render: a procedural groom or a ``.hair`` file."""

    procedural: str | None = _f(None, _scene_name, "procedural groom name (default "
                                "\"straight\" when `file` is absent too)")
    file: str | None = _f(None, STRING, "path to a .hair file; relative to the config's folder; "
                          "a `hairjax-data:` or `${HAIRJAX_DATA}` prefix means the data folder")
    scale: float = _f(1.0, number(0.0, 1.0, lo_open=True), "fraction of the strands to keep "
                      "(procedural: fewer strands grown; file: a seeded random subset)")
    seed: int = _f(0, integer(0, 2**31 - 1), "seed of the groom (or of the file's strand subset)")
    radius_factor: float = _f(0.4, number(0.0, lo_open=True), "radius = factor x thickness (0.4 as "
                              "the paper's original code)")
    transparency: float | None = _f(None, number(0.0, 1.0), "replaces every segment's "
                                    "transparency (0: opaque hair, as Mitsuba's curves); absent: "
                                    "the file's or the groom's")

    def path(self) -> Path:
        """The resolved ``.hair`` path; ConfigError if it needs a data folder that is absent."""
        if self.file is None:
            raise ConfigError("scene: procedural scene has no file")
        for prefix in DATA_PREFIXES:
            if self.file.startswith(prefix):
                from hairjax.scene import data_dir  # scene imports nothing from config

                try:
                    return data_dir() / self.file[len(prefix):].lstrip("/\\")
                except ConfigError as e:
                    raise ConfigError(f"scene.file = {toml_repr(self.file)}: {e}") from None
        return Path(self.file)


@dataclass(frozen=True)
class CameraConfig:
    """``[camera]``: a pinhole camera; placed automatically around the scene unless positioned."""

    position: tuple[float, float, float] | None = _f(None, vec3(), "eye position (absent: auto)")
    target: tuple[float, float, float] | None = _f(None, vec3(), "look-at point (absent: the "
                                                   "scene's bounding-box centre)")
    up: tuple[float, float, float] = _f((0.0, 0.0, 1.0), vec3(nonzero=True), "up direction")
    fov: float = _f(40.0, number(0.0, 180.0, True, True), "vertical field of view, degrees")
    auto: bool | None = _f(None, BOOL, "frame the scene's bounding box (default: true when "
                           "`position` is absent)")
    view: str | tuple[float, float, float] | None = _f(None, _view, "auto framing: side to look "
                                                       "from (default \"back\" = +y)")


@dataclass(frozen=True)
class ImageConfig:
    """``[image]``: output size and the colour behind the hair."""

    width: int = _f(512, integer(1, 16384), "pixels")
    height: int = _f(512, integer(1, 16384), "pixels")
    background: tuple[float, float, float] = _f((0.0, 0.0, 0.0), vec3(0.0, 1.0),
                                                "linear RGB (black, as the peer benchmark's "
                                                "Mitsuba scene)")


@dataclass(frozen=True)
class RenderConfig:
    """``[render]``: the method and the paper's constants, each a named field."""

    method: str = _f("cone", choice("ray", "cone"), "stochastic ray-traced reference or cone "
                     "tracing")
    rate: int | None = _f(None, integer(1, 32), "N for NxN super-sampling (default 16 for ray, 4 "
                          "for cone; cone allows 1..8, the paper uses 1..6)")
    # "aabb" by default: the hybrid is slower to render (the paper's Table 5: 0.71-0.78x on its
    # GPU; under vmap a step computes a cylinder test whether or not the leaf's box was hit:
    # README, "AABB leaves by default"), and the Tables 2-4 runners use AABB too.
    bvh: str = _f("aabb", choice("aabb", "hybrid"), "BVH leaves: AABBs only, or AABB/OBB mix "
                  "(the paper's hybrid: fewer primitive tests, slower renders)")
    seed: int = _f(0, integer(0, 2**31 - 1), "seed of the sub-pixel jitter")
    fragments: int = _f(8, integer(1, 64), "closest fragments kept per sample")
    at_nodes: int = _f(8, integer(1, 64), "adaptive-transparency nodes per sample")
    cutoff: str = _f("paper", choice("paper", "exact"), "culling: nearest hit x factor, or the "
                     "k-th closest hit")
    cutoff_factor: float = _f(1.13, number(1.0), "the paper's cut-off factor")
    shadow_threshold: float = _f(0.05, number(0.0, 1.0, True, True), "shadow rays stop below this "
                                 "transmittance")
    shadow_min_weight: float = _f(0.0, number(0.0, 1.0), "shadow rays only from fragments that "
                                  "add more than this to the pixel (weight x visibility); 0 skips "
                                  "exactly the hidden ones: the image is unchanged")
    shadow_per: str = _f("point", choice("point", "fragment"), "cone: one light transmittance "
                         "per shading point (the paper's), or one per fragment, at its most "
                         "central real point and shared by its points (shading_points times "
                         "fewer shadow rays)")
    obb_factor: float = _f(15.0, number(0.0, lo_open=True), "hybrid BVH: OBB leaf when AABB volume "
                           "> factor x OBB volume")
    obb_storage: str = _f("derived", choice("derived", "matrix"), "hybrid BVH: OBB leaf frames "
                          "rebuilt from the leaf's segment (1 B/node), or stored 3x4 matrices "
                          "(the paper's, 56 B/OBB leaf + 4 B/node)")
    trbvh_rounds: int = _f(3, integer(0, 64), "treelet-reconstruction rounds")
    coverage: str = _f("rays5", choice("rays5", "analytic"), "cone coverage: the paper's 5 rays, "
                       "or the exact area")
    coverage_rule: bool = _f(True, BOOL, "original code's rule: discard coverage <= 0.3, store "
                             "(hits + 0.2) / 5")
    shading_points: int = _f(4, choice(3, 4), "hit points shaded per cone fragment")
    cone_points: str = _f("spiral", choice("spiral", "chord"), "where a cone fragment is "
                          "shaded: at the spiral rays' hits (the paper's), or spread over the "
                          "covered part of the hair, along and across it (analytic coverage "
                          "only)")
    composite: str = _f("at", choice("at", "mask"), "cone: each fragment's visibility from the "
                        "adaptive-transparency curve (the paper's), or from a 32-point coverage "
                        "mask of the cone's disc (who hides whom), scaled to AT's alpha")
    shadows: str = _f("rays", choice("rays", "volume", "avsm"), "light transmittance: shadow "
                      "rays from every shading point (the paper's), a volumetric shadow map per "
                      "directional light, or an adaptive volumetric shadow map per directional "
                      "light (segments splatted to light-space texels, compressed "
                      "transmittance curves)")
    shadow_rays: str = _f("auto", choice("auto", "bvh", "grid"), "shadows = \"rays\": what the "
                          "shadow rays walk to find the hair they cross: the BVH (the paper's), "
                          "or a light-space grid per directional light whose texels list the "
                          "segments over them (the same hits, about 2x faster); auto: the grid "
                          "when every light is directional, else the BVH")
    light_grid: int = _f(0, integer(0, 2048), "shadow_rays = \"grid\": texels per light-space "
                         "axis (0: the finest power of two at which a segment covers at most 20 "
                         "texels on average, 10 where the grid's sort keys cannot pack its "
                         "texels and segments into 32 bits)")
    shadow_grid: int = _f(128, integer(4, 512), "shadows = \"volume\": grid nodes (slices) per "
                          "light-space axis; memory 4 N^3 bytes per light")
    avsm_resolution: int = _f(256, integer(2, 2048), "shadows = \"avsm\": texels per light-space "
                              "axis (at most 2048: a fragment's 32-bit sort key keeps 9 bits of "
                              "depth there)")
    avsm_nodes: int = _f(8, integer(1, 64), "shadows = \"avsm\": transmittance-curve nodes per "
                         "texel; memory 8 R^2 N bytes per light")
    lanes: int = _f(2048, integer(1, 1 << 20), "traversal lane-pool size")
    refill_every: int = _f(4, integer(1, 1024), "steps between lane refills")
    tile_pixels: int = _f(0, integer(0, 1 << 26), "pixels per tile (0: choose from "
                          "memory_budget_mb)")
    tile_samples: int = _f(0, integer(0, 1 << 26), "samples a tile holds (0: its pixels x rate^2); "
                           "renders of any rate with the same value share compiled passes, the "
                           "unused samples are padding that costs no traversal")
    memory_budget_mb: int = _f(2048, integer(1, 1 << 20), "memory a tile may use, MiB")


@dataclass(frozen=True)
class LightConfig:
    """``[[lights]]``: one light; the default config has two directional lights (docs/peer.md)."""

    kind: str = _f("directional", choice("directional", "point"), "light type")
    direction: tuple[float, float, float] | None = _f(None, vec3(nonzero=True), "directional: "
                                                      "direction the light travels (any length)")
    position: tuple[float, float, float] | None = _f(None, vec3(), "point: light position")
    color: tuple[float, float, float] = _f((1.0, 1.0, 1.0), vec3(0.0, 1.0), "linear RGB")
    intensity: float = _f(1.0, number(0.0, lo_open=True), "irradiance (directional) or intensity")


DEFAULT_LIGHTS = (
    LightConfig(direction=(-0.4, -0.8, -0.45), intensity=3.0),
    LightConfig(direction=(0.7, -0.6, 0.1), intensity=1.0),
)


@dataclass(frozen=True)
class ShadingConfig:
    """``[shading]``: the Phong model's weights."""

    ambient: float = _f(0.05, number(0.0), "ambient weight")
    diffuse: float = _f(0.8, number(0.0), "diffuse weight")
    specular: float = _f(0.3, number(0.0), "specular weight")
    shininess: float = _f(40.0, number(0.0, lo_open=True), "Phong exponent")
    hair_color: tuple[float, float, float] | None = _f(None, vec3(0.0, 1.0), "overrides the "
                                                       "hair's own colours (linear RGB)")


@dataclass(frozen=True)
class Config:
    """A whole render config: top-level ``name`` and ``output`` plus one object per table.

    Build it with :func:`~hairjax.config.load_config` or
    :func:`~hairjax.config.config_from_dict`, which resolve the defaults that depend on other
    fields (``render.rate``, ``camera.auto``, ``camera.view``, ``scene.procedural``).
    """

    name: str = _f("render", FILE_NAME, "output file stem (default: the config file's stem)")
    output: str = _f("out", STRING, "output folder (relative to the working directory)")
    scene: SceneConfig = SceneConfig()
    camera: CameraConfig = CameraConfig()
    image: ImageConfig = ImageConfig()
    render: RenderConfig = RenderConfig()
    lights: tuple[LightConfig, ...] = DEFAULT_LIGHTS
    shading: ShadingConfig = ShadingConfig()

    @property
    def shadow_source(self) -> str:
        """The light-transmittance source this config renders with (``hairjax.shadows``), the
        one rule over ``render.shadows`` and ``render.shadow_rays``: "volume" or "avsm" (a
        shadow map), else the shadow rays' walk, "bvh" or "grid" ("auto": the grid where every
        light is directional)."""
        r = self.render
        if r.shadows != "rays":
            return r.shadows
        if r.shadow_rays == "auto":  # resolved when loaded; here for a Config built in code
            return "grid" if all(lt.kind == "directional" for lt in self.lights) else "bvh"
        return r.shadow_rays

    def to_dict(self) -> dict:
        """The full resolved config as plain JSON-able data (``config_from_dict`` inverts it)."""
        return plain(dataclasses.asdict(self))

    def with_render(self, **changes) -> Config:
        """This config with ``[render]`` fields replaced, unvalidated: for sweeps in code over
        values the caller knows are valid (``config_from_dict`` checks user input)."""
        return dataclasses.replace(self, render=dataclasses.replace(self.render, **changes))

    def with_render_sets(self, text: str, source: str) -> Config:
        """This config with ``text``'s "key=value,..." ``[render]`` overrides, validated as
        ``--set render.key=value`` is (a bad key or value is a one-line ConfigError naming
        ``source``): for benchmark flags that take a list of render settings."""
        from hairjax.config.load import config_from_dict

        sets = [f"render.{x.strip()}" for x in text.split(",") if x.strip()]
        return config_from_dict(self.to_dict(), overrides=sets, source=source)


SECTIONS = {"scene": SceneConfig, "camera": CameraConfig, "image": ImageConfig,
            "render": RenderConfig, "shading": ShadingConfig}
TOP_KEYS = ("name", "output", "lights", *SECTIONS)
# Shadow sources laid out in light space: orthographic, so directional lights only.
DIRECTIONAL_ONLY = ("grid", "volume", "avsm")
