"""Scene files (schema ``occbench/scene-v1``): strict validation, camera presets and seeds.

A scene file is parsed with ``yaml.safe_load`` only, validated by pydantic models that forbid
unknown keys, and frozen.  Everything downstream receives the resolved :class:`Scene`; nothing
re-reads YAML.  Errors are raised as :class:`SceneError` with one line naming the file, the key
and the reason.
"""
from __future__ import annotations

import hashlib
import json
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

SCHEMA = "occbench/scene-v1"
SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
CAMERAS_DIR = SCENES_DIR / "cameras"

# Radiometry constants (DESIGN.md, "Rendering: light is linear").  A phosphor-white LED's
# luminous efficacy of radiation, and the mean wavelength of its spectrum.
LUMINOUS_EFFICACY_LM_PER_W = 300.0
MEAN_WAVELENGTH_M = 550e-9
PLANCK_J_S = 6.62607015e-34
LIGHT_SPEED_M_S = 299792458.0
PHOTON_ENERGY_J = PLANCK_J_S * LIGHT_SPEED_M_S / MEAN_WAVELENGTH_M


def led_radiance(luminous_flux_lm: float, radius_m: float) -> float:
    """Radiance (W m⁻² sr⁻¹) of a Lambertian disk emitter: L = Φ / (K π A)."""
    return luminous_flux_lm / (LUMINOUS_EFFICACY_LM_PER_W * math.pi * math.pi * radius_m ** 2)


# Sanity limits: a scene beyond these is a typo, and would exhaust memory before it failed.
MAX_PIXELS = 64_000_000
MAX_LEDS = 4096
MAX_POSES = 1_000_000
ROOM_SIDE_M = (0.1, 1000.0)        # a room side outside this range is a typo (cm for m, ...)
MIN_LED_RADIUS_M = 5e-4            # smaller emitters overflow float32 radiance at any real flux
MAX_FLUX_LM = 1e6                  # a stadium floodlight; more is a typo
MIN_CLEARANCE_M = 0.01             # the camera stays at least this far below the LEDs


class SceneError(ValueError):
    """A user error in a scene file; ``str()`` is the one line to show."""


def _finite(v: Any) -> Any:
    for x in np.ravel(np.asarray(v, dtype=float)):
        if not math.isfinite(x):
            raise ValueError("must be a finite number")
    return v


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
RoomSide = Annotated[float, Field(ge=ROOM_SIDE_M[0], le=ROOM_SIDE_M[1], allow_inf_nan=False)]
Flux = Annotated[float, Field(gt=0, le=MAX_FLUX_LM, allow_inf_nan=False)]
Radius = Annotated[float, Field(ge=MIN_LED_RADIUS_M, le=10.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Float = Annotated[float, Field(allow_inf_nan=False)]
Unit = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


# ----------------------------------------------------------------------------------------- room
class Material(Strict):
    reflectance: Unit


class Materials(Strict):
    floor: Material = Material(reflectance=0.3)
    walls: Material = Material(reflectance=0.7)
    ceiling: Material = Material(reflectance=0.8)


class AmbientNone(Strict):
    type: Literal["none"]


class AmbientFixture(Strict):
    """An unmodulated ceiling lamp (a distractor: bright, but no id)."""

    type: Literal["fixture"]
    center_m: tuple[Float, Float]
    radius_m: Radius = 0.1
    luminous_flux_lm: Flux = 1000.0


Ambient = Annotated[Union[AmbientNone, AmbientFixture], Field(discriminator="type")]


class Room(Strict):
    size_m: tuple[RoomSide, RoomSide, RoomSide]
    materials: Materials = Materials()
    ambient: Ambient = AmbientNone(type="none")


# ----------------------------------------------------------------------------------------- LEDs
class GridLayout(Strict):
    type: Literal["grid"]
    rows: Annotated[int, Field(ge=1)]
    cols: Annotated[int, Field(ge=1)]
    pitch_m: tuple[PosFloat, PosFloat]
    center_m: tuple[Float, Float]


class ListLayout(Strict):
    type: Literal["list"]
    positions_m: list[tuple[Float, Float]] = Field(min_length=1)


Layout = Annotated[Union[GridLayout, ListLayout], Field(discriminator="type")]


class DiskShape(Strict):
    type: Literal["disk"]
    radius_m: Radius


class ModNone(Strict):
    type: Literal["none"]


class ModFrequency(Strict):
    """Each LED a square wave at its own frequency (Luxapose, MobiCom 2014)."""

    type: Literal["frequency"]
    frequencies_hz: list[PosFloat] = Field(min_length=1)
    duty: Annotated[float, Field(gt=0, lt=1)] = 0.5


class ModOok(Strict):
    """Manchester-coded packets with a header carrying the LED id (IEEE 802.15.7 camera modes)."""

    type: Literal["ook"]
    symbol_rate_hz: PosFloat = 4000.0
    id_bits: Annotated[int, Field(ge=1, le=16)] = 6


Modulation = Annotated[Union[ModNone, ModFrequency, ModOok], Field(discriminator="type")]


class Leds(Strict):
    layout: Layout
    height_m: PosFloat
    shape: DiskShape
    luminous_flux_lm: Flux
    activation_order: list[Annotated[int, Field(ge=0)]] | None = None
    counts: list[Annotated[int, Field(ge=1)]] | None = Field(default=None, min_length=1)
    modulation: Modulation = ModNone(type="none")

    def positions_xy(self) -> np.ndarray:
        lay = self.layout
        if isinstance(lay, ListLayout):
            return np.asarray(lay.positions_m, dtype=float)
        r, c = np.meshgrid(np.arange(lay.rows), np.arange(lay.cols), indexing="ij")
        x = lay.center_m[0] + (c.ravel() - (lay.cols - 1) / 2) * lay.pitch_m[0]
        y = lay.center_m[1] + (r.ravel() - (lay.rows - 1) / 2) * lay.pitch_m[1]
        return np.stack([x, y], axis=1)

    @property
    def n(self) -> int:
        lay = self.layout
        return len(lay.positions_m) if isinstance(lay, ListLayout) else lay.rows * lay.cols

    @model_validator(mode="after")
    def _check(self) -> "Leds":
        n = self.n
        if n > MAX_LEDS:
            raise ValueError(f"{n} LEDs is more than the {MAX_LEDS} supported")
        order = self.activation_order
        if order is not None and len(set(order)) != len(order):
            dup = next(i for i in order if order.count(i) > 1)
            raise ValueError(f"activation_order: LED id {dup} appears twice")
        if order is not None and sorted(order) != list(range(n)):
            raise ValueError(f"activation_order: must be a permutation of the LED ids 0..{n - 1}")
        if self.counts is not None and len(set(self.counts)) != len(self.counts):
            raise ValueError("counts: an LED count appears twice")
        for k in self.counts or []:
            if k > n:
                raise ValueError(f"counts: {k} is more than the {n} LEDs of the layout")
        if isinstance(self.modulation, ModFrequency) and len(self.modulation.frequencies_hz) != n:
            raise ValueError(
                f"modulation.frequencies_hz has {len(self.modulation.frequencies_hz)} values "
                f"for {n} LEDs")
        if isinstance(self.modulation, ModFrequency) and len(set(self.modulation.frequencies_hz)) != n:
            raise ValueError("modulation.frequencies_hz: two LEDs share a frequency")
        if isinstance(self.modulation, ModOok) and n > 2 ** self.modulation.id_bits:
            raise ValueError(f"modulation.id_bits: {n} LEDs need more than {self.modulation.id_bits} bits")
        xy = self.positions_xy()
        if n > 1:
            d = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(-1)) + np.eye(n) * 1e9
            if d.min() < 2 * self.shape.radius_m:
                raise ValueError("layout: two LEDs overlap (closer than one diameter)")
        return self

    @property
    def order(self) -> list[int]:
        return list(self.activation_order) if self.activation_order is not None else list(range(self.n))

    @property
    def led_counts(self) -> list[int]:
        return list(self.counts) if self.counts is not None else [self.n]


# --------------------------------------------------------------------------------------- camera
class Distortion(Strict):
    k1: Float = 0.0
    k2: Float = 0.0
    p1: Float = 0.0
    p2: Float = 0.0
    k3: Float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], dtype=float)


class SensorSpec(Strict):
    """EMVA 1288 linear camera model parameters, plus rolling shutter and ISP settings."""

    exposure_s: PosFloat = 1.0e-4
    f_number: PosFloat = 1.9
    quantum_efficiency: Annotated[float, Field(gt=0, le=1)] = 0.6
    full_well_e: PosFloat = 6000.0
    read_noise_e: NonNegFloat = 2.5
    dark_current_e_per_s: NonNegFloat = 10.0
    gain_dn_per_e: PosFloat = 0.17
    bit_depth: Annotated[int, Field(ge=8, le=16)] = 10
    black_level_dn: NonNegFloat = 0.0
    prnu: Annotated[float, Field(ge=0, lt=0.5)] = 0.01
    dsnu_e: NonNegFloat = 1.0
    row_time_s: PosFloat = 1.0e-5
    readout: Literal["rows", "columns"] = "rows"
    blooming: bool = True
    output: Literal["png16", "jpeg"] = "png16"
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 92
    bayer: bool = False
    gamma: PosFloat = 1.0
    white_balance: tuple[PosFloat, PosFloat, PosFloat] = (1.0, 1.0, 1.0)


class CameraSpec(Strict):
    name: str
    resolution_px: tuple[Annotated[int, Field(ge=8)], Annotated[int, Field(ge=8)]]
    pixel_size_mm: tuple[PosFloat, PosFloat]
    focal_length_mm: PosFloat
    principal_point_px: tuple[Float, Float] | None = None
    distortion: Distortion = Distortion()
    sensor: SensorSpec = SensorSpec()

    @model_validator(mode="after")
    def _check(self) -> "CameraSpec":
        w, h = self.resolution_px
        if w * h > MAX_PIXELS:
            raise ValueError(f"resolution_px: {w}x{h} is more than {MAX_PIXELS // 1_000_000} MP")
        return self


# ---------------------------------------------------------------------------------------- poses
class Range(Strict):
    start: Float
    stop: Float
    num: Annotated[int, Field(ge=1, le=100_000)]

    def values(self) -> np.ndarray:
        return np.linspace(self.start, self.stop, self.num)


class Orientation(Strict):
    yaw_deg: Float = 0.0
    tilt_deg: Annotated[float, Field(ge=0, lt=90, allow_inf_nan=False)] = 0.0
    tilt_azimuth_deg: Float = 0.0
    jitter_deg: NonNegFloat = 0.0


class GridPoses(Strict):
    type: Literal["grid"]
    x_m: Range
    y_m: Range
    z_m: Float | Range = 0.0
    orientation: Orientation = Orientation()


class RandomPoses(Strict):
    type: Literal["random"]
    count: Annotated[int, Field(ge=1, le=MAX_POSES)]
    x_m: tuple[Float, Float]
    y_m: tuple[Float, Float]
    z_m: tuple[Float, Float] = (0.0, 0.0)
    tilt_deg: tuple[NonNegFloat, NonNegFloat] = (0.0, 0.0)
    yaw_deg: tuple[Float, Float] = (-180.0, 180.0)

    @model_validator(mode="after")
    def _ranges(self) -> "RandomPoses":
        for key in ("x_m", "y_m", "z_m", "tilt_deg", "yaw_deg"):
            lo, hi = getattr(self, key)
            if lo > hi:
                raise ValueError(f"{key}: [{lo:g}, {hi:g}] is not a range (low above high)")
        return self


Poses = Annotated[Union[GridPoses, RandomPoses], Field(discriminator="type")]


class Imu(Strict):
    tilt_sigma_deg: NonNegFloat = 0.5
    yaw_sigma_deg: NonNegFloat = 3.0


class Render(Strict):
    variant: str = "llvm_ad_rgb"
    spp: Annotated[int, Field(ge=1, le=1 << 20)] = 64
    max_depth: Annotated[int, Field(ge=1, le=64)] = 4
    scale: Annotated[float, Field(gt=0, le=1)] = 1.0
    led_spp: Annotated[int, Field(ge=1, le=1 << 20)] | None = None

    @field_validator("variant")
    @classmethod
    def _variant(cls, v: str) -> str:
        ok = ("llvm_ad_rgb", "llvm_ad_mono", "scalar_rgb", "scalar_mono", "cuda_ad_rgb", "cuda_ad_mono")
        if v not in ok:
            raise ValueError(f"unknown variant {v!r}; use one of {', '.join(ok)}")
        return v


class Scene(Strict):
    schema_: Literal["occbench/scene-v1"] = Field(alias="schema")
    name: Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9._-]+$")]
    seed: Annotated[int, Field(ge=0, lt=2 ** 63)]
    room: Room
    leds: Leds
    camera: CameraSpec
    poses: Poses
    imu: Imu = Imu()
    render: Render = Render()

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @model_validator(mode="after")
    def _geometry(self) -> "Scene":
        W, D, H = self.room.size_m
        w, h = (round(v * self.render.scale) for v in self.camera.resolution_px)
        if min(w, h) < 8:
            raise ValueError(f"render.scale: {self.render.scale:g} makes the image {w}x{h} px "
                             "(at least 8x8 needed)")
        L = self.leds
        if L.height_m > H:
            raise ValueError(f"leds.height_m: {L.height_m} m is above the ceiling ({H} m)")
        for i, (x, y) in enumerate(L.positions_xy()):
            r = L.shape.radius_m
            if not (r <= x <= W - r and r <= y <= D - r):
                raise ValueError(f"leds.layout: LED {i} at ({x:.3f}, {y:.3f}) m is outside the room "
                                 f"({W} x {D} m)")
        P = self.poses
        if isinstance(P, GridPoses):
            xs, ys = P.x_m.values(), P.y_m.values()
            zs = P.z_m.values() if isinstance(P.z_m, Range) else np.array([P.z_m])
            if len(xs) * len(ys) * len(zs) > MAX_POSES:
                raise ValueError(f"poses: more than {MAX_POSES} poses")
            boxes = [("x_m", xs.min(), xs.max(), W), ("y_m", ys.min(), ys.max(), D),
                     ("z_m", zs.min(), zs.max(), L.height_m)]
        else:
            boxes = [("x_m", *sorted(P.x_m), W), ("y_m", *sorted(P.y_m), D),
                     ("z_m", *sorted(P.z_m), L.height_m)]
        for key, lo, hi, top in boxes:
            if key == "z_m" and lo >= 0 and hi > top - MIN_CLEARANCE_M:
                raise ValueError(f"poses.z_m: a camera at {hi:g} m is not at least "
                                 f"{MIN_CLEARANCE_M:g} m below the LEDs (at {top:g} m)")
            if lo < 0 or hi > top:
                raise ValueError(f"poses.{key}: camera at {lo:g}..{hi:g} m is outside the room "
                                 f"(0..{top:g} m{' and below the LEDs' if key == 'z_m' else ''})")
        amb = self.room.ambient
        if isinstance(amb, AmbientFixture):
            x, y = amb.center_m
            if not (0 <= x <= W and 0 <= y <= D):
                raise ValueError("room.ambient.center_m: the fixture is outside the room")
            if abs(L.height_m - H) < 1e-3:     # on the ceiling with the LEDs: must not overlap one
                d = np.hypot(*(L.positions_xy() - np.array([x, y])).T)
                if d.min() < L.shape.radius_m + amb.radius_m:
                    raise ValueError(f"room.ambient: the fixture overlaps LED {int(d.argmin())} on "
                                     "the ceiling")
        return self

    # Convenience views ---------------------------------------------------------------------
    def led_positions(self) -> np.ndarray:
        xy = self.leds.positions_xy()
        return np.column_stack([xy, np.full(len(xy), self.leds.height_m)])

    def to_dict(self) -> dict:
        return self.model_dump(mode="json", by_alias=True)


# --------------------------------------------------------------------------------------- loading
_TAGS = {"grid", "list", "none", "fixture", "disk", "frequency", "ook", "random",
         "function-after", "function-before", "tuple", "list[...]"}


def format_validation_error(err: ValidationError, source: str) -> str:
    e = err.errors()[0]
    loc = [str(p) for p in e["loc"] if not (isinstance(p, str) and (p in _TAGS or "[" in p))]
    key = ".".join(loc)
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        msg = "unknown key (check its spelling against the schema in the README)"
    elif e["type"] == "missing":
        msg = "required key is missing"
    inp = e.get("input")
    if e["type"] not in ("missing", "extra_forbidden") and isinstance(inp, (int, float, str)):
        got = repr(inp)
        msg += f" (got {got if len(got) <= 60 else got[:57] + '...'})"
    msg = " ".join(msg.split())         # one line, whatever the message
    more = len(err.errors()) - 1
    # model-level checks name their own key at the start of the message
    head = f"{source}: {key}: {msg}" if key else f"{source}: {msg}"
    return head + (f" [+{more} more]" if more else "")


MAX_FILE_BYTES = 1 << 20          # a scene or camera file larger than 1 MiB is not a scene file

_FLOAT_RE = re.compile(r"""^[-+]?(?:[0-9][0-9_]*\.?[0-9_]*(?:[eE][-+]?[0-9]+)?|\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |\.(?:inf|Inf|INF)|[-+]\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$""", re.X)


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` (no tag constructs an object, ever), plus: a key given twice is an error,
    and ``1e-4`` is a float (YAML 1.2; YAML 1.1 would make it the string "1e-4")."""

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, "a mapping key must be a plain value", key_node.start_mark) from None
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} is given twice", key_node.start_mark)
            seen[key] = True
        return super().construct_mapping(node, deep=deep)


# YAML 1.2 floats: replace the 1.1 float resolver (which needs a dot before an exponent).
_Loader.yaml_implicit_resolvers = {
    k: [(tag, r) for tag, r in v if tag != "tag:yaml.org,2002:float"]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_RE, list("-+0123456789."))


def _read_yaml(path: Path) -> Any:
    try:
        with open(path, "rb") as f:             # bounded: /dev/zero is not a scene file either
            raw = f.read(MAX_FILE_BYTES + 1)
        if len(raw) > MAX_FILE_BYTES:
            raise SceneError(f"{path}: too large for a scene file (more than {MAX_FILE_BYTES} bytes)")
        text = raw.decode("utf-8")
    except FileNotFoundError:
        raise SceneError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path}: cannot read: {exc}") from None
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise SceneError(f"{path}: malformed YAML{where}: {problem}") from None
    except RecursionError:
        raise SceneError(f"{path}: malformed YAML: nested too deeply") from None


def camera_preset(name: str) -> dict:
    """A phone camera from ``scenes/cameras/NAME.yaml`` as a plain mapping."""
    if not isinstance(name, str) or not name.replace("-", "").replace("_", "").replace(".", "").isalnum():
        raise SceneError(f"camera: {name!r} is not a camera name")
    path = CAMERAS_DIR / f"{name}.yaml"
    if not path.exists():
        have = ", ".join(sorted(p.stem for p in CAMERAS_DIR.glob("*.yaml")))
        raise SceneError(f"camera: no camera file {path.name} in scenes/cameras/ (have: {have})")
    data = _read_yaml(path)
    if not isinstance(data, dict):
        raise SceneError(f"{path}: a camera file must be a mapping")
    return data


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def resolve_camera(data: dict) -> dict:
    """``camera: NAME`` or ``camera: {preset: NAME, <overrides>}`` → the full camera mapping."""
    cam = data.get("camera")
    if isinstance(cam, str):
        cam = camera_preset(cam)
    elif isinstance(cam, dict) and "preset" in cam:
        over = {k: v for k, v in cam.items() if k != "preset"}
        cam = _merge(camera_preset(cam["preset"]), over)
    return {**data, "camera": cam}


MAX_VALUES = 100_000      # values in a scene file, counting each YAML alias expansion


def _check_size(data: Any, source: str) -> None:
    """Refuse a document that expands to more than MAX_VALUES values (an alias "billion laughs",
    a self-referencing alias) before anything walks it recursively."""
    stack, n = [data], 0
    while stack:
        x = stack.pop()
        n += 1
        if n > MAX_VALUES:
            raise SceneError(f"{source}: more than {MAX_VALUES} values (nested YAML aliases?); "
                             "not a scene file")
        if isinstance(x, dict):
            stack.extend(x.keys())
            stack.extend(x.values())
        elif isinstance(x, (list, tuple)):
            stack.extend(x)


def scene_from_dict(data: Any, source: str = "<scene>") -> Scene:
    if not isinstance(data, dict):
        raise SceneError(f"{source}: a scene file must be a YAML mapping, got {type(data).__name__}")
    _check_size(data, source)
    if data.get("schema") != SCHEMA:
        raise SceneError(f"{source}: schema: must be {SCHEMA!r} (got {data.get('schema')!r})")
    try:
        data = resolve_camera(data)
    except SceneError as exc:
        raise SceneError(f"{source}: {exc}") from None
    # Validated as JSON, strictly: a number must be a number (not "450", not true), an integer an
    # integer; lists stand for tuples.  Values YAML has but JSON lacks (dates, ...) become strings,
    # so that they fail as the wrong type under their key.
    try:
        text = json.dumps(data, default=str, allow_nan=True)
    except (TypeError, ValueError, RecursionError) as exc:
        raise SceneError(f"{source}: not a scene: {exc}") from None
    try:
        return Scene.model_validate_json(text, strict=True)
    except ValidationError as err:
        raise SceneError(format_validation_error(err, source)) from None


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file; a bare name (``paper-sim``) means ``scenes/NAME.yaml``."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and (SCENES_DIR / f"{p}.yaml").exists():
        p = SCENES_DIR / f"{p}.yaml"
    return scene_from_dict(_read_yaml(p), str(path))


# ----------------------------------------------------------------------------------------- seeds
def rng(seed: int, *keys: Any) -> np.random.Generator:
    """A generator derived from the scene seed and the item's ids, e.g. ``rng(seed, 'noise', pose, frame)``.

    Hashing (not ``seed + i``) keeps streams for different purposes and items independent.
    """
    h = hashlib.blake2b(repr((int(seed),) + tuple(keys)).encode(), digest_size=16).digest()
    return np.random.Generator(np.random.PCG64(int.from_bytes(h, "little")))


def seed_int(seed: int, *keys: Any, bits: int = 31) -> int:
    """An integer seed (for Mitsuba's sampler) from the same hash as :func:`rng`."""
    h = hashlib.blake2b(repr((int(seed),) + tuple(keys)).encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") % (1 << bits)
