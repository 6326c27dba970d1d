"""The scene schema (``occbench/scene-v1``): pydantic models that forbid unknown keys, frozen.

Everything downstream receives the resolved :class:`Scene`; nothing re-reads YAML.  Each model
checks its own keys; :mod:`benchmark.scene.checks` holds the checks across them, and
:mod:`benchmark.scene.loader` reads a file into a :class:`Scene`.
"""
from __future__ import annotations

import math
from typing import Annotated, ClassVar, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_serializer, model_validator

from benchmark.scene.checks import check_scene
from benchmark.scene.layouts import positions_xy
from benchmark.scene.limits import MAX_FLUX_LM, MAX_LEDS, MAX_PIXELS, MAX_POSES, MIN_LED_RADIUS_M, ROOM_SIDE_M
from benchmark.scene.optics import Optics

SCHEMA = "occbench/scene-v1"


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class Extensible(Strict):
    """A model with optional extensions (the keys in ``_omit``) that are left out of its dump while
    unset, so that a scene without them dumps, and hashes in a dataset's manifest, exactly as it
    did before they existed."""

    _omit: ClassVar[tuple[str, ...]] = ()

    @model_serializer(mode="wrap")
    def _drop_unset(self, handler):
        out = handler(self)
        for key in self._omit:
            if getattr(self, key) is None:
                out.pop(key, None)
        return out


PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
RoomSide = Annotated[float, Field(ge=ROOM_SIDE_M[0], le=ROOM_SIDE_M[1], allow_inf_nan=False)]
Flux = Annotated[float, Field(gt=0, le=MAX_FLUX_LM, allow_inf_nan=False)]
Radius = Annotated[float, Field(ge=MIN_LED_RADIUS_M, le=10.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Float = Annotated[float, Field(allow_inf_nan=False)]
Unit = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


# ----------------------------------------------------------------------------------------- room
class Texture(Strict):
    """A procedural, grey-scale texture (generated from the scene seed; no image files): it
    modulates the surface's reflectance around its mean by about +-``contrast``.

    * ``wood``: planks ``scale_m`` wide (default 0.15 m), in staggered rows, each its own shade,
      with grain along them (a floor);
    * ``tiles``: square tiles ``scale_m`` wide (default 0.6 m) with darker joints, speckled
      (a suspended ceiling);
    * ``paint``: smooth blotches about ``scale_m`` across (default 0.5 m) (a painted wall).

    Grey, because the renderer packs three LEDs into one RGB render: the room must be
    spectrally flat."""

    type: Literal["wood", "tiles", "paint"]
    contrast: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.25
    scale_m: Annotated[float, Field(ge=0.01, le=10, allow_inf_nan=False)] | None = None


Rgb = tuple[Unit, Unit, Unit]
Roughness = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


def is_grey(reflectance) -> bool:
    """Whether a reflectance (a number or an RGB triple) is spectrally flat."""
    return not isinstance(reflectance, tuple) or reflectance[0] == reflectance[1] == reflectance[2]


class Gloss(Extensible):
    """The surface finish keys a :class:`Material` and the furniture share: ``roughness`` (None:
    matt, Lambertian, as always) makes the surface Mitsuba's ``roughplastic``, a diffuse base of
    ``reflectance`` under a clear dielectric coat (index 1.49) with a GGX microfacet roughness
    ``alpha = roughness`` (0: a perfectly smooth coat, Mitsuba's ``plastic``, that mirrors the
    room; 0.05 a polished table, 0.3 a satin paint); ``specular`` scales the coat's reflection (1: a clear coat, about 4 % at normal
    incidence).  Under the coat the base reflects a little less than a matt surface of the same
    ``reflectance`` (the coat's Fresnel losses)."""

    _omit: ClassVar[tuple[str, ...]] = ("roughness", "specular")

    roughness: Roughness | None = None
    specular: Unit | None = None

    @model_validator(mode="after")
    def _gloss(self):
        if self.specular is not None and self.roughness is None:
            raise ValueError("specular: only for a glossy surface (set roughness)")
        return self

    @property
    def glossy(self) -> bool:
        return self.roughness is not None


class Material(Gloss):
    """A room surface: ``reflectance`` (a number: grey; or [r, g, b] in linear RGB), an optional
    procedural ``texture``, and a finish (:class:`Gloss`)."""

    reflectance: Unit | Rgb
    texture: Texture | None = None


class Materials(Strict):
    floor: Material = Material(reflectance=0.3)
    walls: Material = Material(reflectance=0.7)
    ceiling: Material = Material(reflectance=0.8)


class AmbientNone(Strict):
    type: Literal["none"]


class AmbientFixture(Extensible):
    """A lamp that broadcasts no id (a distractor: bright, but no id): a disk on the ceiling,
    facing down; or, with ``height_m``, a lamp below it (a desk lamp's head, a floor uplighter)
    facing ``down`` (the default) or ``up``.  A lamp below the ceiling must be below every
    camera (the ground truth does not model it hiding an LED: :func:`benchmark.scene.checks.check_fixture`).

    Steady, or mains-powered: ``flicker_hz`` (the light's frequency: twice the mains', 100 Hz on
    50 Hz mains, 120 Hz on 60 Hz) with a ``flicker_depth`` d in [0, 1]: its light is
    ``Φ · (1 + d · cos(2π f t + φ))`` (a sinusoid about its rated flux; d is the IEEE 1789
    percent flicker (max − min) / (max + min); 1: the light goes dark at each trough), the phase
    φ drawn from the scene seed (:func:`benchmark.world.occ.lamp_waveforms`)."""

    _omit: ClassVar[tuple[str, ...]] = ("flicker_hz", "flicker_depth", "height_m", "facing")

    type: Literal["fixture"]
    center_m: tuple[Float, Float]
    radius_m: Radius = 0.1
    luminous_flux_lm: Flux = 1000.0
    height_m: PosFloat | None = None          # None: on the ceiling
    facing: Literal["down", "up"] | None = None   # None: down
    flicker_hz: Annotated[float, Field(gt=0, le=10_000, allow_inf_nan=False)] | None = None
    flicker_depth: Unit | None = None

    @model_validator(mode="after")
    def _flicker(self) -> "AmbientFixture":
        if (self.flicker_hz is None) != (self.flicker_depth is None):
            raise ValueError("flicker_hz and flicker_depth: give both (a flickering lamp) or neither")
        return self

    @model_validator(mode="after")
    def _facing(self) -> "AmbientFixture":
        if self.facing == "up" and self.height_m is None:
            raise ValueError("facing: up needs height_m (a lamp on the ceiling faces down)")
        return self

    @property
    def normal(self) -> tuple[float, float, float]:
        """The side the lamp lights (its disk emits on one side only)."""
        return (0.0, 0.0, 1.0) if self.facing == "up" else (0.0, 0.0, -1.0)

    @property
    def flickers(self) -> bool:
        return self.flicker_hz is not None and self.flicker_depth > 0


class AmbientWindow(Strict):
    """An unmodulated window (a distractor: a large bright rectangle, no id): a Lambertian
    rectangle of ``radiance_w_m2_sr`` set into ``wall`` (``x0``: the wall at x = 0, ``x1`` at
    x = W, ``y0``/``y1`` likewise), facing into the room; ``center_m`` = (along the wall, height
    above the floor), ``size_m`` = (width, height)."""

    type: Literal["window"]
    wall: Literal["x0", "x1", "y0", "y1"]
    center_m: tuple[Float, Float]
    size_m: tuple[PosFloat, PosFloat]
    radiance_w_m2_sr: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)] = 10.0


Ambient = Annotated[Union[AmbientNone, AmbientFixture, AmbientWindow], Field(discriminator="type")]


class Table(Gloss):
    """A table: a top ``size_m`` (width along x before ``yaw_deg``, depth) at ``height_m``, on four legs."""

    type: Literal["table"]
    center_m: tuple[Float, Float]
    size_m: tuple[PosFloat, PosFloat] = (1.2, 0.7)
    height_m: Annotated[float, Field(ge=0.1, le=5, allow_inf_nan=False)] = 0.75
    yaw_deg: Float = 0.0
    reflectance: Unit | Rgb = 0.4


class Shelf(Gloss):
    """A closed shelf (a solid box) ``size_m`` (width, depth), ``height_m`` tall."""

    type: Literal["shelf"]
    center_m: tuple[Float, Float]
    size_m: tuple[PosFloat, PosFloat] = (0.9, 0.4)
    height_m: Annotated[float, Field(ge=0.1, le=5, allow_inf_nan=False)] = 1.8
    yaw_deg: Float = 0.0
    reflectance: Unit | Rgb = 0.5


class Person(Gloss):
    """A standing person: a cylinder (body) ``radius_m`` wide and a sphere (head), ``height_m`` tall."""

    type: Literal["person"]
    center_m: tuple[Float, Float]
    height_m: Annotated[float, Field(ge=0.5, le=2.5, allow_inf_nan=False)] = 1.75
    radius_m: Annotated[float, Field(ge=0.05, le=0.6, allow_inf_nan=False)] = 0.2
    reflectance: Unit | Rgb = 0.35


class Board(Gloss):
    """A board flat on a wall (a whiteboard, a glass-fronted notice board): a slab ``size_m``
    (width along the wall, height) and ``thickness_m`` deep, its back on ``wall`` (``x0``: the
    wall at x = 0, ``x1`` at x = W, ``y0``/``y1`` likewise), ``center_m`` = (along the wall,
    height of its centre above the floor), as a window's.  Glossy (a ``roughness``), its face is
    a mirror-like plane in view of a phone that looks up (:mod:`benchmark.world.mirrors`)."""

    type: Literal["board"]
    wall: Literal["x0", "x1", "y0", "y1"]
    center_m: tuple[Float, Float]
    size_m: tuple[PosFloat, PosFloat] = (1.8, 1.2)
    thickness_m: Annotated[float, Field(ge=0.005, le=0.2, allow_inf_nan=False)] = 0.02
    reflectance: Unit | Rgb = 0.8

    @property
    def height_m(self) -> float:
        """Its top edge's height (what :func:`~benchmark.scene.checks.check_furniture` keeps
        below the LEDs)."""
        return self.center_m[1] + self.size_m[1] / 2


Furniture = Annotated[Union[Table, Shelf, Person, Board], Field(discriminator="type")]


MAX_AMBIENT = 8


class Room(Strict):
    size_m: tuple[RoomSide, RoomSide, RoomSide]
    materials: Materials = Materials()
    # one light that broadcasts no id, or a list of them (a window and a lamp)
    ambient: Ambient | list[Ambient] = AmbientNone(type="none")
    furniture: list[Furniture] = Field(default_factory=list, max_length=64)  # occluders

    @field_validator("ambient")
    @classmethod
    def _few(cls, v):
        if isinstance(v, list) and len(v) > MAX_AMBIENT:
            raise ValueError(f"at most {MAX_AMBIENT} lights (got {len(v)})")
        return v

    @property
    def ambients(self) -> list[tuple[str, AmbientFixture | AmbientWindow]]:
        """(key, light) of each ``ambient`` light that is not ``none``, in order; the key names it
        in messages (``room.ambient``, or ``room.ambient.1`` in a list)."""
        amb = self.ambient
        items = [("room.ambient", amb)] if not isinstance(amb, list) else [
            (f"room.ambient.{k}", a) for k, a in enumerate(amb)]
        return [(k, a) for k, a in items if a.type != "none"]


# ----------------------------------------------------------------------------------------- LEDs
class GridLayout(Strict):
    """rows x cols LEDs, ``pitch_m`` (x, y) apart, centred on ``center_m`` (default: the room's
    centre).  LED ids run along x, then y."""

    type: Literal["grid"]
    rows: Annotated[int, Field(ge=1)]
    cols: Annotated[int, Field(ge=1)]
    pitch_m: tuple[PosFloat, PosFloat]
    center_m: tuple[Float, Float] | None = None


class HexLayout(Strict):
    """A triangular (hexagonal) lattice: rows of ``cols`` LEDs ``pitch_m`` apart, the rows
    ``pitch_m * sqrt(3) / 2`` apart and every other row shifted by half a pitch, so that each LED
    has six neighbours at ``pitch_m``; the lattice's bounding box is centred on ``center_m``
    (default: the room's centre)."""

    type: Literal["hex"]
    rows: Annotated[int, Field(ge=1)]
    cols: Annotated[int, Field(ge=1)]
    pitch_m: PosFloat
    center_m: tuple[Float, Float] | None = None


class RandomLayout(Strict):
    """``count`` LEDs uniformly at random, at least ``min_spacing_m`` apart (dart throwing, drawn
    from the scene seed: the same seed, the same layout), inside ``area_m`` ([[x0, y0], [x1, y1]];
    default: the room less ``margin_m`` from each wall)."""

    type: Literal["random"]
    count: Annotated[int, Field(ge=1)]
    min_spacing_m: PosFloat
    margin_m: NonNegFloat = 0.25
    area_m: tuple[tuple[Float, Float], tuple[Float, Float]] | None = None


class ListLayout(Strict):
    type: Literal["list"]
    positions_m: list[tuple[Float, Float]] = Field(min_length=1)


Layout = Annotated[Union[GridLayout, HexLayout, RandomLayout, ListLayout], Field(discriminator="type")]


class DiskShape(Strict):
    """A round downlight: a flat disk.  The ground truth of every shape is the fixture's centre."""

    type: Literal["disk"]
    radius_m: Radius

    @property
    def area_m2(self) -> float:
        return math.pi * self.radius_m ** 2


class RectangleShape(Strict):
    """A flat LED panel ``size_m`` = (w, l): w along the fixture's x axis (world x turned by
    ``leds.yaw_deg``), l across it; a square when equal.  ``radius_m`` is its circumradius (the
    disk that holds it: spacing checks, render windows, ``leds.csv``)."""

    type: Literal["rectangle"]
    size_m: tuple[Annotated[float, Field(ge=2 * MIN_LED_RADIUS_M, le=20, allow_inf_nan=False)],
                  Annotated[float, Field(ge=2 * MIN_LED_RADIUS_M, le=20, allow_inf_nan=False)]]

    @property
    def half_m(self) -> tuple[float, float]:
        return self.size_m[0] / 2, self.size_m[1] / 2

    @property
    def radius_m(self) -> float:
        return math.hypot(*self.half_m)

    @property
    def area_m2(self) -> float:
        return self.size_m[0] * self.size_m[1]


class LinearShape(Strict):
    """A linear fixture: a long thin rectangle, ``length_m`` along the fixture's x axis and
    ``width_m`` (at most a quarter of the length) across it."""

    type: Literal["linear"]
    length_m: Annotated[float, Field(ge=2 * MIN_LED_RADIUS_M, le=20, allow_inf_nan=False)]
    width_m: Annotated[float, Field(ge=2 * MIN_LED_RADIUS_M, le=5, allow_inf_nan=False)]

    @model_validator(mode="after")
    def _thin(self) -> "LinearShape":
        if self.width_m > self.length_m / 4:
            raise ValueError(f"width_m: {self.width_m:g} m is more than a quarter of length_m "
                             f"({self.length_m:g} m); use a rectangle")
        return self

    @property
    def half_m(self) -> tuple[float, float]:
        return self.length_m / 2, self.width_m / 2

    @property
    def radius_m(self) -> float:
        return math.hypot(*self.half_m)

    @property
    def area_m2(self) -> float:
        return self.length_m * self.width_m


class RingShape(Strict):
    """A ring (annulus) between ``inner_radius_m`` and ``outer_radius_m``; its centre, the
    ground truth, is the centre of the hole.  ``radius_m`` is the outer radius."""

    type: Literal["ring"]
    inner_radius_m: Radius
    outer_radius_m: Radius

    @model_validator(mode="after")
    def _order(self) -> "RingShape":
        if not self.inner_radius_m < self.outer_radius_m:
            raise ValueError(f"inner_radius_m: {self.inner_radius_m:g} m is not less than "
                             f"outer_radius_m ({self.outer_radius_m:g} m)")
        return self

    @property
    def radius_m(self) -> float:
        return self.outer_radius_m

    @property
    def area_m2(self) -> float:
        return math.pi * (self.outer_radius_m ** 2 - self.inner_radius_m ** 2)


Shape = Annotated[Union[DiskShape, RectangleShape, LinearShape, RingShape],
                  Field(discriminator="type")]


class Diffuser(Strict):
    """A fixture's angular profile (its diffuser): ``lambertian`` (radiance the same towards every
    direction, intensity ∝ cos θ), or a ``table`` of the luminous intensity against the angle θ
    from the fixture's normal, relative to any scale: ``angles_deg`` from 0 to 90, increasing,
    and ``relative_intensity`` at each, linear in θ between them and 0 at 90° (a flat emitter's
    radiance, intensity / (A cos θ), stays finite).  ``leds.luminous_flux_lm`` is the fixture's
    whole output either way, so the table gives only its shape."""

    type: Literal["lambertian", "table"]
    angles_deg: list[Annotated[float, Field(ge=0, le=90, allow_inf_nan=False)]] | None = None
    relative_intensity: list[NonNegFloat] | None = None

    @model_validator(mode="after")
    def _table(self) -> "Diffuser":
        a, t = self.angles_deg, self.relative_intensity
        if self.type == "lambertian":
            if a is not None or t is not None:
                raise ValueError("angles_deg, relative_intensity: only for type table")
            return self
        if a is None or t is None:
            raise ValueError("a table needs angles_deg and relative_intensity")
        if len(a) != len(t) or len(a) < 2:
            raise ValueError(f"angles_deg and relative_intensity need the same number (>= 2) of "
                             f"values (got {len(a)} and {len(t)})")
        if a[0] != 0 or a[-1] != 90 or any(y <= x for x, y in zip(a, a[1:])):
            raise ValueError("angles_deg: must increase from 0 to 90")
        if t[-1] != 0:
            raise ValueError("relative_intensity: must be 0 at 90 degrees (a flat fixture)")
        if max(t) <= 0:
            raise ValueError("relative_intensity: all zero")
        return self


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

class Leds(Extensible):
    """The modulated fixtures.  ``yaw_deg``: each fixture turned about its normal (one angle for
    all, or a list with one per LED; a shape's x axis is world x turned by it); off unless named,
    so a scene without it dumps as before.  A tilted fixture (``errors.led_tilt``) is turned by
    its yaw first, then tilted.  ``diffuser``: the fixtures' angular profile (Lambertian unless
    named, :class:`Diffuser`)."""

    _omit: ClassVar[tuple[str, ...]] = ("yaw_deg", "diffuser")

    layout: Layout
    height_m: PosFloat
    shape: Shape
    luminous_flux_lm: Flux
    activation_order: list[Annotated[int, Field(ge=0)]] | None = None
    counts: list[Annotated[int, Field(ge=1)]] | None = Field(default=None, min_length=1)
    modulation: Modulation = ModNone(type="none")
    yaw_deg: Float | list[Float] | None = None
    diffuser: Diffuser | None = None       # None: Lambertian, as before the key existed

    def yaws_rad(self) -> np.ndarray | None:
        """(n,) each fixture's yaw in radians, or None when ``yaw_deg`` is not named."""
        if self.yaw_deg is None:
            return None
        y = self.yaw_deg if isinstance(self.yaw_deg, list) else [self.yaw_deg] * self.n
        return np.radians(np.asarray(y, dtype=float))

    def positions_xy(self, room_xy: tuple[float, float] | None = None, seed: int = 0) -> np.ndarray:
        """(n, 2) LED centres.  ``room_xy`` (width, depth) places the layouts that default to the
        room (a missing ``center_m``, a random layout's area); ``seed`` draws a random layout.
        :meth:`Scene.led_positions` passes both."""
        return positions_xy(self.layout, room_xy, seed)

    @property
    def n(self) -> int:
        lay = self.layout
        if isinstance(lay, ListLayout):
            return len(lay.positions_m)
        if isinstance(lay, RandomLayout):
            return lay.count
        return lay.rows * lay.cols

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
        if isinstance(self.yaw_deg, list) and len(self.yaw_deg) != n:
            raise ValueError(f"yaw_deg has {len(self.yaw_deg)} values for {n} LEDs")
        if isinstance(self.modulation, ModOok) and n > 2 ** self.modulation.id_bits:
            raise ValueError(f"modulation.id_bits: {n} LEDs need more than {self.modulation.id_bits} bits")
        lay = self.layout
        if isinstance(lay, RandomLayout) and lay.min_spacing_m < 2 * self.shape.radius_m:
            raise ValueError(f"layout.min_spacing_m: {lay.min_spacing_m:g} m is less than one LED "
                             f"diameter ({2 * self.shape.radius_m:g} m)")
        if isinstance(lay, RandomLayout) and lay.area_m is not None:
            (x0, y0), (x1, y1) = lay.area_m
            if not (x0 < x1 and y0 < y1):
                raise ValueError("layout.area_m: must be [[x0, y0], [x1, y1]] with x0 < x1, y0 < y1")
        # (overlaps and the room are checked by the Scene, which knows where the layout lies)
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


class CameraSpec(Extensible):
    name: str
    resolution_px: tuple[Annotated[int, Field(ge=8)], Annotated[int, Field(ge=8)]]
    pixel_size_mm: tuple[PosFloat, PosFloat]
    focal_length_mm: PosFloat
    principal_point_px: tuple[Float, Float] | None = None
    distortion: Distortion = Distortion()
    sensor: SensorSpec = SensorSpec()
    optics: Optics | None = None            # the lens's PSF (benchmark.render.optics); none by default

    _omit: ClassVar[tuple[str, ...]] = ("optics",)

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


Tilt = Annotated[float, Field(ge=0, lt=90, allow_inf_nan=False)]


class TiltDistribution(Strict):
    """How a random pose's tilt (the optical axis' angle from straight up) is drawn:

    * ``uniform``: uniform in angle over ``range_deg``;
    * ``cap``: the axis uniform over the spherical zone ``range_deg`` (density ∝ sin tilt: few
      phones are held exactly flat);
    * ``normal``: |N(0, ``sigma_deg``)| truncated at ``max_deg`` (a hand-held phone, mostly level).
    """

    distribution: Literal["uniform", "cap", "normal"]
    range_deg: tuple[Tilt, Tilt] = (0.0, 0.0)
    sigma_deg: Annotated[float, Field(gt=0, le=90, allow_inf_nan=False)] | None = None
    max_deg: Tilt = 60.0

    @model_validator(mode="after")
    def _check(self) -> "TiltDistribution":
        if self.distribution == "normal" and self.sigma_deg is None:
            raise ValueError("sigma_deg: required for distribution normal")
        if self.distribution != "normal" and self.sigma_deg is not None:
            raise ValueError(f"sigma_deg: only for distribution normal, not {self.distribution}")
        lo, hi = self.range_deg
        if lo > hi:
            raise ValueError(f"range_deg: [{lo:g}, {hi:g}] is not a range (low above high)")
        return self

    def sample(self, u: float) -> float:
        """The tilt (radians) for a uniform draw ``u`` in [0, 1) (inverse CDF: one draw each)."""
        if self.distribution == "normal":
            from scipy.special import erf, erfinv
            s, m = math.radians(self.sigma_deg), math.radians(self.max_deg)
            return float(s * math.sqrt(2) * erfinv(u * erf(m / (s * math.sqrt(2)))))
        lo, hi = (math.radians(v) for v in self.range_deg)
        if self.distribution == "cap":
            return float(math.acos(math.cos(lo) + u * (math.cos(hi) - math.cos(lo))))
        return lo + u * (hi - lo)

    @property
    def max_tilt_deg(self) -> float:
        return self.max_deg if self.distribution == "normal" else self.range_deg[1]


class RandomPoses(Strict):
    """``count`` poses drawn independently (each from the scene seed and its own id, so the first
    N are the same whatever ``count`` is): the camera centre uniform in the box ``x_m`` x ``y_m``
    x ``z_m`` (x, y default to the room less ``margin_m`` from each wall), yaw uniform in
    ``yaw_deg``, the tilt from ``tilt_deg`` (a [low, high] pair: uniform; or a
    :class:`TiltDistribution`) towards an azimuth uniform in ``tilt_azimuth_deg``."""

    type: Literal["random"]
    count: Annotated[int, Field(ge=1, le=MAX_POSES)]
    x_m: tuple[Float, Float] | None = None
    y_m: tuple[Float, Float] | None = None
    margin_m: NonNegFloat = 0.25
    z_m: tuple[Float, Float] = (0.0, 0.0)
    tilt_deg: tuple[Tilt, Tilt] | TiltDistribution = (0.0, 0.0)
    tilt_azimuth_deg: tuple[Float, Float] = (-180.0, 180.0)
    yaw_deg: tuple[Float, Float] = (-180.0, 180.0)

    @model_validator(mode="after")
    def _ranges(self) -> "RandomPoses":
        for key in ("x_m", "y_m", "z_m", "tilt_deg", "yaw_deg", "tilt_azimuth_deg"):
            v = getattr(self, key)
            if isinstance(v, tuple) and v[0] > v[1]:
                raise ValueError(f"{key}: [{v[0]:g}, {v[1]:g}] is not a range (low above high)")
        for key in ("yaw_deg", "tilt_azimuth_deg"):
            lo, hi = getattr(self, key)
            if hi - lo > 360:
                raise ValueError(f"{key}: [{lo:g}, {hi:g}] spans more than 360 degrees")
        return self

    def box(self, room_xy: tuple[float, float]) -> tuple[tuple[float, float], ...]:
        """The (x, y, z) ranges of the camera centre in a room of ``room_xy`` (width, depth)."""
        m = self.margin_m
        x = self.x_m if self.x_m is not None else (m, room_xy[0] - m)
        y = self.y_m if self.y_m is not None else (m, room_xy[1] - m)
        return x, y, self.z_m

    @property
    def tilt(self) -> TiltDistribution:
        t = self.tilt_deg
        return t if isinstance(t, TiltDistribution) else TiltDistribution(distribution="uniform", range_deg=t)


Poses = Annotated[Union[GridPoses, RandomPoses], Field(discriminator="type")]


class MagneticDisturbance(Strict):
    """Indoor magnetometer disturbance (steel, wiring): a heading error that varies smoothly over
    the room, a random field drawn from the scene seed with standard deviation ``sigma_deg`` and
    covariance ``sigma² exp(-d² / (2 correlation_m²))`` between points ``d`` apart on the floor."""

    sigma_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)]
    correlation_m: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] = 1.0


class Imu(Extensible):
    """A phone's gravity and compass readings, as sensor-aided solvers get them.

    * ``tilt_sigma_deg``, ``yaw_sigma_deg``: per-frame noise (white): each of gravity's two tilt
      components, and the heading, N(0, sigma);
    * ``gravity_bias_sigma_deg``: the accelerometer's constant bias (one per phone), each of its three
      components tan(N(0, sigma)) in units of g, so that a phone lying flat reads gravity tilted by
      about that much about each horizontal axis (off unless named);
    * ``yaw_bias_sigma_deg``: the compass's constant heading bias (one per phone), N(0, sigma) (off
      unless named);
    * ``magnetic_disturbance``: a heading error that depends on where the phone is
      (:class:`MagneticDisturbance`; off unless named).
    """

    _omit: ClassVar[tuple[str, ...]] = ("gravity_bias_sigma_deg", "yaw_bias_sigma_deg",
                                        "magnetic_disturbance")

    tilt_sigma_deg: NonNegFloat = 0.5
    yaw_sigma_deg: NonNegFloat = 3.0
    gravity_bias_sigma_deg: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] | None = None
    yaw_bias_sigma_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] | None = None
    magnetic_disturbance: MagneticDisturbance | None = None


# --------------------------------------------------------------------------- the real world's errors
class CalibrationErrors(Strict):
    """The camera a solver is told is a calibration of the true one (drawn once per phone):
    ``fx`` and ``fy`` both scaled by one factor 1 + N(0, ``focal_rel_sigma``) (a calibration
    gets the aspect ratio right, the focal length less so), the principal point moved by
    N(0, ``principal_point_sigma_px``) along each axis (in the pixels of ``camera.resolution_px``),
    and each of k1 k2 p1 p2 k3 moved by N(0, its ``distortion_sigma``)."""

    focal_rel_sigma: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = 0.0
    principal_point_sigma_px: NonNegFloat = 0.0
    distortion_sigma: tuple[NonNegFloat, NonNegFloat, NonNegFloat, NonNegFloat, NonNegFloat] = (
        0.0, 0.0, 0.0, 0.0, 0.0)

    @field_validator("distortion_sigma", mode="before")
    @classmethod
    def _five(cls, v):
        if isinstance(v, (list, tuple)):
            if len(v) != 5:
                raise ValueError(f"needs 5 values, one per coefficient k1 k2 p1 p2 k3 (got {len(v)})")
            return tuple(v)          # (the strict JSON validation takes a tuple from here on)
        return v


class SurveyErrors(Strict):
    """The LED map a solver is told is a survey: each LED's surveyed position is the true one plus
    N(0, ``sigma_xy_m``) along x and along y and N(0, ``sigma_z_m``) along z."""

    sigma_xy_m: NonNegFloat = 0.0
    sigma_z_m: NonNegFloat = 0.0


class TiltErrors(Strict):
    """Fixtures are not quite level: each LED's emitting disk is turned by a rotation about a
    horizontal axis whose two components are N(0, ``sigma_deg``) (the tilt angle is Rayleigh, its
    RMS sqrt(2) sigma).  It changes the disk's image and its radiance towards the camera."""

    sigma_deg: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)]


class PlacementErrors(Strict):
    """An experiment's ground truth errs: the marked floor point recorded for a pose is where the
    phone really was (the rendered pose) plus N(0, ``sigma_xy_m``) along x and along y and
    N(0, ``sigma_z_m``) along z, drawn once per pose (its frames share it)."""

    sigma_xy_m: NonNegFloat = 0.0
    sigma_z_m: NonNegFloat = 0.0


class MotionErrors(Strict):
    """A handheld phone moves during the exposure and the rolling-shutter readout: at
    ``speed_m_s`` and turning at ``angular_rate_deg_s``."""

    speed_m_s: Annotated[float, Field(ge=0, le=100, allow_inf_nan=False)] = 0.0
    angular_rate_deg_s: Annotated[float, Field(ge=0, le=36000, allow_inf_nan=False)] = 0.0


class Errors(Extensible):
    """The real world's errors, each source off unless named (a scene without ``errors:`` is the
    clean scene it always was; the dump holds only the sources named).  Every draw comes from the
    scene seed, the source and the item's ids (:mod:`benchmark.world.errors`)."""

    _omit: ClassVar[tuple[str, ...]] = ("calibration", "led_survey", "led_tilt", "placement", "motion")

    calibration: CalibrationErrors | None = None
    led_survey: SurveyErrors | None = None
    led_tilt: TiltErrors | None = None
    placement: PlacementErrors | None = None
    motion: MotionErrors | None = None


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


class Evaluation(Strict):
    """How the scene is scored when no one says otherwise: ``mode`` (LED ids from the ground truth,
    ``oracle``, or read from the light, ``decoded``) and the error above which a frame counts as
    failed, ``fail_threshold_m``.  A command's ``--mode`` overrides the scene's."""

    mode: Literal["oracle", "decoded"] = "oracle"
    fail_threshold_m: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] = 0.25


class Scene(Extensible):
    _omit: ClassVar[tuple[str, ...]] = ("errors", "evaluation")

    schema_: Literal["occbench/scene-v1"] = Field(alias="schema")
    name: Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9._-]+$")]
    seed: Annotated[int, Field(ge=0, lt=2 ** 63)]
    room: Room
    leds: Leds
    camera: CameraSpec
    poses: Poses
    imu: Imu = Imu()
    render: Render = Render()
    errors: Errors | None = None
    evaluation: Evaluation | None = None

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @model_validator(mode="after")
    def _cross_checks(self) -> "Scene":
        check_scene(self)
        return self

    # Convenience views ---------------------------------------------------------------------
    def led_positions(self) -> np.ndarray:
        xy = self.leds.positions_xy(self.room.size_m[:2], self.seed)
        return np.column_stack([xy, np.full(len(xy), self.leds.height_m)])

    def to_dict(self) -> dict:
        return self.model_dump(mode="json", by_alias=True)
