"""``hairjax fit``: fit parameter groups of a config to a target image by gradient descent.

    hairjax fit CONFIG --target IMAGE.exr --params colour,radius --steps 100 --lr 0.05 \
        --out DIR [--retrace-every N] [--set KEY=VALUE ...]

Adam (optax) on the mean squared error between ``differentiable(config)``'s image and the
target. Steps are relative (``fit_scales``): the fitted parameters move in units of a pixel
(points), of their initial value (radius, intensity, light vectors) or absolute (colours,
shading weights), so one ``--lr`` suits every group. Writes to DIR: ``params.json`` (initial
and fitted values of the fitted fields, the loss curve, the command), ``loss.csv``, and
``before``, ``after`` and ``target`` EXR/PNG/JSON.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path

from hairjax.diff.groups import GROUPS
from hairjax.errors import ConfigError, HairjaxError

# Lower bounds kept after every step: a radius, a colour or a lobe exponent has no meaning below.
FLOORS = {"radius_factor": 1e-6, "strand_radius": 1e-6, "shininess": 1e-3, "color": 0.0,
          "strand_color": 0.0, "ambient": 0.0, "diffuse": 0.0, "specular": 0.0,
          "light_intensity": 1e-6}


def add_fit_parser(subparsers):
    """Add the ``fit`` subcommand to an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser("fit", help="fit parameters of a config to a target image",
                              description=__doc__.split("\n\n")[0])
    configure_fit(p)
    return p


def configure_fit(p):
    """The ``fit`` arguments, on parser ``p`` (``hairjax.cli``'s table entry)."""
    p.add_argument("config", metavar="CONFIG", help="a .toml config (the initial guess)")
    p.add_argument("--target", required=True, metavar="IMAGE.exr",
                   help="the image to fit, of the config's image size")
    p.add_argument("--params", required=True,
                   help="comma-separated groups: " + ", ".join(GROUPS))
    p.add_argument("--steps", type=int, default=100, help="Adam steps (default 100)")
    p.add_argument("--lr", type=float, default=0.02, help="Adam's step, relative (default 0.02)")
    p.add_argument("--retrace-every", type=int, default=0, metavar="N",
                   help="re-record visibility and shadows every N steps (default 0: never)")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def parse_groups(text: str) -> tuple[tuple[str, int | None], ...]:
    """``--params`` as (group, index) pairs: ``light:0`` is light 0's direction only (the index
    is along the field's first axis: a light, a strand, a point), ``light`` every light's."""
    alias = {"color": "colour", "strand_color": "strand_colour"}
    out = []
    for item in (n.strip() for n in text.split(",")):
        if not item:
            continue
        name, _, index = item.partition(":")
        name = alias.get(name, name)
        if name not in GROUPS:
            raise ConfigError(f"--params {text!r}: unknown group {name!r} (groups: "
                              f"{', '.join(GROUPS)}; add :N for one light, strand or point)")
        if index and not index.isdigit():
            raise ConfigError(f"--params {text!r}: {item!r}: the index must be an integer")
        out.append((name, int(index) if index else None))
    if not out:
        raise ConfigError(f"--params {text!r}: no group")
    return tuple(out)


def group_mask(params, groups):
    """(group names, a ``Params`` mask or None): the entries ``parse_groups``'s indices pick."""
    import numpy as np

    from hairjax.diff.params import Params

    names = tuple(dict.fromkeys(g for g, _ in groups))
    if all(i is None for _, i in groups):
        return names, None
    masks = {}
    for g, i in groups:
        for k in GROUPS[g]:
            shape = np.shape(getattr(params, k))
            if i is not None and (not shape or i >= shape[0]):
                raise ConfigError(f"--params {g}:{i}: {k} has {shape[0] if shape else 0} "
                                  "entries along its first axis")
            m = masks.setdefault(k, np.zeros(shape, bool))
            if i is None:
                m[...] = True
            else:
                m[i] = True
    return names, Params(**{k: masks.get(k) for k in Params._fields})


def fit_scales(f, params):
    """Per-field step units (a ``Params``): a pixel (points), the initial value (radius,
    intensity, light vectors: their norm), 1 elsewhere."""
    import jax.numpy as jnp
    import numpy as np

    from hairjax.diff.bias import pixel_size
    from hairjax.diff.params import Params

    px = pixel_size(f)
    vec = np.linalg.norm(np.asarray(params.light_vec), axis=1, keepdims=True)
    one = lambda x: jnp.ones_like(x)
    return Params(
        color=one(params.color), strand_color=one(params.strand_color),
        ambient=one(params.ambient), diffuse=one(params.diffuse), specular=one(params.specular),
        shininess=jnp.abs(params.shininess),
        light_vec=jnp.broadcast_to(jnp.asarray(vec, params.light_vec.dtype),
                                   params.light_vec.shape),
        light_intensity=jnp.abs(params.light_intensity),
        radius_factor=jnp.abs(params.radius_factor),
        strand_radius=jnp.abs(params.strand_radius),
        points=jnp.full_like(params.points, px),
    )


def fit(f, params, target, groups, *, steps, lr, retrace_every=0, progress=False, mask=None):
    """(fitted Params, the function at the end (re-traced or not), loss per step [steps + 1]).

    ``target`` [H, W, 3]; only the fields of ``groups`` move, and of those only the entries
    ``mask`` (a ``Params`` of bool arrays, or None per field: all) holds True."""
    import jax
    import jax.numpy as jnp
    import optax
    from tqdm import tqdm

    from hairjax.diff.params import Params

    fields = {k for g in groups for k in GROUPS[g]}
    scale = fit_scales(f, params)
    p0 = params
    target = jnp.asarray(target, params.color.dtype)
    free = Params(**{k: k in fields for k in Params._fields})

    def to_params(u):
        return jax.tree_util.tree_map(lambda a, s, x: a + s * x, p0, scale, u)

    def loss_of(u, fn):
        return jnp.mean((fn(to_params(u)) - target) ** 2)

    opt = optax.adam(lr)
    u = jax.tree_util.tree_map(jnp.zeros_like, params)
    state = opt.init(u)
    vg = jax.jit(jax.value_and_grad(loss_of))  # f is a pytree: re-traces of it reuse the program
    losses = []
    bar = tqdm(total=steps, disable=not progress, desc="fit", unit="step", leave=False)
    for step in range(steps):
        if retrace_every and step and step % retrace_every == 0:
            f = f.retrace(to_params(u))
        value, g = vg(u, f)
        g = Params(*(gi if ok else jnp.zeros_like(gi) for gi, ok in zip(g, free, strict=True)))
        if mask is not None:
            g = Params(*(gi if m is None else jnp.where(jnp.asarray(m), gi, 0.0)
                         for gi, m in zip(g, mask, strict=True)))
        updates, state = opt.update(g, state, u)
        u = optax.apply_updates(u, updates)
        u = _floor(u, p0, scale)
        losses.append(float(value))
        bar.set_postfix(loss=f"{losses[-1]:.3e}")
        bar.update(1)
    bar.close()
    fitted = to_params(u)
    losses.append(float(jnp.mean((f(fitted) - target) ** 2)))
    return fitted, f, losses


def _floor(u, p0, scale):
    """u with every floored field's parameter kept at or above its ``FLOORS`` value."""
    import jax.numpy as jnp

    from hairjax.diff.params import Params

    out = {}
    for k in Params._fields:
        x = getattr(u, k)
        if k in FLOORS:
            s = getattr(scale, k)
            lo = (FLOORS[k] - getattr(p0, k)) / jnp.where(s > 0, s, 1.0)
            x = jnp.maximum(x, lo)
        out[k] = x
    return Params(**out)


def _values(params, fields):
    import numpy as np

    return {k: np.asarray(getattr(params, k), np.float64).tolist() for k in fields}


def run_fit(args) -> int:
    """The ``fit`` subcommand; errors are ``HairjaxError`` (one line, exit 2 in the CLI)."""
    import numpy as np

    from hairjax.config import load_config
    from hairjax.diff.api import differentiable
    from hairjax.renderer.output import read_exr, write_outputs

    if not str(args.config).endswith(".toml"):
        raise ConfigError(f"{args.config}: fit takes a .toml config")
    if args.steps < 1:
        raise ConfigError(f"--steps {args.steps}: must be at least 1")
    if not args.lr > 0:
        raise ConfigError(f"--lr {args.lr}: must be positive")
    if args.retrace_every < 0:
        raise ConfigError(f"--retrace-every {args.retrace_every}: must be 0 or more")
    picked = parse_groups(args.params)
    cfg = load_config(args.config, args.sets)
    if not Path(args.target).is_file():
        raise HairjaxError(f"--target {args.target}: no such file")
    try:
        target = read_exr(args.target)
    except Exception as e:  # noqa: BLE001 - OpenEXR raises its own types for a non-EXR file
        raise HairjaxError(f"--target {args.target}: not a readable EXR ({e})") from None
    want = (cfg.image.height, cfg.image.width)
    if target.shape[:2] != want:
        raise ConfigError(f"--target {args.target}: {target.shape[1]}x{target.shape[0]} "
                          f"pixels, but {args.config}: image.width x image.height = "
                          f"{want[1]}x{want[0]}")
    t0 = time.perf_counter()
    f, params = differentiable(cfg)
    groups, mask = group_mask(params, picked)
    before = np.asarray(f(params))
    fitted, f, losses = fit(f, params, target, groups, steps=args.steps, lr=args.lr,
                            retrace_every=args.retrace_every, progress=not args.quiet,
                            mask=mask)
    after = np.asarray(f(fitted))
    seconds = time.perf_counter() - t0
    fields = [k for g in groups for k in GROUPS[g]]
    out = Path(args.out)
    command = "hairjax fit " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(
        sys.argv) > 2 else "hairjax fit"
    record = {"config": _shown(args.config), "target": _shown(args.target), "groups": list(groups), "params": args.params,
              "steps": args.steps, "lr": args.lr, "retrace_every": args.retrace_every,
              "seconds": seconds, "loss_initial": losses[0], "loss_final": losses[-1],
              "initial": _values(params, fields), "fitted": _values(fitted, fields),
              "loss": losses, "command": command}
    out.mkdir(parents=True, exist_ok=True)
    (out / "params.json").write_text(json.dumps(record, indent=1) + "\n")
    (out / "loss.csv").write_text("step,loss\n" + "".join(
        f"{i},{v:.9g}\n" for i, v in enumerate(losses)))
    meta = {"config": _shown(args.config), "groups": list(groups)}
    for name, img in (("before", before), ("after", after), ("target", target)):
        write_outputs(out, name, img, meta)
    print(f"fit {','.join(groups)}: loss {losses[0]:.4g} -> {losses[-1]:.4g} in {args.steps} "
          f"steps, {seconds:.1f} s -> {out / 'params.json'}")
    return 0


def _shown(path) -> str:
    """``path`` as results record it: relative to the working directory when inside it (no
    machine path in a results folder), else as given."""
    p = Path(path)
    try:
        return p.resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return str(path)
