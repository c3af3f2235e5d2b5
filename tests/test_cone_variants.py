"""The cone variants a table spec names (``coverage = [...]``): their render settings, and the
variant named back from a render's config."""

import dataclasses
from pathlib import Path

from hairjax.experiments.cache import RenderCache
from hairjax.experiments.runner import Runner, cone_variant
from hairjax.experiments.spec import CONE_VARIANTS, load_spec

TABLE2 = Path(__file__).resolve().parents[1] / "configs" / "experiments" / "table2.toml"


def test_each_cone_variant_renders_its_settings_and_is_named_back():
    """A variant's render config carries its settings, and ``cone_variant`` names it back from
    that config alone: the most specific variant whose settings all match (``skip16`` is
    ``mask`` and more, ``mask`` is ``analytic`` and more)."""
    run = Runner(load_spec(TABLE2, "ci"), RenderCache("/nonexistent", read=False))
    assert set(CONE_VARIANTS) == {"rays5", "analytic", "mask", "skip16"}
    for name, settings in CONE_VARIANTS.items():
        render = run.config("straight", "aabb", "cone", 2, coverage=name).render
        assert {k: getattr(render, k) for k in settings} == settings
        assert cone_variant(render) == name
    skip = run.config("straight", "aabb", "cone", 2, coverage="skip16").render
    assert (skip.fragments, skip.shadow_min_weight, skip.cone_points) == (16, 0.01, "chord")
    # a cone outside every variant keeps its coverage's name
    assert cone_variant(dataclasses.replace(skip, composite="at")) == "analytic"
