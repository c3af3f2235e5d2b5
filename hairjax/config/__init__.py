"""Render configs: TOML files validated into frozen dataclasses.

- :mod:`~hairjax.config.schema`: the dataclasses, each field with its default, check and meaning
- :mod:`~hairjax.config.check`: the validation kit (also used by experiment specs)
- :mod:`~hairjax.config.overrides`: ``--set key.sub=value`` parsing
- :mod:`~hairjax.config.load`: loading, resolution of dependent defaults, cross-field rules
- :mod:`~hairjax.config.reference`: the key reference (docs/configs.md, the README's table)

Scene loading (the data folder, reading or growing the hair) is :mod:`hairjax.scene`.
"""

from hairjax.config.load import config_from_dict, default_config, load_config
from hairjax.config.schema import (
    DEFAULT_LIGHTS,
    SCENE_NAMES,
    VIEWS,
    CameraConfig,
    Config,
    ImageConfig,
    LightConfig,
    RenderConfig,
    SceneConfig,
    ShadingConfig,
    procedural_names,
)
from hairjax.errors import ConfigError

__all__ = [
    "DEFAULT_LIGHTS",
    "SCENE_NAMES",
    "VIEWS",
    "CameraConfig",
    "Config",
    "ConfigError",
    "ImageConfig",
    "LightConfig",
    "RenderConfig",
    "SceneConfig",
    "ShadingConfig",
    "config_from_dict",
    "default_config",
    "load_config",
    "procedural_names",
]
