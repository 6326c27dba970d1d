"""Scene files (schema ``occbench/scene-v1``): strict validation, camera presets and families.

A scene file is parsed with a safe YAML loader only, validated by pydantic models that forbid
unknown keys, and frozen.  Errors are raised as :class:`~benchmark.core.exceptions.SceneError` with one line naming the file,
the key and the reason.

* :mod:`.schema`: the models, each checking its own keys;
* :mod:`.checks`: the checks across keys (the LEDs in the room, the camera below them, ...);
* :mod:`.layouts`: where each LED layout puts its LEDs;
* :mod:`.loader`: YAML, camera presets, key-dependent defaults, error messages;
* :mod:`.family`: scene families (values drawn from the seed).

The seeded random streams live in :mod:`benchmark.core.seeds`, the photometry in
:mod:`benchmark.core.photometry` and the exceptions in :mod:`benchmark.core.exceptions`.
"""
from __future__ import annotations

from benchmark.scene.family import RANDOM_KEYS, resolve_family
from benchmark.scene.layouts import DART_TRIES
from benchmark.scene.limits import (MAX_FLUX_LM, MAX_LEDS, MAX_PIXELS, MAX_POSES, MIN_CLEARANCE_M,
                                    MIN_LED_RADIUS_M, ROOM_SIDE_M)
from benchmark.scene.loader import (CAMERAS_DIR, MAX_FILE_BYTES, MAX_VALUES, SCENES_DIR, _read_yaml,
                                    camera_preset, format_validation_error, load_scene, resolve_camera,
                                    scene_from_dict)
from benchmark.scene.schema import (SCHEMA, Ambient, AmbientFixture, AmbientNone, AmbientWindow, Board,
                                    CameraSpec, Diffuser, DiskShape, Distortion, Furniture, GridLayout,
                                    GridPoses, HexLayout, Imu, Layout, Leds, LinearShape, ListLayout,
                                    Material, Materials, ModFrequency, ModNone, ModOok, Modulation,
                                    Orientation, Person, Poses, RandomLayout, RandomPoses, Range,
                                    RectangleShape, Render, RingShape, Room, Scene, SensorSpec, Shape, Shelf,
                                    Strict, Table, Texture, TiltDistribution)

__all__ = [
    "RANDOM_KEYS",
    "resolve_family", "DART_TRIES", "MAX_FLUX_LM", "MAX_LEDS", "MAX_PIXELS", "MAX_POSES",
    "MIN_CLEARANCE_M", "MIN_LED_RADIUS_M", "ROOM_SIDE_M", "CAMERAS_DIR", "MAX_FILE_BYTES",
    "MAX_VALUES", "SCENES_DIR", "_read_yaml", "camera_preset", "format_validation_error",
    "load_scene", "resolve_camera", "scene_from_dict", "SCHEMA", "Ambient", "AmbientFixture",
    "AmbientNone", "AmbientWindow", "Board", "CameraSpec", "DiskShape", "Distortion", "Furniture",
    "GridLayout", "GridPoses", "HexLayout", "Imu", "Layout", "Leds", "ListLayout", "Material",
    "Materials", "ModFrequency", "ModNone", "ModOok", "Modulation", "Orientation", "Person",
    "Poses", "RandomLayout", "RandomPoses", "Range", "Render", "Room", "Scene", "SensorSpec",
    "Shelf", "Strict", "Table", "Texture", "TiltDistribution", "RectangleShape", "LinearShape",
    "RingShape", "Shape", "Diffuser",
]
