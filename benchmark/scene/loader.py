"""Reading scene files: strict YAML (YAML 1.2 floats, no duplicate keys, bounded size), camera
presets, defaults that depend on other keys, and one-line validation errors naming the key."""
from __future__ import annotations

import functools
import json
import re
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from benchmark.core.exceptions import SceneError
from benchmark.scene.family import is_number, resolve_family
from benchmark.scene.layouts import raw_count
from benchmark.scene.schema import SCHEMA, Scene, Strict

SCENES_DIR = Path(__file__).resolve().parent.parent.parent / "scenes"
CAMERAS_DIR = SCENES_DIR / "cameras"

_TAGS = {"grid", "hex", "list", "none", "fixture", "window", "disk", "frequency", "ook", "random",
         "table", "shelf", "person",
         "function-after", "function-before", "tuple", "list[...]"}
# a union member that is not the input's kind at all (a list given, a mapping expected, ...)
_BRANCH_MISMATCH = {"list_type", "tuple_type", "dict_type", "model_type", "model_attributes_type"}


@functools.lru_cache(maxsize=1)
def _model_names() -> frozenset:
    out, stack = set(), [Strict]
    while stack:
        for c in stack.pop().__subclasses__():
            out.add(c.__name__)
            stack.append(c)
    return frozenset(out)


def _clean_loc(loc) -> list[str]:
    """The user's key path of an error location: without union tags and model names."""
    names = _model_names()
    return [str(p) for p in loc if not (isinstance(p, str) and (p in _TAGS or "[" in p or p in names))]


def format_validation_error(err: ValidationError, source: str) -> str:
    errs = err.errors()
    e = errs[0]
    if e["type"] in _BRANCH_MISMATCH:   # a union: the member that fits the input's kind says why
        key0 = _clean_loc(e["loc"])
        e = next((o for o in errs[1:] if o["type"] not in _BRANCH_MISMATCH
                  and _clean_loc(o["loc"])[:len(key0)] == key0), e)
    loc = _clean_loc(e["loc"])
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


def _fill_defaults(data: dict, source: str) -> dict:
    """Defaults that depend on other keys (filled in the document, before validation):

    * ``leds.height_m`` left out: the LEDs are on the ceiling (at whatever height it was drawn);
    * ``leds.modulation: {type: frequency, start_hz: F0, step_hz: dF}``: F0 + i dF for each of
      the layout's LEDs (a layout whose size is drawn cannot list them by hand).
    Anything malformed is left for the validation to name."""
    leds = data.get("leds")
    if not isinstance(leds, dict):
        return data
    leds = dict(leds)
    room = data.get("room")
    size = room.get("size_m") if isinstance(room, dict) else None
    if "height_m" not in leds and isinstance(size, list) and len(size) == 3 and is_number(size[2]):
        leds["height_m"] = size[2]
    mod = leds.get("modulation")
    if isinstance(mod, dict) and mod.get("type") == "frequency" and {"start_hz", "step_hz"} & set(mod):
        if "frequencies_hz" in mod:
            raise SceneError(f"{source}: leds.modulation: give frequencies_hz or start_hz/step_hz, not both")
        mod = dict(mod)
        start, step = mod.pop("start_hz", 2000.0), mod.pop("step_hz", 500.0)
        n = raw_count(leds.get("layout"))
        if not (is_number(start) and is_number(step) and start > 0 and step > 0):
            raise SceneError(f"{source}: leds.modulation: start_hz and step_hz must be numbers > 0")
        if n is not None:
            mod["frequencies_hz"] = [float(start) + i * float(step) for i in range(n)]
        leds["modulation"] = mod
    return {**data, "leds": leds}


def scene_from_dict(data: Any, source: str = "<scene>", seed: int | None = None) -> Scene:
    """Validate a scene (or a scene family, resolved with its seed; ``seed`` overrides the file's:
    another member of the family)."""
    if not isinstance(data, dict):
        raise SceneError(f"{source}: a scene file must be a YAML mapping, got {type(data).__name__}")
    _check_size(data, source)
    if seed is not None:
        data = {**data, "seed": seed}
    s = data.get("seed")
    if isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2 ** 63:
        data = resolve_family(data, s, source)
    data = _fill_defaults(data, source)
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


def load_scene(path: str | Path, seed: int | None = None) -> Scene:
    """Read and validate a scene file; a bare name (``paper-sim``) means ``scenes/NAME.yaml``;
    ``seed`` overrides the file's (for a family: another room)."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and (SCENES_DIR / f"{p}.yaml").exists():
        p = SCENES_DIR / f"{p}.yaml"
    return scene_from_dict(_read_yaml(p), str(path), seed=seed)


