"""Inverse rendering with known truth: recover parameters from a target the gradient path
renders at the true ones.

    python -m hairjax.diff.inverse                       # all four, into experiments/results/fit
    python -m hairjax.diff.inverse --only colour,light --out DIR

Each experiment's config under ``configs/fit/`` is the truth. ``colour``, ``radius`` and
``light`` start from a perturbed copy of it (``--set`` overrides) and run ``hairjax fit``'s own
code (``fit.run_fit``); ``strand`` displaces one strand by 2 px and puts it back from 3 views
(``fit.fit`` on the sum of the views' losses). Each writes its ``hairjax fit`` files, a figure
``NAME.png`` (loss curve, target, before, after, the image's derivative in one parameter at
the start: red positive, blue negative), and a line of ``inverse.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np

from hairjax.diff.api import differentiable
from hairjax.diff.fit import fit, run_fit

ROOT = Path(__file__).resolve().parents[2]


def _rotate(v, degrees, axis=(0.0, 0.0, 1.0)):
    v, k = np.asarray(v, np.float64), np.asarray(axis, np.float64) / np.linalg.norm(axis)
    a = math.radians(degrees)
    return v * math.cos(a) + np.cross(k, v) * math.sin(a) + k * (k @ v) * (1 - math.cos(a))


def _angle(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


LIGHT0 = (-0.4, -0.8, -0.45)
START_LIGHT = tuple(float(x) for x in _rotate(LIGHT0, 8.0))

EXPERIMENTS = {
    "colour": {"config": "configs/fit/colour.toml", "groups": "colour", "steps": 100,
               "lr": 0.02, "retrace": 0, "sets": ["shading.hair_color=[0.5, 0.5, 0.5]"],
               "bound": "within 1% (each channel)", "tangent": ("color", 0)},
    "radius": {"config": "configs/fit/radius.toml", "groups": "radius", "steps": 100,
               "lr": 0.02, "retrace": 10, "sets": ["scene.radius_factor=0.3"],
               "bound": "within 2%", "tangent": ("radius_factor", 0)},
    "light": {"config": "configs/fit/light.toml", "groups": "light:0", "steps": 100, "lr": 0.01,
              "retrace": 10, "sets": [f"lights.0.direction=[{', '.join(map(str, START_LIGHT))}]"],
              "bound": "within 1 degree", "tangent": ("light_vec", 0)},
}


def _error(name, fitted):
    if name == "colour":
        truth = np.array([0.55, 0.35, 0.2])
        err = float(np.max(np.abs(np.asarray(fitted["color"]) - truth) / truth))
        return err, err <= 0.01, f"max channel error {100 * err:.2f}%"
    if name == "radius":
        err = abs(float(np.asarray(fitted["radius_factor"])) - 0.4) / 0.4
        return err, err <= 0.02, f"radius factor error {100 * err:.2f}%"
    ang = _angle(np.asarray(fitted["light_vec"])[0], LIGHT0)
    return ang, ang <= 1.0, f"light 0 off by {ang:.3f} degrees"


def _tangent_image(f, params, field, index):
    """d image / d params.field[index] at params: [H, W] (summed over RGB)."""
    v = jax.tree_util.tree_map(jnp.zeros_like, params)
    x = np.zeros(np.shape(getattr(params, field)))
    x.reshape(-1)[index] = 1.0
    v = v._replace(**{field: jnp.asarray(x, getattr(params, field).dtype)})
    _, dimg = jax.jvp(f, (params,), (v,))
    return np.asarray(dimg).sum(-1)


def figure(path, title, losses, target, before, after, grad, grad_label):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hairjax.renderer.output import srgb_encode

    fig, ax = plt.subplots(1, 5, figsize=(16, 3.4))
    ax[0].semilogy(losses)
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("mean squared error")
    ax[0].set_title("loss")
    for a, img, t in zip(ax[1:4], (target, before, after), ("target", "before", "after"),
                         strict=True):
        a.imshow(np.clip(srgb_encode(np.asarray(img)), 0, 1))
        a.set_title(t)
        a.axis("off")
    lim = float(np.max(np.abs(grad))) or 1.0
    im = ax[4].imshow(grad, cmap="bwr", vmin=-lim, vmax=lim)
    ax[4].set_title(grad_label, fontsize=9)
    ax[4].axis("off")
    fig.colorbar(im, ax=ax[4], fraction=0.046)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run_config_experiment(name, out: Path) -> dict:
    from hairjax.config import load_config
    from hairjax.renderer.output import write_outputs

    e = EXPERIMENTS[name]
    cfg_path = str(ROOT / e["config"])
    d = out / name
    f_true, p_true = differentiable(load_config(cfg_path))
    target = np.asarray(f_true(p_true))
    write_outputs(d, "truth", target, {"config": e["config"]})
    args = SimpleNamespace(config=cfg_path, target=str(d / "truth.exr"), params=e["groups"],
                           steps=e["steps"], lr=e["lr"], retrace_every=e["retrace"], out=str(d),
                           sets=e["sets"], quiet=True)
    t0 = time.perf_counter()
    run_fit(args)
    seconds = time.perf_counter() - t0
    rec = json.loads((d / "params.json").read_text())
    err, met, text = _error(name, rec["fitted"])
    f0, p0 = differentiable(load_config(cfg_path, e["sets"]))
    field, index = e["tangent"]
    grad = _tangent_image(f0, p0, field, index)
    figure(out / f"{name}.png", f"fit {name}: {text} after {e['steps']} steps ({seconds:.0f} s)",
           rec["loss"], target, np.asarray(f0(p0)), _read(d / "after.exr"), grad,
           f"d image / d {field}[{index}] at the start")
    sets = " ".join(f"--set '{s}'" for s in e["sets"])
    command = (f"hairjax fit {e['config']} --target truth.exr --params {e['groups']} "
               f"--steps {e['steps']} --lr {e['lr']} --retrace-every {e['retrace']} {sets}")
    return {"name": name, "error": err, "met": bool(met), "text": text, "bound": e["bound"],
            "seconds": seconds, "steps": e["steps"], "loss": [rec["loss_initial"],
                                                              rec["loss_final"]],
            "command": command}


def _read(path):
    from hairjax.renderer.output import read_exr

    return read_exr(path)


VIEWS = ("back", "side", [1.0, 1.0, 0.6])


def run_strand_experiment(out: Path, steps=80, lr=0.05, retrace=20, shift_px=2.0) -> dict:
    """One strand displaced by ``shift_px`` pixels (across the first view), put back from the
    three ``VIEWS`` at once: the loss is the sum of the views' mean squared errors."""
    from hairjax.config import load_config
    from hairjax.diff.bias import pixel_size
    from hairjax.diff.params import Params
    from hairjax.renderer.output import write_outputs

    d = out / "strand"
    cfg_path = str(ROOT / "configs/fit/strand.toml")
    views = [differentiable(load_config(cfg_path, [f"camera.view={json.dumps(v)}"]))
             for v in VIEWS]
    p_true = views[0][1]
    targets = [np.asarray(f(p_true)) for f, _ in views]
    hair = views[0][0].hair
    offs = hair.strand_offsets
    # the strand nearest the middle of the first view's image that shows most
    s = int(np.argmax(np.bincount(np.asarray(views[0][0].consts.strand)[
        np.asarray(views[0][0].record.frag_seg)[: views[0][0].record.fragments]],
        minlength=hair.num_strands)))
    lo, hi = int(offs[s]), int(offs[s + 1])
    px = [pixel_size(f) for f, _ in views]
    cam = views[0][0].camera
    shift = np.zeros(np.shape(p_true.points))
    shift[lo:hi] = shift_px * px[0] * np.asarray(cam.right, np.float64)
    p_start = p_true._replace(points=p_true.points + jnp.asarray(shift, p_true.points.dtype))
    fs = [f.retrace(p_start) for f, _ in views]

    both = Views(fs)
    target = np.concatenate(targets, axis=1)
    mask = np.zeros(np.shape(p_true.points), bool)
    mask[lo:hi] = True
    t0 = time.perf_counter()
    # only strand s moves: fit() moves whole fields, so the others are pinned by masking
    fitted, both, losses = fit(both, p_start, target, ("points",), steps=steps, lr=lr,
                               retrace_every=retrace, mask=Params(
                                   **{k: (mask if k == "points" else None)
                                      for k in Params._fields}))
    seconds = time.perf_counter() - t0
    err = np.asarray(fitted.points, np.float64)[lo:hi] - np.asarray(p_true.points,
                                                                     np.float64)[lo:hi]
    start_err = shift[lo:hi]
    rms = lambda e: float(np.sqrt(np.mean([
        np.sum((e - np.outer(e @ _dir(f), _dir(f))) ** 2, axis=1) / p ** 2
        for (f, _), p in zip(views, px, strict=True)])))
    r_end, r_start = rms(err), rms(start_err)
    write_outputs(d, "truth", target, {})
    write_outputs(d, "before", np.asarray(Views(fs)(p_start)), {})
    write_outputs(d, "after", np.asarray(both(fitted)), {})
    (d / "params.json").write_text(json.dumps({
        "strand": s, "points": [lo, hi], "shift_px": shift_px, "views": [str(v) for v in VIEWS],
        "rms_px_start": r_start, "rms_px_end": r_end, "loss": losses, "seconds": seconds},
        indent=1) + "\n")
    v = np.zeros(np.shape(p_true.points))
    v[lo:hi] = np.asarray(cam.right, np.float64)
    tangent = jax.jvp(Views(fs), (p_start,), (jax.tree_util.tree_map(jnp.zeros_like, p_start)
                                              ._replace(points=jnp.asarray(v, jnp.float32)),))
    figure(out / "strand.png", f"fit strand: {r_start:.2f} -> {r_end:.3f} px RMS over 3 views "
           f"after {steps} steps ({seconds:.0f} s)", losses, target,
           np.asarray(Views(fs)(p_start)), np.asarray(both(fitted)),
           np.asarray(tangent[1]).sum(-1), "d image / d strand shift (right), at the start")
    met = r_end < 0.1
    return {"name": "strand", "error": r_end, "met": bool(met),
            "text": f"RMS {r_start:.2f} px -> {r_end:.3f} px over 3 views", "bound": "< 0.1 px",
            "seconds": seconds, "steps": steps, "loss": [losses[0], losses[-1]],
            "command": "python -m hairjax.diff.inverse --only strand"}


@jax.tree_util.register_pytree_node_class
class Views:
    """Several views side by side as one function (what ``fit.fit`` needs: a pytree with
    ``f(params)``, ``f.record`` for the pixel size, ``f.retrace(params)``)."""

    def __init__(self, fs):
        self.fs, self.record = list(fs), fs[0].record

    def tree_flatten(self):
        return (self.fs,), None

    @classmethod
    def tree_unflatten(cls, _, children):
        return cls(children[0])

    def __call__(self, p):
        return jnp.concatenate([f(p) for f in self.fs], axis=1)

    def retrace(self, p):
        return Views([f.retrace(p) for f in self.fs])


def _dir(f):
    """Unit view direction of a view's camera (its forward axis)."""
    fw = np.asarray(f.camera.forward, np.float64)
    return fw / np.linalg.norm(fw)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hairjax.diff.inverse", description=__doc__)
    ap.add_argument("--only", default="colour,radius,light,strand")
    ap.add_argument("--out", default=str(ROOT / "experiments/results/fit"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.only.split(","):
        row = run_strand_experiment(out) if name == "strand" else run_config_experiment(
            name, out)
        rows.append(row)
        print(json.dumps(row))
        (out / f"{name}.json").write_text(json.dumps(row, indent=1) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
