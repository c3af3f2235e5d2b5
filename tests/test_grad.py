"""Gradients of the cone-traced image (``hairjax.diff``) on a tiny scene: the gradient path's
image is the render's, its gradient equals central finite differences for every parameter
group (float64 to 1e-6, float32 to 1e-3), it holds no loop, and it is finite.

One walk is recorded for the module; the gradient programs compile once (every group comes out
of the same value-and-grad).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hairjax.config import config_from_dict
from hairjax.diff import GROUPS, Params, differentiable, gradient_config
from hairjax.diff.image import render_image
from hairjax.fragments import sparse

RAW = {
    "name": "grad",
    "scene": {"procedural": "straight", "scale": 0.002},
    "image": {"width": 16, "height": 16, "background": [0.2, 0.3, 0.4]},
    "render": {"method": "cone", "rate": 2, "lanes": 128},
    "lights": [{"direction": [-0.4, -0.8, -0.45], "intensity": 3.0},
               {"kind": "point", "position": [30.0, -60.0, 20.0], "intensity": 4000.0,
                "color": [1.0, 0.9, 0.8]}],
}


def tiny_config(**render):
    raw = {**RAW, "render": {**RAW["render"], **render}}
    return config_from_dict(raw)


def cast(tree, dtype):
    return jax.tree_util.tree_map(
        lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, tree)


@pytest.fixture(scope="module")
def walk():
    f, params = differentiable(tiny_config(), dtype=jnp.float64)
    assert f.record.fragments > 200
    return f, params


_LOSSES = {}


def _loss(f, dtype):
    """(loss, value-and-grad) of ``f``'s image, jitted once per walk and dtype."""
    key = (id(f), np.dtype(dtype).name)
    if key not in _LOSSES:
        _LOSSES[key] = _make_loss(f, dtype)
    return _LOSSES[key]


def _make_loss(f, dtype):
    h, w = f.record.height, f.record.width
    weights = np.random.default_rng(0).uniform(-1.0, 1.0, (h, w, 3))

    def loss(p, consts):
        img = render_image(p, consts, f.record)
        return jnp.sum(img * weights.astype(dtype)) + 0.5 * jnp.sum(img * img)

    return jax.jit(loss), jax.jit(jax.value_and_grad(loss))


def _direction(params, group, seed=0):
    """A random unit direction in the fields of ``group``, zero elsewhere."""
    rng = np.random.default_rng(seed)
    fields = GROUPS[group]
    v = {k: (rng.normal(size=np.shape(x)) if k in fields else np.zeros(np.shape(x)))
         for k, x in params._asdict().items()}
    norm = np.sqrt(sum(np.sum(a * a) for a in v.values()))
    return Params(**{k: a / norm for k, a in v.items()})


# step per group: a small fraction of the parameters' scale (points: scene units, ~3 per pixel)
STEP = {"colour": 1e-6, "strand_colour": 1e-6, "shading": 1e-6, "light": 1e-6,
        "intensity": 1e-3, "radius": 1e-7, "strand_radius": 1e-6, "points": 1e-6}


def _fd(loss, params, consts, v, h):
    at = lambda s: jax.tree_util.tree_map(lambda p, d: p + s * h * d, params, v)
    return (float(loss(at(1.0), consts)) - float(loss(at(-1.0), consts))) / (2 * h)


def _dot(g, v):
    return float(sum(np.sum(np.asarray(a, np.float64) * np.asarray(b))
                     for a, b in zip(g, v, strict=True)))


def test_image_is_the_render(walk):
    from hairjax.renderer.driver import render

    f, params = walk
    with jax.enable_x64(True):
        img = np.asarray(f(params))
    ref = render(gradient_config(tiny_config())).image
    assert np.abs(ref - 0.0).max() > 0.1
    np.testing.assert_allclose(img, ref, atol=2e-6)


@pytest.mark.parametrize("group", list(GROUPS))
def test_gradient_matches_central_differences_float64(walk, group):
    f, params = walk
    with jax.enable_x64(True):
        loss, vg = _loss(f, np.float64)
        _, g = vg(params, f.consts)
        v = _direction(params, group)
        gv = _dot(g, v)
        fd = _fd(loss, params, f.consts, v, STEP[group])
    assert all(np.all(np.isfinite(np.asarray(x))) for x in g)
    assert abs(gv) > 1e-8, f"{group}: no gradient at all"
    assert abs(gv - fd) <= 1e-6 * max(abs(gv), abs(fd)), (group, gv, fd)


@pytest.mark.parametrize("group", list(GROUPS))
def test_gradient_float32_matches_float64(walk, group):
    f, params = walk
    with jax.enable_x64(True):
        _, vg = _loss(f, np.float64)
        _, g64 = vg(params, f.consts)
        v = _direction(params, group)
        ref = _dot(g64, v)
    _, vg32 = _loss(f, np.float32)
    _, g32 = vg32(cast(params, jnp.float32), cast(f.consts, jnp.float32))
    gv = _dot(g32, v)
    assert abs(gv - ref) <= 1e-3 * abs(ref), (group, gv, ref)


def test_gradient_path_holds_no_loop(walk):
    """Reverse mode cannot go through ``lax.while_loop``; the gradient path has none."""
    f, params = walk
    with jax.enable_x64(True):
        jaxpr = jax.make_jaxpr(jax.grad(lambda p: jnp.sum(f(p))))(params)
    text = str(jaxpr)
    assert "while" not in text and "scan" not in text


def test_rematerialised_chunks_give_the_same_image_and_gradient(walk, monkeypatch):
    """``checkpoint``: the fragments in chunks under ``lax.map``, each recomputed in the reverse
    pass; the last chunk's repeated fragments get no gradient. The same loss and gradient as
    one vmap over every fragment (float64; the module's compiled loss), through a scan and
    still no while loop."""
    from hairjax.diff import image as image_mod

    f, params = walk
    n = f.record.frag_seg.shape[0]
    chunk = 64 if n % 64 else 63  # F > 200: 4 chunks or more, the last one partial
    monkeypatch.setattr(image_mod, "CHUNK", chunk)
    assert n > 3 * chunk and n % chunk
    h, w = f.record.height, f.record.width
    weights = np.random.default_rng(0).uniform(-1.0, 1.0, (h, w, 3))  # _make_loss's

    def chunked(p, consts):  # traced here, so that it sees the patched CHUNK
        img = image_mod.render_image.__wrapped__(p, consts, f.record, checkpoint=True)
        return jnp.sum(img * weights) + 0.5 * jnp.sum(img * img)

    with jax.enable_x64(True):
        va, ga = _loss(f, jnp.float64)[1](params, f.consts)
        vb, gb = jax.jit(jax.value_and_grad(chunked))(params, f.consts)
        text = str(jax.make_jaxpr(jax.grad(chunked))(params, f.consts))
    assert float(vb) == pytest.approx(float(va), rel=1e-12)
    for a, b in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-12)
    assert "scan" in text and "while" not in text


def test_map_where_has_no_reverse_mode():
    """Why the gradient path compacts the fragments on the host: ``sparse.map_where`` (under
    the renderer's shading and point passes) loops a data-dependent number of times."""
    def total(x, mask):  # the mask traced, as in a render
        out = sparse.map_where(mask, lambda i: x[i] * 2.0, jnp.zeros((8,)))
        return jnp.sum(out)

    mask = jnp.arange(8) % 2 == 0
    assert float(jax.jvp(lambda x: total(x, mask), (jnp.ones(8),), (jnp.ones(8),))[1]) == 8.0
    with pytest.raises(ValueError, match="Reverse-mode differentiation does not work"):
        jax.jit(jax.grad(total))(jnp.ones((8,)), mask)


def test_shading_gradients_finite_where_the_lobes_vanish():
    """Tangent along a light (sin = 0) and the specular lobe at 0 (0^p): finite gradients."""
    from hairjax.diff.shade import kajiya_kay, towards_lights

    def colour(t, light, p, shininess):
        dirs, arriving = towards_lights(jnp.array([False, True]), light, jnp.ones((2, 3)), p)
        return jnp.sum(kajiya_kay(tuple(t), (0.0, 0.0, 1.0), jnp.array([0.5, 0.4, 0.3]), dirs,
                                  arriving, jnp.ones((2,)), 0.05, 0.8, 0.3, shininess))

    grad = jax.jit(jax.grad(colour, argnums=(0, 1, 2, 3)))
    cases = [  # tangent, lights (directional, point), shading point
        ([1.0, 0.0, 0.0], [[-1.0, 0.0, 0.0], [5.0, 0.0, 0.0]], (0.0, 0.0, 0.0)),  # parallel
        ([0.0, 0.0, 1.0], [[0.0, 0.0, -1.0], [0.0, 0.0, 3.0]], (0.0, 0.0, 0.0)),  # along view
        ([1.0, 0.0, 0.0], [[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]], (0.0, 0.0, 0.0)),  # light at p
        ([0.0, 0.0, 0.0], [[0.0, 1.0, 0.0], [1.0, 1.0, 1.0]], (0.0, 0.0, 0.0)),  # no tangent
    ]
    with jax.debug_nans(True):
        for t, light, p in cases:
            g = grad(jnp.array(t), jnp.array(light), p, 40.0)
            assert all(np.all(np.isfinite(np.asarray(x))) for x in g)
