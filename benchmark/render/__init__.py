"""Rendering: one linear radiance layer per LED (and one ambient layer) per pose.

Path-traced radiance is linear in each emitter's radiance (docs/design.md, "Rendering: light
is linear"), so a pose is rendered once into layers and every frame is a weighted sum of them.

How the layers are rendered (each point measured or tested, see tests/test_render.py):

- the room is grey and the LEDs white, so one RGB render carries three emitters at once, one per
  channel: 9 LEDs cost 3 renders per pose (10 emitters with an ambient fixture or window, 4);
  a coloured room (an RGB reflectance anywhere) renders one white emitter per render and keeps
  the luminance of its three channels (:func:`.builder.channel`): three times the renders;
- a glossy surface (``roughness``) reflects each fixture; the reflection is in the bounce part
  of that fixture's own layer (the path starts on the surface, not on the emitter), so it is
  modulated with the fixture in every line (tests/test_rooms.py);
- every render uses the same Mitsuba scene (built once per process for a scene and camera); the
  emitters a render carries and the camera pose are set through :func:`mitsuba.traverse`, so the
  compiled kernels are reused; emitters not carried have sampling weight 0;
- the camera is the distorted-pinhole sensor plugin (:mod:`.sensor_plugin`): lens distortion is
  rendered, never resampled; film float32, box filter;
- ``method='split'`` (the default) spends the samples where positioning is decided: a layer is
  its emitter's *direct* image (what camera rays see emitted), rendered at ``led_spp`` in small
  film windows around the disk, plus everything else (*bounce*, see :mod:`.integrators`),
  rendered over the whole frame at ``spp`` and, on frames of more than 4 x
  :data:`BOUNCE_MIN_PIXELS`, at a resolution reduced by a power of two (bounce light is smooth;
  not in a room with a glossy surface: its reflections of the fixtures are sharp) and
  bilinearly upsampled.  Direct + bounce is exactly what the path tracer estimates (the
  bounce integrator subtracts the first-hit emission sample by sample), so the split is
  unbiased; the one approximation is the binned bounce (a blur of smooth light over f x f
  pixels).  ``method='full'`` renders each layer as plain path-traced frames at ``spp``.
- split layers are stored sparsely (:class:`SparseLayer`: the binned bounce image plus the
  direct-image windows, ~1/50 of a dense layer at full resolution); ``PoseLayers.leds`` is then a
  :class:`LedLayers` mapping that makes a layer dense when it is read, and that
  :func:`benchmark.sensor.compose` weights without making any layer dense (one upsampling per
  frame instead of one per LED).

- a moving pose (``Pose.velocity`` / ``angular_velocity``, :mod:`benchmark.world.motion`) renders
  through the sensors' moving twins: every sample's ray leaves from the pose at its own time
  (its line's exposure window, from mid-readout), so each line of a layer is that line's view
  averaged over its exposure: motion blur and rolling-shutter skew, rendered.  The direct-image
  windows hold the moving disk's image on the lines exposed while it is there
  (:func:`.windows.moving_disk_window`).  A still pose renders exactly as before (the same
  sensors, the same bytes).

Importing this package does not import Mitsuba; the first render does (via :func:`setup_variant`).
"""
from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from benchmark.core.camera import Camera
from benchmark.core.frames import Pose
from benchmark.core.seeds import seed_int
from benchmark.render import windows
from benchmark.render.variant import any_variant, setup_variant
from benchmark.scene import Scene
from benchmark.world.motion import Readout

__all__ = ["PoseLayers", "LedLayers", "SparseLayer", "render_pose", "render_naive", "setup_variant", "exr_bytes",
           "read_exr", "channel_groups", "clear_cache", "METHODS", "led_spp_of", "stats",
           "reset_stats"]

METHODS = ("split", "full")
# Upper bound on samples (pixels x spp) in flight in one Mitsuba pass: bounds memory; more
# samples are rendered in several passes with independent seeds and averaged.
MAX_LANES_PER_PASS = 1 << 24
# The split render's bounce light keeps at least this many pixels when it is binned.
BOUNCE_MIN_PIXELS = 1 << 16
# led_spp when the scene does not set render.led_spp.
LED_SPP_FACTOR = 16

_stats = {"mitsuba_s": 0.0, "renders": 0, "samples": 0}


def stats() -> dict:
    """Counters since :func:`reset_stats`: wall seconds inside Mitsuba (``mi.render`` and the
    kernels it runs), renders, samples traced."""
    return dict(_stats)


def reset_stats() -> None:
    _stats.update(mitsuba_s=0.0, renders=0, samples=0)


@dataclass(eq=False)
class SparseLayer:
    """One emitter's layer as rendered by the split path: bounce light binned f x f (``bounce``,
    (ceil(H/f), ceil(W/f)) float32) plus the direct image in a few windows (``tiles``: (x0, y0,
    (h, w) float32)).  :meth:`dense` is the (H, W) layer; compositions need not build it."""
    bounce: np.ndarray
    f: int
    shape: tuple[int, int]
    tiles: list

    def dense(self) -> np.ndarray:
        H, W = self.shape
        out = windows.upsample(self.bounce, self.f, W, H)
        for x0, y0, t in self.tiles:
            out[y0:y0 + t.shape[0], x0:x0 + t.shape[1]] += t
        return out


class LedLayers(Mapping):
    """led_id -> (H, W) float32 layer (a mapping; a sparse layer is made dense on each access).

    :meth:`weighted_sum` makes ``sum_i w_i(line) * layer_i`` without making the layers dense:
    the bilinear upsampling is separable, so the bounce images are upsampled along the lines
    (rows for row readout) at the binned width once per pose (:meth:`_along_lines`), weighted and
    summed per line in one batched matrix product per frame, and upsampled across once."""

    def __init__(self, layers: dict):
        self._layers = dict(sorted(layers.items()))
        self._lines: dict = {}          # (axis, f, binned shape) -> (ids, (n_lines, n, m) stack)
        self._lock = threading.Lock()   # the frames of a pose run in threads

    def __getstate__(self):            # (picklable: the cache and its lock are rebuilt)
        return {"_layers": self._layers}

    def nonfinite(self) -> dict[int, int]:
        """led_id -> the number of non-finite values in its layer (its bounce and direct tiles),
        for the LEDs that have any; checked without making a sparse layer dense."""
        out = {}
        for i, v in self._layers.items():
            parts = [v.bounce, *(t for _, _, t in v.tiles)] if isinstance(v, SparseLayer) else [v]
            n = sum(int(np.size(a) - np.count_nonzero(np.isfinite(a))) for a in parts)
            if n:
                out[i] = n
        return out

    def __setstate__(self, state):
        self.__init__(state["_layers"])

    def __getitem__(self, i):
        v = self._layers[i]
        return v.dense() if isinstance(v, SparseLayer) else v

    def __contains__(self, i) -> bool:
        # (Mapping's default looks the item up, which makes a sparse layer dense: a full-frame
        # upsampling per LED and frame in compose's membership check)
        return i in self._layers

    def __iter__(self):
        return iter(self._layers)

    def __len__(self):
        return len(self._layers)

    def shape_of(self, i) -> tuple[int, int]:
        v = self._layers[i]
        return tuple(v.shape)

    def _along_lines(self, axis: int, key: tuple) -> tuple[list, np.ndarray]:
        """The binned bounce images of every sparse layer with ``key = (f, binned shape)``,
        upsampled along the lines only: ``(ids, stack)`` with ``stack[l, k]`` line l of layer
        ``ids[k]`` at the binned resolution across ((H, n, w/f) for rows, (W, n, h/f) for
        columns).  Built once per pose (~2 ms per layer at 12.8 MP), so that a frame is one matrix product."""
        import cv2
        with self._lock:
            hit = self._lines.get((axis, *key))
            if hit is None:
                f, (h, wd) = key
                ids = [i for i, v in self._layers.items()
                       if isinstance(v, SparseLayer) and (v.f, v.bounce.shape) == key]
                H, W = self._layers[ids[0]].shape
                n_lines = H if axis == 0 else W
                stack = np.empty((n_lines, len(ids), wd if axis == 0 else h), dtype=np.float32)
                for k, i in enumerate(ids):      # (filled in place: np.stack of the parts took 3x as long)
                    b = self._layers[i].bounce
                    if axis == 0:
                        stack[:, k] = cv2.resize(b, (wd, h * f), interpolation=cv2.INTER_LINEAR)[:H]
                    else:
                        stack[:, k] = cv2.resize(b, (wd * f, h), interpolation=cv2.INTER_LINEAR)[:, :W].T
                hit = self._lines[(axis, *key)] = (ids, stack)
        return hit

    def weighted_sum(self, weights: dict, axis: int, shape: tuple[int, int]) -> np.ndarray:
        """A new (H, W) float32 frame ``sum_i weights[i][:, None] * layer_i`` (``axis=0``, one
        weight per row) or ``weights[i][None, :]`` (``axis=1``, one per column)."""
        import cv2
        H, W = shape
        out = None
        groups: dict = {}
        for i in weights:
            v = self._layers[i]
            if isinstance(v, SparseLayer) and v.f > 1:
                groups.setdefault((v.f, v.bounce.shape), []).append(i)
        for key, members in groups.items():
            ids, stack = self._along_lines(axis, key)
            wm = np.zeros((stack.shape[0], 1, len(ids)), dtype=np.float32)
            for k, i in enumerate(ids):
                if i in weights:
                    wm[:, 0, k] = weights[i]
            acc = np.matmul(wm, stack)[:, 0, :]             # per line: sum_k w_k * line of k
            f = key[0]
            if axis == 0:
                up = cv2.resize(acc, (acc.shape[1] * f, H), interpolation=cv2.INTER_LINEAR)
            else:               # (acc is (W, h/f): lines first)
                up = cv2.resize(np.ascontiguousarray(acc.T), (W, acc.shape[1] * f),
                                interpolation=cv2.INTER_LINEAR)
            if up.shape != (H, W):
                up = np.ascontiguousarray(up[:H, :W])
            out = up if out is None else np.add(out, up, out=out)
        if out is None:
            out = np.zeros((H, W), dtype=np.float32)
        for i, w in weights.items():
            v = self._layers[i]
            w = np.asarray(w, dtype=np.float32)
            if not isinstance(v, SparseLayer) or v.f == 1:
                d = v.bounce[:H, :W] if isinstance(v, SparseLayer) else self[i]
                out += d * (w[:, None] if axis == 0 else w[None, :])
            if isinstance(v, SparseLayer):
                for x0, y0, t in v.tiles:
                    ww = w[y0:y0 + t.shape[0], None] if axis == 0 else w[None, x0:x0 + t.shape[1]]
                    out[y0:y0 + t.shape[0], x0:x0 + t.shape[1]] += t * ww
        return out


@dataclass(frozen=True, eq=False)
class PoseLayers:
    pose_id: int
    ambient: np.ndarray          # (H, W) float32 radiance, W m^-2 sr^-1 (zeros if no ambient light)
    leds: Mapping                # led_id -> (H, W) float32 radiance of that LED alone incl. bounce
    #                              (a dict, or a :class:`LedLayers` of sparse split-render layers)
    has_ambient: bool = True     # False: ``ambient`` is all zeros (compose skips adding it)
    # k -> (H, W) float32: the layer of ``room.ambient``'s k-th light where it flickers (mains):
    # not in ``ambient``, it is weighted per line by its own waveform (benchmark.sensor.compose)
    lamps: dict = field(default_factory=dict)

    def nonfinite(self) -> dict[str, int]:
        """Each layer with non-finite radiance (``ambient``, ``lamp k``, ``led i``): how many values."""
        out = {}
        for name, a in [("ambient", self.ambient), *((f"lamp {k}", v) for k, v in sorted(self.lamps.items()))]:
            n = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
            if n:
                out[name] = n
        leds = self.leds.nonfinite() if isinstance(self.leds, LedLayers) else {
            i: int(np.size(v) - np.count_nonzero(np.isfinite(v))) for i, v in self.leds.items()}
        out.update({f"led {i}": n for i, n in leds.items() if n})
        return out

    def compose(self, weights: dict[int, float] | None = None, ambient: float = 1.0) -> np.ndarray:
        """``ambient * (ambient_layer + the lamp layers) + sum_i weights[i] * led_layer_i`` (all
        LEDs at 1 by default; a flickering lamp at its mean)."""
        out = self.ambient.astype(np.float32) * np.float32(ambient)
        for lamp in self.lamps.values():
            out = out + np.float32(ambient) * lamp
        for i in self.leds:
            w = 1.0 if weights is None else weights.get(i, 0.0)
            if w:
                out = out + np.float32(w) * self.leds[i]
        return out


def channel_groups(scene: Scene) -> list[list[str]]:
    """The emitter keys of each RGB render, three per render: the LEDs in id order, then the
    ambient fixture (if any).  In a coloured room (a surface's RGB reflectance), one per render:
    each emitter lights all three channels and its layer is their luminance
    (:func:`.builder.channel`)."""
    from benchmark.render.builder import emitters, spectrally_flat
    keys = [e.key for e in emitters(scene)]
    k = 3 if spectrally_flat(scene) else 1
    return [keys[i:i + k] for i in range(0, len(keys), k)]


def _channels(scene: Scene, keys: list[str]) -> list[int]:
    """The RGB channel of each emitter of a render (:data:`.builder.WHITE` in a coloured room)."""
    from benchmark.render.builder import WHITE, spectrally_flat
    return list(range(len(keys))) if spectrally_flat(scene) else [WHITE] * len(keys)


# --------------------------------------------------------------------------------- the renderer
class _Renderer:
    """One Mitsuba scene for a (scene, camera) pair, reused across poses and layers."""

    def __init__(self, scene: Scene, camera: Camera):
        self.variant = setup_variant(scene.render.variant)
        import mitsuba as mi

        from benchmark.render import builder, integrators, sensor_plugin
        integrators.register()
        self.mi, self.builder, self.sp = mi, builder, sensor_plugin
        self.scene, self.camera = scene, camera
        self.pose = Pose(-1, np.array([0.5 * scene.room.size_m[0], 0.5 * scene.room.size_m[1],
                                       0.0]), np.eye(3))
        self.mi_scene = mi.load_dict(builder.scene_dict(scene, camera, self.pose))
        self.params = mi.traverse(self.mi_scene)
        self.sensors: dict[Any, tuple[Any, Any]] = {}     # extra sensors: key -> (sensor, params)
        self.integrators: dict[Any, Any] = {}
        self.emission: tuple | None = None
        # a glossy surface holds sharp images of the fixtures, not smooth light: never binned
        self.bounce_f = (1 if builder.glossy(scene) else
                         windows.bounce_factor(camera.width, camera.height, BOUNCE_MIN_PIXELS))
        self.readout = Readout.of(scene, camera)
        self.lock = threading.RLock()

    # ------------------------------------------------------------------------------- parts
    def integrator(self, kind: str, max_depth: int | None = None):
        max_depth = self.scene.render.max_depth if max_depth is None else max_depth
        key = (kind, max_depth)
        if key not in self.integrators:
            t = "path" if kind == "path" else "occbench_bounce"
            self.integrators[key] = self.mi.load_dict({"type": t, "max_depth": int(max_depth)})
        return self.integrators[key]

    def sensor(self, key=None, moving: bool = False):
        """The scene's full-frame sensor (``key=None``), the binned bounce sensor (``'bounce'``)
        or a window sensor (``('windows', n, w, h)``), posed at the current pose; ``moving``: its
        moving twin (rays from the pose at each sample's time, :mod:`.sensor_plugin`)."""
        if key is None and not moving:
            return self.mi_scene.sensors()[0]
        if (key, moving) not in self.sensors:
            b, cam = self.builder, self.camera
            ro = self.readout if moving else None
            if key is None:
                d = self.sp.sensor_dict(cam, self.pose, b.film_dict(cam.width, cam.height),
                                        b.sampler_dict(1), readout=ro)
            elif key == "bounce":
                f = self.bounce_f
                film = b.film_dict(math.ceil(cam.width / f), math.ceil(cam.height / f))
                d = self.sp.sensor_dict(cam, self.pose, film, b.sampler_dict(1), pixel_scale=f,
                                        readout=ro)
            else:
                _, n, w, h = key
                d = self.sp.sensor_dict(cam, self.pose, b.film_dict(w, n * h), b.sampler_dict(1),
                                        windows=(n, w, h), readout=ro)
            s = self.mi.load_dict(d)
            self.sensors[(key, moving)] = (s, self.mi.traverse(s))
        return self.sensors[(key, moving)][0]

    def set_pose(self, pose: Pose) -> None:
        self.pose = pose
        self.sp.set_pose(self.params, "sensor.", pose)
        self.params.update()
        for _, params in self.sensors.values():
            self.sp.set_pose(params, "", pose)
            params.update()

    def set_windows(self, key, offsets, moving: bool = False) -> None:
        params = self.sensors[(key, moving)][1]
        self.sp.set_windows(params, "", offsets)
        params.update()

    def set_emission(self, channels: dict[str, int]) -> None:
        key = tuple(sorted(channels.items()))
        if key != self.emission:
            self.builder.set_emission(self.params, self.scene, channels)
            self.params.update()
            self.emission = key

    def render(self, *, spp: int, seed: int, sensor=None, integrator=None) -> np.ndarray:
        """(h, w, 3) float32 of the current pose and emission, in passes of bounded size."""
        mi = self.mi
        sensor = self.sensor() if sensor is None else sensor
        integrator = self.integrator("path") if integrator is None else integrator
        w, h = (int(v) for v in sensor.film().crop_size())
        passes = windows.spp_passes(spp, MAX_LANES_PER_PASS // (w * h))
        t0 = time.perf_counter()
        if len(passes) == 1:
            out = np.array(mi.render(self.mi_scene, sensor=sensor, integrator=integrator,
                                     spp=spp, seed=seed), dtype=np.float32)
        else:
            out = None
            for k, n in enumerate(passes):
                img = np.array(mi.render(self.mi_scene, sensor=sensor, integrator=integrator,
                                         spp=n, seed=seed_int(seed, "pass", k)), dtype=np.float32)
                out = img * np.float32(n) if out is None else out + img * np.float32(n)
            out /= np.float32(spp)
        _stats["mitsuba_s"] += time.perf_counter() - t0
        _stats["renders"] += 1
        _stats["samples"] += w * h * spp
        return out


_cache: dict[str, _Renderer] = {}
_cache_lock = threading.Lock()
MAX_CACHED = 2


def _key(scene: Scene, camera: Camera) -> str:
    import json
    return json.dumps([scene.to_dict(), camera.to_json()], sort_keys=True, default=str)


def _renderer(scene: Scene, camera: Camera) -> _Renderer:
    setup_variant(scene.render.variant)     # (re)selects this scene's variant if another was set
    k = _key(scene, camera)
    with _cache_lock:
        r = _cache.pop(k, None)
        if r is None:
            r = _Renderer(scene, camera)
        _cache[k] = r                       # most recently used last
        while len(_cache) > MAX_CACHED:
            _cache.pop(next(iter(_cache)))
        return r


def clear_cache() -> None:
    with _cache_lock:
        _cache.clear()


def _advance(progress, n: int = 1) -> None:
    if progress is None:
        return
    if hasattr(progress, "update"):
        progress.update(n)
    else:
        progress(n)


def led_spp_of(scene: Scene, spp: int | None = None) -> int:
    """Samples per pixel of the LEDs' direct images in the split render."""
    if scene.render.led_spp is not None:
        return int(scene.render.led_spp)
    return LED_SPP_FACTOR * int(spp or scene.render.spp)


# ------------------------------------------------------------------------------------- the API
def render_pose(scene: Scene, camera: Camera, pose: Pose, *, spp: int | None = None,
                progress: Callable[[int], Any] | Any = None, method: str = "split",
                led_spp: int | None = None) -> PoseLayers:
    """Render the ambient layer and one layer per LED for ``pose``.

    ``camera`` is ``Camera.from_spec(scene.camera, scene.render.scale)`` (already scaled).
    ``spp`` overrides ``scene.render.spp`` (the bounce light's, or with ``method='full'`` every
    pixel's samples); ``led_spp`` overrides the direct images' (default ``render.led_spp``, else
    16 x spp).  ``progress`` (a callable taking a count, or an object with ``update(n)`` such as a
    tqdm bar) is advanced by one per emitter group (RGB render).
    Deterministic: the same inputs give the same bytes (seeds from ``seed_int``).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    spp = int(spp or scene.render.spp)
    led_spp = int(led_spp or led_spp_of(scene, spp))
    r = _renderer(scene, camera)
    H, W = camera.height, camera.width
    layers: dict[str, np.ndarray] = {}
    with r.lock:
        r.set_pose(pose)
        for g, keys in enumerate(channel_groups(scene)):
            cs = _channels(scene, keys)
            r.set_emission(dict(zip(keys, cs)))
            seed = seed_int(scene.seed, "render", pose.pose_id, g)
            if method == "full":
                img = r.render(spp=spp, seed=seed,
                               sensor=r.sensor(None, True) if pose.moving else None)
                chans = [r.builder.channel(img, c) for c in cs]
            else:
                chans = _render_split(r, keys, cs, spp, led_spp, seed)
            layers.update(zip(keys, chans))
            _advance(progress)
    ambient, lamps = _ambient_layers(scene, layers)
    has_ambient = ambient is not None
    if ambient is None:
        ambient = np.zeros((H, W), dtype=np.float32)
    leds = {int(k.split("_")[1]): v for k, v in layers.items()}
    return PoseLayers(pose_id=pose.pose_id, ambient=ambient, leds=LedLayers(leds),
                      has_ambient=has_ambient, lamps=lamps)


def _ambient_layers(scene: Scene, layers: dict) -> tuple[np.ndarray | None, dict]:
    """Takes ``room.ambient``'s layers out of ``layers``: the steady lights summed into one dense
    layer (None: there is none), the flickering lamps' each its own ({k: layer})."""
    from benchmark.render.builder import ambient_key
    ambient, lamps = None, {}
    for k, (_, amb) in enumerate(scene.room.ambients):
        v = layers.pop(ambient_key(k))
        v = v.dense() if isinstance(v, SparseLayer) else v
        if getattr(amb, "flickers", False):
            lamps[k] = v
        else:
            ambient = v if ambient is None else ambient + v
    return ambient, lamps


def _render_split(r: _Renderer, keys: list[str], cs: list[int], spp: int, led_spp: int,
                  seed: int) -> list[SparseLayer]:
    """Bounce over the frame (binned where large) + direct images in windows: one sparse
    (H, W) layer per emitter of ``keys``, each read from its channel of ``cs``."""
    cam, f, mv = r.camera, r.bounce_f, r.pose.moving
    ch = r.builder.channel
    bounce = r.render(spp=spp, seed=seed, sensor=r.sensor("bounce", mv),
                      integrator=r.integrator("bounce"))
    out = [SparseLayer(ch(bounce, c), f, (cam.height, cam.width), []) for c in cs]
    from benchmark.render.builder import emitters
    em = {e.key: e for e in emitters(r.scene)}
    boxes, whole = [], []
    for c, k in enumerate(keys):
        if em[k].shape == "rectangle":   # a window: direct over the whole frame (an LED's
            # panel or ring lies inside the disk of its circumradius, which bounds its window)
            whole.append(c)
            continue
        box = windows.moving_disk_window(cam, r.pose, em[k].center, em[k].radius, r.readout,
                                          em[k].normal)
        if box == "frame":
            whole.append(c)
        elif box is not None:
            boxes.append((c, box))
    direct_seed = seed_int(seed, "direct")
    if boxes:
        ww = windows.bucket(max(b[2] - b[0] + 1 for _, b in boxes))
        wh = windows.bucket(max(b[3] - b[1] + 1 for _, b in boxes))
        key = ("windows", len(boxes), ww, wh)
        sensor = r.sensor(key, mv)
        r.set_windows(key, [(b[0], b[1]) for _, b in boxes], mv)
        img = r.render(spp=led_spp, seed=direct_seed, sensor=sensor,
                       integrator=r.integrator("path", max_depth=1))
        for j, (c, (x0, y0, _, _)) in enumerate(boxes):
            tile = ch(img[j * wh:(j + 1) * wh], cs[c])
            h, w = min(wh, cam.height - y0), min(ww, cam.width - x0)
            out[c].tiles.append((x0, y0, np.ascontiguousarray(tile[:h, :w])))
    if whole:   # a disk the windows cannot bound: its direct image over the whole frame
        img = r.render(spp=spp, seed=seed_int(seed, "direct-frame"),
                       sensor=r.sensor(None, True) if mv else None,
                       integrator=r.integrator("path", max_depth=1))
        for c in whole:
            out[c].tiles.append((0, 0, ch(img, cs[c])))
    return out


def render_naive(scene: Scene, camera: Camera, pose: Pose, *, leds=None, ambient: bool = True,
                 spp: int | None = None, seed_key: Any = "naive",
                 crop: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """One plain path-traced frame, (H, W) float32, with the LEDs ``leds`` (all by default)
    and, if ``ambient``, the ambient lights on (steady, a flickering lamp at its mean).  The reference for tests and the baseline of
    the performance harness (a frame rendered the obvious way).  ``crop`` = (x0, y0, w, h)
    renders only that film crop window (the same pixels, as a (h, w) array)."""
    from benchmark.render.builder import ambient_key, emitters, film_dict, led_key, sampler_dict
    spp = int(spp or scene.render.spp)
    on = {led_key(int(i)) for i in (range(scene.leds.n) if leds is None else leds)}
    if ambient:
        on.update(ambient_key(k) for k in range(len(scene.room.ambients)))
    keys = [e.key for e in emitters(scene) if e.key in on]
    shape = (camera.height, camera.width) if crop is None else (int(crop[3]), int(crop[2]))
    if not keys:
        return np.zeros(shape, dtype=np.float32)
    r = _renderer(scene, camera)
    with r.lock:
        sensor = r.sensor(None, True) if pose.moving else None
        if crop is not None:     # (Mitsuba compiles each crop offset anew: for references only)
            sensor = r.mi.load_dict(r.sp.sensor_dict(
                camera, pose, film_dict(camera.width, camera.height, crop), sampler_dict(1),
                readout=r.readout if pose.moving else None))
        r.set_pose(pose)
        c = _channels(scene, keys[:1])[0]
        r.set_emission({k: c for k in keys})
        img = r.render(spp=spp, seed=seed_int(scene.seed, "render", pose.pose_id, seed_key),
                       sensor=sensor)
    return r.builder.channel(img, c)


# --------------------------------------------------------------------------------- EXR files
_exr_lock = threading.Lock()


@contextlib.contextmanager
def _exr_threads():
    """Mitsuba's OpenEXR reader and writer wait on a pool of Dr.Jit's thread count less one, and
    with one thread (a pool worker's share on a 2-core machine: ``OCCBENCH_DRJIT_THREADS=1``) they
    wait forever (mitsuba-renderer/mitsuba3#21).  Two threads while a file is read or written; the
    bytes do not depend on the count (``tests/test_render.py``)."""
    import drjit as dr
    with _exr_lock:
        n = dr.thread_count()
        if n < 2:
            dr.set_thread_count(2)
        try:
            yield
        finally:
            if n < 2:
                dr.set_thread_count(n)


def exr_bytes(layer: np.ndarray) -> bytes:
    """A (H, W) float32 radiance layer as the bytes of a single-channel (Y) float32 OpenEXR file
    (ZIP-compressed, written by Mitsuba's Bitmap; the same layer gives the same bytes)."""
    any_variant()
    import mitsuba as mi
    a = np.ascontiguousarray(layer, dtype=np.float32)
    if a.ndim != 2:
        raise ValueError(f"a layer is (H, W), got shape {a.shape}")
    stream = mi.MemoryStream()
    with _exr_threads():
        mi.Bitmap(a, mi.Bitmap.PixelFormat.Y).write(stream, mi.Bitmap.FileFormat.OpenEXR)
    return bytes(stream.raw_buffer())


def read_exr(data: bytes | str | Any) -> np.ndarray:
    """The (H, W) float32 layer of an EXR file written by :func:`exr_bytes` (bytes or a path)."""
    any_variant()
    import mitsuba as mi
    if not isinstance(data, (bytes, bytearray, memoryview)):
        with open(data, "rb") as fh:
            data = fh.read()
    stream = mi.MemoryStream()
    stream.write(bytes(data))
    stream.seek(0)
    with _exr_threads():
        a = np.array(mi.Bitmap(stream, mi.Bitmap.FileFormat.OpenEXR), dtype=np.float32)
    return a[..., 0] if a.ndim == 3 else a
