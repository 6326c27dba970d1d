"""The Mitsuba scene of a :class:`benchmark.scene.Scene`.

The room is a closed box of six inward-facing rectangles (floor, four walls, ceiling) with the
materials of ``room.materials`` (matt or glossy, grey or RGB: :func:`benchmark.render.textures.bsdf`).
Each LED is a downward-facing fixture at ``leds.height_m`` (``leds.shape``: a Mitsuba disk, a
rectangle for a panel or a linear fixture, a mesh for a ring), turned by ``leds.yaw_deg`` and
tilted by ``errors.led_tilt``, with the ceiling's (matt) reflectance and an area emitter; an
ambient fixture (``room.ambient``, one light or a list) is a disk (on the ceiling, or a lamp at
its ``height_m`` facing down or up);
an ambient window is an emitting rectangle :data:`WINDOW_GAP_M` in front of its wall, facing into the
room, with the walls' diffuse BSDF (dark, it is a piece of wall).  Every disk is present in every
render (a dark LED is physically a piece of ceiling; with the ceiling's BSDF it is exactly that),
so all renders of a scene share one geometry and one compiled kernel, and the layers add up.

Which emitters shine in a render, and in which RGB channel, is set through
:func:`mitsuba.traverse` (:func:`set_emission`): an emitter that is not carried gets radiance 0
*and* sampling weight 0, so that next-event estimation spends no samples on it.

The ceiling plane: an LED's emitting surface is usually *on* the ceiling (``height_m`` equal to
the room height).  Two coplanar surfaces would z-fight, so the ceiling rectangle is raised by
:data:`CEILING_GAP_M` above the highest disk (the walls grow with it).  The LED geometry, which is
the ground truth, is never moved.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from benchmark.core.exceptions import SceneError
from benchmark.core.photometry import led_radiance, shape_radiance
from benchmark.scene import AmbientFixture, AmbientWindow, Scene
from benchmark.scene.solids import Box, Cylinder, _rot, primitives
from benchmark.world.errors import led_axes, led_normals

CEILING_GAP_M = 1e-4
WINDOW_GAP_M = 1e-4          # a window stands this far in front of its wall (no z-fighting)
AMBIENT_KEY = "ambient"


@dataclass(frozen=True)
class Emitter:
    key: str                 # Mitsuba shape id: 'led_003' or 'ambient'
    center: np.ndarray       # (3,) disk (or rectangle) centre, world
    radius: float            # a disk's radius; a rectangle's circumradius
    radiance: float          # W m^-2 sr^-1 when on
    shape: str = "disk"      # 'disk', 'panel' or 'ring' (an LED: leds.shape), 'rectangle' (a window)
    normal: tuple = (0.0, 0.0, -1.0)
    u: tuple = (1.0, 0.0, 0.0)   # a rectangle's first axis (world)
    half: tuple = (0.0, 0.0)     # a rectangle's half sizes along u and normal x u
    inner: float = 0.0           # a ring's inner radius
    profile: tuple | None = None  # (angles_deg, relative intensity) of a table diffuser; None: Lambertian


# wall -> (inward normal, the axis along the wall); the rectangle's second axis is n x u = +z
_WALLS = {"x0": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), "x1": ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0)),
          "y0": ((0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)), "y1": ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0))}


def window_emitter(scene: Scene, amb: AmbientWindow) -> Emitter:
    W, D, _ = scene.room.size_m
    n, u = _WALLS[amb.wall]
    (a, z), (w, h) = amb.center_m, amb.size_m
    g = WINDOW_GAP_M
    c = {"x0": (g, a, z), "x1": (W - g, a, z), "y0": (a, g, z), "y1": (a, D - g, z)}[amb.wall]
    return Emitter(AMBIENT_KEY, np.array(c, dtype=float), float(np.hypot(w, h) / 2),
                   float(amb.radiance_w_m2_sr), "rectangle", n, u, (w / 2, h / 2))


def _shape_fields(shape) -> dict:
    """The :class:`Emitter` fields of an LED of ``leds.shape`` (a disk's are the defaults)."""
    if shape.type in ("rectangle", "linear"):
        return {"shape": "panel", "half": shape.half_m}
    if shape.type == "ring":
        return {"shape": "ring", "inner": shape.inner_radius_m}
    return {}


def led_key(i: int) -> str:
    return f"led_{i:03d}"


def emitters(scene: Scene) -> list[Emitter]:
    """The LEDs (ids 0..n-1 in order) then ``room.ambient``'s lights (fixtures, windows)."""
    L = scene.leds
    r = L.shape.radius_m
    rad = shape_radiance(L.luminous_flux_lm, L.shape, L.diffuser)
    prof = ({"profile": (tuple(L.diffuser.angles_deg), tuple(L.diffuser.relative_intensity))}
            if L.diffuser is not None and L.diffuser.type == "table" else {})
    out = [Emitter(led_key(i), p, r, rad, **_shape_fields(L.shape), **prof)
           for i, p in enumerate(scene.led_positions())]
    axes = led_axes(scene, range(len(out)))
    if axes is not None:
        # fixtures turned by leds.yaw_deg (and tilted): their drawn normals and turned x axes
        out = [replace(e, normal=tuple(map(float, n)), u=tuple(map(float, u)))
               for e, n, u in zip(out, *axes)]
    elif scene.errors is not None and scene.errors.led_tilt is not None:
        # fixtures not quite level (errors.led_tilt): each disk faces its drawn normal; its first
        # axis is world x made perpendicular to it (a disk has no preferred axis)
        tilted = []
        for e, n in zip(out, led_normals(scene, range(len(out)))):
            u = np.array([1.0, 0.0, 0.0]) - n[0] * n
            tilted.append(replace(e, normal=tuple(map(float, n)),
                                  u=tuple(map(float, u / np.linalg.norm(u)))))
        out = tilted
    leds = list(out)
    for k, (name, amb) in enumerate(scene.room.ambients):
        if isinstance(amb, AmbientFixture):
            z = scene.room.size_m[2] if amb.height_m is None else amb.height_m
            fix = Emitter(ambient_key(k), np.array([*amb.center_m, z], dtype=float), amb.radius_m,
                          led_radiance(amb.luminous_flux_lm, amb.radius_m), normal=amb.normal)
            for e in leds:
                if (abs(e.center[2] - z) < 1e-3
                        and np.hypot(*(e.center[:2] - fix.center[:2])) < e.radius + fix.radius):
                    raise SceneError(f"{name}: the fixture overlaps LED "
                                     f"{e.key[4:].lstrip('0') or 0} on the ceiling")
            out.append(fix)
        elif isinstance(amb, AmbientWindow):
            out.append(replace(window_emitter(scene, amb), key=ambient_key(k)))
    return out


def ambient_key(k: int) -> str:
    """The Mitsuba id of ``room.ambient``'s k-th light: ``ambient``, ``ambient_1``, ..."""
    return AMBIENT_KEY if k == 0 else f"{AMBIENT_KEY}_{k}"


def _mi(scene: Scene):
    """Mitsuba, with the scene's variant set (once per process)."""
    from benchmark.render.variant import setup_variant
    setup_variant(scene.render.variant)
    import mitsuba as mi
    return mi


def ceiling_height(scene: Scene) -> float:
    H = scene.room.size_m[2]
    # a tilted disk (errors.led_tilt) reaches radius·sin(tilt) above its centre (a panel or a
    # ring, at most its circumradius·sin(tilt))
    top = max(e.center[2] + (e.radius * float(np.hypot(*e.normal[:2])) if e.shape != "rectangle" else 0.0)
              for e in emitters(scene))
    return max(H, top + CEILING_GAP_M) if top > H - CEILING_GAP_M else H


def _frame(center, normal, u, su, sv) -> list[list[float]]:
    """4x4 to_world of a unit shape in the xy plane: its +z goes to ``normal``, +x to ``u``."""
    n = np.asarray(normal, dtype=float)
    u = np.asarray(u, dtype=float)
    v = np.cross(n, u)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = u * su, v * sv, n, center
    return M.tolist()


def _diffuse(rho) -> dict:
    """Matt, of a grey or RGB reflectance (a dark LED's face, a window's frame)."""
    if isinstance(rho, tuple):
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [float(v) for v in rho]}}
    return {"type": "diffuse", "reflectance": {"type": "uniform", "value": float(rho)}}


def room_shapes(scene: Scene) -> dict:
    from benchmark.render.textures import diffuse
    mi = _mi(scene)
    W, D, _ = scene.room.size_m
    Hc = ceiling_height(scene)
    m = scene.room.materials
    T = mi.ScalarTransform4f
    ex, ey, ez = np.eye(3)
    # name: (centre, normal, first axis, half sizes, material); a texture spans the rectangle's
    # (u, v) = its extent
    parts = {
        "floor": ([W / 2, D / 2, 0.0], ez, ex, (W / 2, D / 2), m.floor),
        "ceiling": ([W / 2, D / 2, Hc], -ez, ex, (W / 2, D / 2), m.ceiling),
        "wall_x0": ([0.0, D / 2, Hc / 2], ex, ey, (D / 2, Hc / 2), m.walls),
        "wall_x1": ([W, D / 2, Hc / 2], -ex, ey, (D / 2, Hc / 2), m.walls),
        "wall_y0": ([W / 2, 0.0, Hc / 2], ey, ex, (W / 2, Hc / 2), m.walls),
        "wall_y1": ([W / 2, D, Hc / 2], -ey, ex, (W / 2, Hc / 2), m.walls),
    }
    return {name: {"type": "rectangle", "to_world": T(_frame(c, n, u, *half)),
                   "bsdf": diffuse(mi, scene.seed, name, mat, (2 * half[0], 2 * half[1]))}
            for name, (c, n, u, half, mat) in parts.items()}


def emitter_shapes(scene: Scene) -> dict:
    mi = _mi(scene)
    rho = scene.room.materials.ceiling.reflectance
    out = {}
    for e in emitters(scene):
        if e.shape == "rectangle":
            out[e.key] = {
                "type": "rectangle",
                "to_world": mi.ScalarTransform4f(_frame(e.center, e.normal, e.u, *e.half)),
                "bsdf": _diffuse(scene.room.materials.walls.reflectance),
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [0.0, 0.0, 0.0]},
                            "sampling_weight": 1.0},
            }
            continue
        if e.shape == "ring":
            out[e.key] = ring_mesh(mi, e, _diffuse(rho))
            continue
        out[e.key] = {
            "type": "disk" if e.shape == "disk" else "rectangle",
            "to_world": mi.ScalarTransform4f(_frame(e.center, e.normal, e.u,
                                                    *(e.half if e.shape == "panel" else (e.radius,) * 2))),
            "bsdf": _diffuse(rho),
            "emitter": _emitter_dict(e),
        }
    return out


def _emitter_dict(e: Emitter) -> dict:
    """A dark area emitter: Lambertian (Mitsuba's ``area``), or with the fixture's diffuser table."""
    if e.profile is not None:
        from benchmark.render.diffuser import emitter_dict
        return emitter_dict(*e.profile, e.key)
    return {"type": "area", "radiance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}, "sampling_weight": 1.0}


RING_SEGMENTS = 512


def ring_vertices(e: Emitter, n: int = RING_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """(2n, 3) world vertices and (2n, 3) faces of a ring's mesh: two n-gons whose radii are
    scaled by sqrt(2π / (n sin(2π / n))), so that the mesh's area is the annulus' exactly (its
    flux is right) and, being symmetric, its centre is the ring's; the faces turn towards
    ``e.normal`` (the side an area emitter lights)."""
    s = np.sqrt(2 * np.pi / (n * np.sin(2 * np.pi / n)))
    t = 2 * np.pi * np.arange(n) / n
    n_ = np.asarray(e.normal, dtype=float)
    u = np.asarray(e.u, dtype=float)
    v = np.cross(n_, u)
    ring = np.cos(t)[:, None] * u + np.sin(t)[:, None] * v
    verts = np.vstack([e.center + s * e.inner * ring, e.center + s * e.radius * ring])
    i = np.arange(n)
    j = (i + 1) % n
    # (u, v, n) is right-handed, so counter-clockwise in (u, v) faces along n
    faces = np.vstack([np.column_stack([i, n + i, n + j]), np.column_stack([i, n + j, j])])
    return verts, faces.astype(np.uint32)


def ring_mesh(mi, e: Emitter, bsdf: dict):
    """A ring LED as a Mitsuba mesh (no primitive is an annulus), with its BSDF and a dark area
    emitter, named ``e.key``."""
    verts, faces = ring_vertices(e)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    props["emitter"] = mi.load_dict(_emitter_dict(e))
    m = mi.Mesh(e.key, len(verts), len(faces), props=props)
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(verts.astype(np.float32).ravel())
    p["faces"] = mi.UInt32(faces.ravel())
    p.update()
    return m


def film_dict(width: int, height: int, crop: tuple[int, int, int, int] | None = None) -> dict:
    """float32 RGB ``hdrfilm`` with a box filter; ``crop`` = (x0, y0, w, h) in pixels."""
    f = {"type": "hdrfilm", "width": int(width), "height": int(height),
         "pixel_format": "rgb", "component_format": "float32",
         "rfilter": {"type": "box"}, "sample_border": False}
    if crop is not None:
        x0, y0, w, h = (int(v) for v in crop)
        f.update(crop_offset_x=x0, crop_offset_y=y0, crop_width=w, crop_height=h)
    return f


def sampler_dict(spp: int) -> dict:
    """Stratified (a jittered square grid per pixel and dimension pair, randomly permuted),
    seeded per render through ``mi.render(seed=...)``.  Counts must be squares: the renderer
    splits other counts into passes (:func:`.windows.spp_passes`).  (``multijitter`` samples
    equally well but costs ~1.7x as much per sample here.)"""
    return {"type": "stratified", "sample_count": int(spp)}


def integrator_dict(max_depth: int) -> dict:
    return {"type": "path", "max_depth": int(max_depth)}


def scene_dict(scene: Scene, camera, pose, *, spp: int | None = None,
               crop: tuple[int, int, int, int] | None = None) -> dict:
    """The full Mitsuba scene dict: room, every emitter disk (all dark), the distorted camera."""
    from benchmark.render.sensor_plugin import sensor_dict
    from benchmark.render.windows import sampler_exact
    spp = int(spp or scene.render.spp)
    d = {"type": "scene",
         "integrator": integrator_dict(scene.render.max_depth),
         "sensor": sensor_dict(camera, pose, film_dict(camera.width, camera.height, crop),
                               sampler_dict(spp if sampler_exact(spp) else 1))}
    d.update(room_shapes(scene))
    d.update(emitter_shapes(scene))
    from benchmark.render.builder import mitsuba_shapes
    d.update(mitsuba_shapes(scene, _mi(scene)))      # furniture, people (grey, opaque)
    return d


WHITE = -1                  # the "channel" of an emitter that lights all three (a coloured room)
LUMINANCE_RGB = (0.2126, 0.7152, 0.0722)   # Rec. 709 / sRGB primaries' Y weights (sum 1)


def spectrally_flat(scene: Scene) -> bool:
    """Whether every surface is grey (so that one RGB render carries three emitters)."""
    from benchmark.scene.schema import is_grey
    m = scene.room.materials
    return all(is_grey(x.reflectance) for x in (m.floor, m.walls, m.ceiling, *scene.room.furniture))


def glossy(scene: Scene) -> bool:
    """Whether any surface of the room is glossy (``roughness`` set)."""
    m = scene.room.materials
    return any(x.roughness is not None for x in (m.floor, m.walls, m.ceiling, *scene.room.furniture))


def channel(img: np.ndarray, c: int) -> np.ndarray:
    """One emitter's monochrome layer from an (h, w, 3) render: its channel ``c``, or for a white
    emitter (:data:`WHITE`, a coloured room) the luminance Y of the three: the sensor is
    monochrome with the photopic response its photometry assumes (docs/design.md, Sensor), and a
    white emitter's direct image keeps its radiance (the weights sum to 1)."""
    if c != WHITE:
        return np.ascontiguousarray(img[..., c])
    r, g, b = (np.float32(w) for w in LUMINANCE_RGB)
    return r * img[..., 0] + g * img[..., 1] + b * img[..., 2]


def set_emission(params, scene: Scene, channels: dict[str, int]) -> None:
    """Light the emitters in ``channels`` (key → RGB channel 0..2, or :data:`WHITE`: all three);
    every other one goes dark and is never sampled.  Several emitters may share a channel (e.g.
    an all-on render)."""
    for e in emitters(scene):
        rgb = [0.0, 0.0, 0.0]
        c = channels.get(e.key)
        if c == WHITE:
            rgb = [e.radiance] * 3
        elif c is not None:
            rgb[c] = e.radiance
        params[f"{e.key}.emitter.radiance.value"] = rgb
        params[f"{e.key}.emitter.sampling_weight"] = 1.0 if c is not None else 0.0


def mitsuba_shapes(scene, mi) -> dict:
    """Mitsuba shape dicts of the scene's furniture (matt or glossy, grey or RGB:
    :func:`benchmark.render.textures.bsdf`)."""
    from benchmark.render.textures import bsdf as surface_bsdf
    T = mi.ScalarTransform4f
    out = {}
    for k, p in enumerate(primitives(scene.room.furniture, scene.room.size_m)):
        key = f"furniture_{k:03d}"
        bsdf = surface_bsdf(mi, scene.seed, key, p.reflectance, roughness=p.finish[0],
                            specular=p.finish[1])
        if isinstance(p, Box):
            M = np.eye(4)
            M[:3, :3] = _rot(p.yaw) * p.half[None, :]
            M[:3, 3] = p.center
            out[key] = {"type": "cube", "to_world": T(M.tolist()), "bsdf": bsdf}
        elif isinstance(p, Cylinder):
            x, y = (float(v) for v in p.center_xy)
            out[key] = {"type": "cylinder", "p0": [x, y, p.z0], "p1": [x, y, p.z1], "radius": p.radius,
                        "bsdf": bsdf}
            M = np.diag([p.radius, p.radius, 1.0, 1.0])
            M[:3, 3] = [x, y, p.z1]
            out[key + "_cap"] = {"type": "disk", "to_world": T(M.tolist()), "bsdf": bsdf}
        else:
            out[key] = {"type": "sphere", "center": [float(v) for v in p.center], "radius": p.radius,
                        "bsdf": bsdf}
    return out
