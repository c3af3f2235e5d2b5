"""``differentiable(config)``: the cone-traced image of a config as a function of ``Params``.

    f, params = differentiable(config)
    image = f(params)                      # [H, W, 3]
    g = jax.grad(lambda p: jnp.mean((f(p) - target) ** 2))(params)
    f = f.retrace(params)                  # re-record visibility at new parameters

The forward walk runs once, in ``differentiable`` (and again in ``retrace``); ``f`` is the pure
function of ``diff.image`` with that record bound.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.diff.image import render_image
from hairjax.diff.params import Constants, Params, constants_of, initial_params
from hairjax.diff.record import Record, record
from hairjax.errors import ConfigError
from hairjax.geometry.lights import Lights
from hairjax.hair import segments_of
from hairjax.renderer.prepare import build_tree, prepare
from hairjax.scene import load_hair
from hairjax.traverse.cone import strand_ends
from hairjax.traverse.prims import Prims


def gradient_config(cfg):
    """``cfg`` as the gradient path renders it: the cone method with analytic coverage (the
    5-ray estimate is piecewise constant: its gradient is 0), chord shading points (spiral
    points jump from one ray's hit to another's) and AT's composite (the mask's occlusion
    gradient is 0). ConfigError for what it cannot render."""
    r = cfg.render
    if r.method != "cone":
        raise ConfigError(f"render.method = {r.method!r}: the gradient path needs \"cone\"")
    if r.shadows != "rays":
        raise ConfigError(f"render.shadows = {r.shadows!r}: the gradient path records shadow "
                          "rays' transmittance (\"rays\")")
    r = dataclasses.replace(r, coverage="analytic", cone_points="chord", composite="at",
                            shadow_rays="bvh")
    return dataclasses.replace(cfg, render=r)


class _Static:
    """The walk's inputs a ``Differentiable`` keeps beside its arrays: static under jit, equal
    only to itself (so a re-traced function of the same shapes reuses compiled programs)."""

    def __init__(self, cfg, hair, segments, camera, checkpoint):
        self.cfg, self.hair, self.segments = cfg, hair, segments
        self.camera, self.checkpoint = camera, checkpoint


@jax.tree_util.register_pytree_node_class
class Differentiable:
    """The image as a function of ``Params``, the forward walk's ``Record`` bound.

    A pytree (its constants and record are the leaves), so it can be an argument of a jitted
    loss. ``checkpoint``: ``render_image``'s rematerialised chunks of fragments (on).
    """

    def __init__(self, static: _Static, consts: Constants, rec: Record):
        self.static, self.consts, self.record = static, consts, rec

    cfg = property(lambda self: self.static.cfg)
    hair = property(lambda self: self.static.hair)
    camera = property(lambda self: self.static.camera)

    def tree_flatten(self):
        return (self.consts, self.record), self.static

    @classmethod
    def tree_unflatten(cls, static, children):
        return cls(static, *children)

    def __call__(self, params: Params):
        return render_image(params, self.consts, self.record, checkpoint=self.static.checkpoint)

    def retrace(self, params: Params) -> Differentiable:
        """A new function whose record is the forward walk at ``params``: the geometry,
        radius and lights they hold (the BVH rebuilt), their shadow rays cast anew."""
        st = self.static
        with jax.enable_x64(False):  # the renderer's passes are float32/int32 programs
            seg, prims, lights = scene_at(st.cfg, st.segments, self.consts, params)
            tree, _ = build_tree(seg, st.cfg.render.bvh, st.cfg.render.trbvh_rounds,
                                 st.cfg.render.obb_factor, eye=st.camera.position,
                                 obb_storage=st.cfg.render.obb_storage, prims=prims)
            rec = record(st.cfg, tree, prims, st.camera, lights)
        return Differentiable(st, self.consts, rec)


def scene_at(cfg, segments, consts: Constants, params: Params):
    """(Segments, Prims, Lights) of the forward walk at ``params`` (float32, as renders)."""
    pts = np.asarray(params.points, np.float64)
    i0, i1 = np.asarray(consts.i0), np.asarray(consts.i1)
    radius = (float(params.radius_factor) * np.asarray(consts.thickness, np.float64)
              * np.asarray(params.strand_radius, np.float64)[np.asarray(consts.strand)])
    seg = dataclasses.replace(segments, p0=pts[i0].astype(np.float32),
                              p1=pts[i1].astype(np.float32), radius=radius.astype(np.float32))
    lights = Lights(jnp.asarray(consts.light_is_point),
                    jnp.asarray(np.asarray(params.light_vec), jnp.float32),
                    jnp.asarray(np.asarray(consts.light_color, np.float64)
                                * np.asarray(params.light_intensity, np.float64)[:, None],
                                jnp.float32))
    return seg, Prims.from_segments(seg), lights


def differentiable(cfg, dtype=jnp.float32, checkpoint=True):
    """``(f, params)``: the image of ``cfg`` as ``f(params) -> [H, W, 3]`` and the config's own
    ``Params`` (of ``dtype``). The walk runs in float32 whatever ``jax_enable_x64`` says;
    float64 params are made with x64 enabled, and ``f`` must then be called with it enabled
    (``with jax.enable_x64(True): ...``).

    The forward walk runs here once, with the settings of ``gradient_config``; visibility (the
    fragments each cone keeps, their order) and the shadow rays' transmittance are held fixed
    at it until ``f.retrace(params)``.
    """
    cfg = gradient_config(cfg)
    with jax.enable_x64(False):  # the renderer's passes are float32/int32 programs
        scene = prepare(cfg)
        hair = load_hair(cfg.scene)
        segments = segments_of(hair, cfg.scene.radius_factor)
        ends = np.asarray(strand_ends(scene.prims))
        rec = record(cfg, scene.tree, scene.prims, scene.camera, scene.lights)
    with jax.enable_x64(jnp.dtype(dtype) == jnp.float64 or jax.config.jax_enable_x64):
        consts = constants_of(cfg, hair, segments, ends, dtype)
        consts = consts._replace(eye=jnp.asarray(np.asarray(scene.camera.position,
                                                            np.float64), dtype))
        params = initial_params(cfg, hair, dtype)
    f = Differentiable(_Static(cfg, hair, segments, scene.camera, checkpoint), consts, rec)
    return f, params
