"""hairjax: cone tracing and hybrid AABB/OBB BVHs for hair rendering, in JAX."""

from hairjax.errors import ConfigError, HairFileError, HairjaxError, StatusError
from hairjax.hair import Hair, Segments, segments_of

__all__ = [
    "ConfigError",
    "Hair",
    "HairFileError",
    "HairjaxError",
    "Segments",
    "StatusError",
    "segments_of",
]
