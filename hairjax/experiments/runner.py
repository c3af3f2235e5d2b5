"""Renders for an experiment: each scene's config, prepared once per (scene, BVH variant), and
every render cached (``cache``) and recorded.

``Runner.render`` is the one way a table asks for pixels; it renders only on a cache miss, and
builds (``driver.prepare``) a scene's BVH variant only when a render of it is missing, so an
AABB-only table never builds a hybrid BVH and a fully cached re-run builds nothing. Calls go
through the ``driver`` module (``driver.prepare``, ``driver.render``) so tests can count them.

With ``spec.windows`` every render covers the same stratified window sample of the whole frame
(``Runner.windows``): ``driver.render`` gets its pixel ids, and a render's image, alpha and
tests are the windows' mosaic (``Windows.mosaic``), which is what the cache stores.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
import tomllib
from pathlib import Path

import numpy as np

from hairjax.config import config_from_dict
from hairjax.errors import ConfigError
from hairjax.experiments import frame_time
from hairjax.experiments.cache import RenderCache, environment, render_key
from hairjax.experiments.metrics import rms_percent
from hairjax.experiments.spec import (
    CONE_VARIANTS,
    PAPER_ROWS,
    SCENE_DIR,
    SHADOW_OPTIONS,
    Spec,
)
from hairjax.experiments.windows import Windows, spec_windows
from hairjax.renderer import driver, tiles
from hairjax.scene import load_hair

__all__ = ["Render", "Runner", "error_parts", "rms_percent"]


def error_parts(a, b, sigma: float = 4.0) -> dict:
    """Where ``rms_percent(a, b)`` comes from, for images [H, W, C] (both clipped to [0, 1]).

    ``lowpass``: the RMS of the two images each blurred by a Gaussian of ``sigma`` pixels, in
    percent. Noise averages out of it (a 16x16 reference against another seed: ~0.05% on
    straight.hair at 256x256), a bias of the method does not: when it stays near the full RMS
    the error is bias, not noise, and more samples will not remove it. ``mean``: mean(a) -
    mean(b) per channel in percent, the brightness bias (negative: a is darker).
    """
    from skimage.filters import gaussian

    a = np.clip(np.asarray(a, np.float64), 0.0, 1.0)
    b = np.clip(np.asarray(b, np.float64), 0.0, 1.0)
    blur = lambda x: gaussian(x, sigma=sigma, channel_axis=-1, mode="nearest")
    low = float(np.sqrt(np.mean((blur(a) - blur(b)) ** 2)) * 100.0)
    return {"lowpass": low, "sigma": sigma,
            "mean": [float(x) for x in 100.0 * (a.mean(axis=(0, 1)) - b.mean(axis=(0, 1)))]}


@dataclasses.dataclass
class Render:
    """One render: what was asked, what it cost, where its pixels are (and, while its scene is
    being worked on, the pixels themselves)."""

    key: str
    scene: str
    bvh: str
    method: str
    rate: int
    coverage: str | None
    seed: int
    frame: int
    timings: dict
    counters: dict
    status: dict
    bvh_stats: dict
    strands: int
    cached: bool
    exr: str  # the EXR's path in the render cache (relative to its folder)
    # the whole frame's estimated times (``frame_time.FrameTime.to_dict``) when the render is a
    # window sample timed on a strided sample of the frame; ``timings`` are then the window
    # sample's own
    frame_time: dict | None = None
    config: dict | None = None  # the resolved render config (``Config.to_dict``)
    image: np.ndarray | None = None
    alpha: np.ndarray | None = None
    tests: np.ndarray | None = None

    @property
    def spp(self) -> int:
        return self.rate * self.rate

    @property
    def seconds(self) -> float:
        """The render's seconds as the tables compare them: the whole frame's (estimated from
        its strided sample when the render is a window sample), compilation excluded."""
        if self.frame_time is not None:
            return float(self.frame_time["seconds"])
        return float(self.timings["total"])

    @property
    def phases(self) -> dict:
        """Seconds per phase (trace, transmittance, shading) on the same basis as ``seconds``."""
        if self.frame_time is not None:
            return self.frame_time["phases"]
        return {p: self.timings[p] for p in ("trace", "transmittance", "shading")}

    def record(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in ("image", "alpha", "tests")}
        d["prim_tests_per_sample"] = self.counters["prim_tests_per_pixel"] / self.spp
        d["node_tests_per_sample"] = self.counters["node_tests_per_pixel"] / self.spp
        return d


# The most of a render's tile that may be padding when it takes the tile of its method's highest
# rate (``Runner.tile_samples``): at or below it the padding's cost is within the timings' noise.
PAD_LIMIT = 0.2


class Runner:
    def __init__(self, spec: Spec, cache: RenderCache, *, progress=False, log=None,
                 tile_pixels: int | None = None):
        """``tile_pixels``: the pixel count whose top-rate samples size the shared tiles
        (``tile_samples``; default this spec's rendered pixels). Figure 1 passes its table's,
        so that its whole frames render in tiles of a shape the table's renders compiled."""
        self.spec = spec
        self.tile_pixels = tile_pixels
        self.cache = cache
        self.progress = progress
        self.log = log or (lambda msg: None)
        self._prepared: dict = {}
        self._renders: dict[str, Render] = {}
        self._bases: dict[str, tuple[dict, dict]] = {}
        self._top_tiles: dict[tuple[str, str], int] = {}  # tile_samples' top-rate tile
        self.counts = {"rendered": 0, "cached": 0, "prepared": 0}
        self.render_seconds = 0.0  # wall time of the renders made (compile included)
        self.key_environment: dict | None = None  # the device the cache keys name (request)
        self.windows: Windows | None = spec_windows(spec)

    @property
    def rendered_pixels(self) -> int:
        s = self.spec
        return s.width * s.height if self.windows is None else len(self.windows.pixel_ids())

    def scenes(self):
        """The spec's scenes, with a progress bar when asked for."""
        if not self.progress:
            yield from self.spec.scenes
            return
        from tqdm import tqdm

        bar = tqdm(self.spec.scenes, desc=self.spec.table, unit="scene")
        self.log = lambda msg: bar.set_postfix_str(msg[:60])
        yield from bar
        bar.close()

    # -- configs ---------------------------------------------------------------------------

    def scene_info(self, scene: str) -> dict:
        return self._base(scene)[1]

    def _base(self, scene: str) -> tuple[dict, dict]:
        """(raw render config without method/rate, description of the scaled scene)."""
        if scene in self._bases:
            return self._bases[scene]
        s = self.spec
        source, note = scene, None
        path = SCENE_DIR / f"{scene}.toml"
        raw = _read_toml(path) if path.exists() else {"scene": {"procedural": scene}}
        if "file" in raw.get("scene", {}):
            try:
                probe = config_from_dict(raw, source=str(path), base_dir=path.parent)
                exists = probe.scene.path().exists()
            except ConfigError:
                exists = False
            if not exists and (SCENE_DIR / "straight.toml").exists():
                note = f"{raw['scene']['file']} not found: procedural straight instead"
                source, path = "straight", SCENE_DIR / "straight.toml"
                raw = _read_toml(path)
        raw.setdefault("scene", {})["scale"] = s.scale_of(scene)
        raw["name"] = scene
        raw["image"] = {**raw.get("image", {}), "width": s.width, "height": s.height}
        raw.pop("output", None)
        cfg = config_from_dict({**raw, "render": {**raw.get("render", {}), "method": "ray",
                                                  "rate": 1}}, s.overrides, str(path),
                               path.parent)
        raw["camera"], window = self._window(cfg)
        if self.windows is not None:
            window["windows"] = self.windows.describe()
        raw["scene"] = {k: v for k, v in cfg.to_dict()["scene"].items() if v is not None}
        info = {"scene": scene, "source": source, "paper_row": PAPER_ROWS.get(scene),
                "file": cfg.scene.file,  # as the config names it (a data-folder path)
                "procedural": cfg.scene.procedural, "scale": cfg.scene.scale,
                "note": note, "window": window}
        self._bases[scene] = (raw, info)
        return raw, info

    def _window(self, cfg) -> tuple[dict, dict]:
        """The camera table for the spec's window of the full frame, and its description."""
        s = self.spec
        cam = {k: v for k, v in cfg.to_dict()["camera"].items() if v is not None}
        frame = s.frame or s.height
        if frame == s.height:
            return cam, {"frame": [s.width, s.height], "window": [s.width, s.height],
                         "footprint_vs_paper": 1024 / s.height}
        from hairjax.camera import auto_frame
        from hairjax.hair import segments_of

        c = cfg.camera
        frame_w = round(frame * s.width / s.height)
        if c.auto:
            lo, hi = segments_of(load_hair(cfg.scene), cfg.scene.radius_factor).bounds()
            lo, hi = np.asarray(lo).min(0), np.asarray(hi).max(0)
            target = None if c.target is None else np.asarray(c.target)
            pos, tgt, up = auto_frame(lo, hi, c.fov, s.width / s.height, c.view, c.up, target)
        else:
            pos, tgt, up = c.position, c.target, c.up
            if tgt is None:
                raise ConfigError(f"{cfg.name}: a window needs camera.target or camera.auto")
        fov = 2.0 * math.degrees(math.atan(math.tan(math.radians(c.fov) / 2) * s.height / frame))
        cam = {"auto": False, "position": [float(x) for x in pos],
               "target": [float(x) for x in tgt], "up": [float(x) for x in up], "fov": fov}
        return cam, {"frame": [frame_w, frame], "window": [s.width, s.height],
                     "footprint_vs_paper": 1024 / frame, "fov": fov, "frame_fov": c.fov}

    def tile_samples(self, scene: str, method: str, rate: int) -> int:
        """``render.tile_samples`` for a render of ``method`` at ``rate``: the tile of the
        method's highest rate in the spec (within the memory budget), so that its rates share
        compiled passes; 0 (the render's own tiles) where that tile would be more than
        ``PAD_LIMIT`` padding, unless the spec's ``share_tiles`` asks for it anyway. A padding
        sample is never traced, but the passes' set-up still spends ~1-3 us on each (table2's
        cpu preset, curly's cone 1x1: 0.14 s alone, 0.27 s in the 4x4's tile), which would show
        in the timings of a small render."""
        s = self.spec
        if (scene, method) not in self._top_tiles:  # once per scene and method, not per render
            top = max((*s.rates, *s.sweep_rates) if method == "cone" else
                      (*s.ray_rates, s.reference_rate))
            probe = self.config(scene, s.bvh[0], method, top, tile_samples=0)
            ppf = probe.render.shading_points if method == "cone" else 1
            pixels = self.tile_pixels or self.rendered_pixels
            self._top_tiles[(scene, method)] = min(pixels * top * top,
                                                   tiles.budget_samples(probe, ppf))
        cap = self._top_tiles[(scene, method)]
        own = min(self.rendered_pixels * rate * rate, cap)
        return cap if s.share_tiles or own >= (1.0 - PAD_LIMIT) * cap else 0

    def config(self, scene: str, bvh: str, method: str, rate: int, coverage=None, seed=0,
               tile_samples=None, obb_storage=None, shadows=None):
        raw, _ = self._base(scene)
        if tile_samples is None:
            tile_samples = self.tile_samples(scene, method, rate)
        render = {**raw.get("render", {}), "method": method, "rate": rate, "bvh": bvh,
                  "seed": seed, "tile_samples": tile_samples}
        if coverage is not None:  # a cone variant: its render settings
            render.update(CONE_VARIANTS[coverage])
        if obb_storage is not None:
            render["obb_storage"] = obb_storage
        render.update(SHADOW_OPTIONS[shadows or self.spec.shadows[0]])
        return config_from_dict({**raw, "render": render}, self.spec.overrides,
                                f"experiment scene {scene}")

    # -- renders ---------------------------------------------------------------------------

    def prepared(self, scene: str, bvh: str, obb_storage=None):
        """The scene prepared for ``bvh`` (``obb_storage``: the hybrid's OBB layout, default
        the render config's)."""
        key = (scene, bvh) if obb_storage is None else (scene, bvh, obb_storage)
        if key not in self._prepared:
            self.log(f"{scene}: building the {bvh} BVH")
            self._prepared[key] = driver.prepare(self.config(scene, bvh, "ray", 1,
                                                             obb_storage=obb_storage))
            self.counts["prepared"] += 1
        return self._prepared[key]

    def render(self, scene, bvh, method, rate, coverage=None, frame=0, shadows=None) -> Render:
        """Repeat ``frame`` of a render: rays use seed ``spec.seed + frame``; cones are not
        jittered, so their repeats differ only in time. ``shadows``: the light transmittance
        (default the spec's first)."""
        cfg, key, what = self.request(scene, bvh, method, rate, coverage, frame, shadows)
        wins = self.windows
        if key in self._renders and self._renders[key].image is not None:
            return self._renders[key]
        hit = self.cache.get(key)
        if hit is not None:
            meta = hit["meta"]
            self.counts["cached"] += 1
            r = self._record(key, cfg, meta, True, self.cache.paths(key)["exr"], hit)
        else:
            self.log(f"{what}: rendering")
            t0 = time.perf_counter()
            if wins is None:
                result = driver.render(cfg, self.prepared(scene, bvh), progress=self.progress)
            else:
                result = driver.render(cfg, self.prepared(scene, bvh), progress=self.progress,
                                       pixels=wins.pixel_ids())
                result = dataclasses.replace(result, **{k: wins.mosaic(v)
                                                        for k, v in result.arrays().items()})
            extra = {}
            if wins is not None and self.spec.frame_samples:
                extra["frame_time"] = self.frame_time(cfg, self.prepared(scene, bvh),
                                                      self.warms_up(method, rate, frame))
            self.render_seconds += time.perf_counter() - t0
            self.counts["rendered"] += 1
            meta = result.meta()
            meta.update(config=cfg.to_dict(), frame=frame, environment=environment(),
                        created=time.strftime("%Y-%m-%dT%H:%M:%S"), **extra)
            exr = self.cache.put(key, result, meta)
            r = self._record(key, cfg, meta, False, exr, result.arrays())
        self.log(f"{what}: {r.seconds:.2f} s" + (" (cached)" if r.cached else ""))
        info = self.scene_info(scene)
        info["strands"], info["segments"] = r.strands, int(r.bvh_stats["leaves"])
        self._renders[key] = r
        return r

    def request(self, scene, bvh, method, rate, coverage=None, frame=0, shadows=None):
        """(config, cache key, label) of the render ``render`` would make for these arguments.
        The key's device is ``key_environment`` (default this process's, ``environment()``):
        a runner whose renders run elsewhere names the device they run on."""
        seed = self.spec.seed + frame if method == "ray" else self.spec.seed
        coverage = coverage or (self.spec.coverage[0] if method == "cone" else None)
        cfg = self.config(scene, bvh, method, rate, coverage, seed, shadows=shadows)
        wins = self.windows
        key = render_key(cfg, frame, None if wins is None else {
            **wins.describe(), "origins": wins.origins.tolist(),
            "frame_samples": self.spec.frame_samples, "frame_sample": frame_time.METHOD},
            env=self.key_environment)
        what = f"{scene} {bvh} {method} {rate}x{rate}" + (f" {coverage}" if coverage else "") + (
            f" shadows={shadows}" if shadows else "") + (
            f" #{frame}" if frame else "")
        return cfg, key, what

    def execution(self) -> dict | None:
        """Where the renders ran, when not in this process (``hairjax.cluster``): recorded
        as the results' ``cluster`` and stated in the markdown's header."""
        return None

    def frame_time(self, cfg, scene, warm_up=False) -> dict:
        """The whole frame's times of ``cfg`` (``timed_frame`` with ``spec.frame_samples``)."""
        return timed_frame(cfg, scene, self.spec.frame_samples, warm_up=warm_up,
                           progress=self.progress)

    def warms_up(self, method, rate, frame) -> bool:
        """Whether a render's frame time starts with a discarded render: the reference's frame
        0 (its first run after compiling would be slower than the frames after it)."""
        return method == "ray" and frame == 0 and rate == self.spec.reference_rate

    def _record(self, key, cfg, meta, cached, exr, arrays) -> Render:
        rr = cfg.render
        return Render(key=key, scene=cfg.name, bvh=rr.bvh, method=rr.method, rate=rr.rate,
                      coverage=cone_variant(rr) if rr.method == "cone" else None, seed=rr.seed,
                      frame=int(meta.get("frame", 0)), timings=meta["timings"],
                      counters=meta["counters"], status=meta["status"], bvh_stats=meta["bvh"],
                      strands=int(meta["strands"]), cached=cached,
                      exr=Path(exr).relative_to(self.cache.root).as_posix() if exr else "",
                      frame_time=meta.get("frame_time"), config=meta.get("config"),
                      image=np.asarray(arrays["image"]), alpha=np.asarray(arrays["alpha"]),
                      tests=np.asarray(arrays["tests"]))

    def frames(self, scene, bvh, method, rate, count, coverage=None, shadows=None
               ) -> list[Render]:
        return [self.render(scene, bvh, method, rate, coverage, i, shadows) for i in range(count)]

    def references(self, scene: str, bvh: str) -> list[Render]:
        return self.frames(scene, bvh, "ray", self.spec.reference_rate, self.spec.repeats)

    def release(self, scene: str) -> None:
        """Free a finished scene's device buffers, pixels and jax's own caches (its records
        stay). Every executable XLA:CPU keeps holds memory maps, and a six-scene sweep that kept
        them all ran out of them (LLVM "Cannot allocate memory", vm.max_map_count). The render
        passes live in a bounded LRU (``hairjax.renderer.compiled``) and need no clearing; the
        BVH build's jitted passes sit in jax's per-shape caches, which ``clear_caches`` empties
        (each scene has its own segment count, so they would never be hit again)."""
        for k in [k for k in self._prepared if k[0] == scene]:
            del self._prepared[k]
        for r in self._renders.values():
            if r.scene == scene:
                r.image = r.alpha = r.tests = None
        import gc

        import jax

        jax.clear_caches()
        gc.collect()

    def records(self) -> list[dict]:
        return [r.record() for r in self._renders.values()]


def timed_frame(cfg, scene, frame_samples: int, *, warm_up=False, progress=False) -> dict:
    """The whole frame's times of ``cfg`` (``frame_time.FrameTime.to_dict``): a render of the
    frame's strided sample holding at least ``frame_samples`` samples, scaled. It runs in the
    config's tiles (shared ones compile nothing new); its samples fill them, so padding is at
    most the last tile's. ``warm_up``: one discarded render first."""
    w, h = cfg.image.width, cfg.image.height
    ids = frame_time.sample_pixels(w, h, cfg.render.rate, min_samples=frame_samples)
    if warm_up:
        driver.render(cfg, scene, pixels=ids)
    res = driver.render(cfg, scene, pixels=ids, progress=progress)
    return frame_time.estimate(res.timings, res.shadows, len(ids), w * h).to_dict()


def cone_variant(render) -> str:
    """The cone variant (``spec.CONE_VARIANTS``) a ``RenderConfig`` renders: the one with the
    most settings that all match (``mask`` is ``analytic`` plus one)."""
    match = [(len(kv), name) for name, kv in CONE_VARIANTS.items()
             if all(getattr(render, k) == v for k, v in kv.items())]
    return max(match)[1] if match else render.coverage


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{path}: cannot read: {e}") from None


def mean_time(renders: list[Render]) -> float:
    return statistics.fmean(r.seconds for r in renders)


def time_variation(renders: list[Render]) -> float:
    """Standard deviation (n - 1) of the render times; 0 for a single render."""
    return statistics.stdev(r.seconds for r in renders) if len(renders) > 1 else 0.0
