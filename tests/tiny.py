"""The tiny end-to-end scene several render tests share (20x20 pixels, 200 procedural strands),
so their renders also share compiled passes."""

import json

from hairjax.config import config_from_dict

BASE = {
    "name": "tiny",
    "scene": {"procedural": "straight", "scale": 0.02},
    "image": {"width": 20, "height": 20, "background": [0.2, 0.3, 0.4]},
    "render": {"method": "ray", "rate": 2, "cutoff": "exact", "lanes": 128},
}


def cfg(**render):
    """The tiny config with ``render`` keys overridden."""
    raw = json.loads(json.dumps(BASE))
    raw["render"].update(render)
    return config_from_dict(raw)
