"""Procedural, grey-scale textures for the room's surfaces (``room.materials.*.texture``).

Generated with numpy from the scene seed (``rng(seed, 'texture', surface)``): no image files, no
downloads, the same seed the same bytes.  Each is a reflectance map whose mean is the surface's
``reflectance`` and whose values stay in [0, 1] (a surface reflects at most what it receives).
Grey, one channel, for a grey surface (the renderer packs three LEDs into the channels of one RGB
render, which holds only while the room is spectrally flat); an RGB reflectance gives three
channels of one pattern (and the renderer one emitter per render, :mod:`benchmark.render`).
"""
from __future__ import annotations

import math

import numpy as np

from benchmark.core.seeds import rng

PX_PER_M = 128              # texture resolution (a 5 m floor: 640 px, 8 mm per pixel)
MAX_PX = 2048
DEFAULT_SCALE_M = {"wood": 0.15, "tiles": 0.6, "paint": 0.5}


def _smooth_noise(g: np.random.Generator, h: int, w: int, cells_y: int, cells_x: int) -> np.ndarray:
    """Value noise: a (cells_y + 1, cells_x + 1) random lattice, bilinearly interpolated; std ~0.3."""
    import cv2

    lat = g.standard_normal((max(cells_y, 1) + 1, max(cells_x, 1) + 1)).astype(np.float32)
    return cv2.resize(lat, (w, h), interpolation=cv2.INTER_CUBIC) * 0.5


def pattern(kind: str, size_m: tuple[float, float], scale_m: float | None, g: np.random.Generator) -> np.ndarray:
    """(h, w) float32 zero-mean pattern in about [-1, 1] for a surface ``size_m`` (u, v) wide."""
    su, sv = size_m
    w = int(min(MAX_PX, max(16, round(su * PX_PER_M))))
    h = int(min(MAX_PX, max(16, round(sv * PX_PER_M))))
    s = float(scale_m or DEFAULT_SCALE_M[kind])
    v, u = np.meshgrid((np.arange(h) + 0.5) / h * sv, (np.arange(w) + 0.5) / w * su, indexing="ij")
    if kind == "wood":
        plank_len = 8 * s
        row = np.floor(v / s).astype(int)
        shift = g.uniform(0, plank_len, row.max() + 2)[row]             # staggered joints
        col = np.floor((u + shift) / plank_len).astype(int)
        ids = row * 10007 + col
        uniq, inv = np.unique(ids, return_inverse=True)
        shade = g.uniform(-1, 1, len(uniq))[inv].reshape(h, w)          # each plank its own shade
        phase = g.uniform(0, 2 * np.pi, len(uniq))[inv].reshape(h, w)
        grain = np.sin(2 * np.pi * (v / s) * 6 + 3 * np.sin(u * 2.1 + phase) + phase)
        joint = (np.minimum((v / s) % 1, 1 - (v / s) % 1) < 0.02) | \
                (np.minimum(((u + shift) / plank_len) % 1, 1 - ((u + shift) / plank_len) % 1) < 0.003)
        p = 0.55 * shade + 0.3 * grain
        p = np.where(joint, -1.0, p)
    elif kind == "tiles":
        fu, fv = (u / s) % 1, (v / s) % 1
        joint = (np.minimum(fu, 1 - fu) < 0.02) | (np.minimum(fv, 1 - fv) < 0.02)
        speck = g.uniform(-1, 1, (h, w))
        ids = (np.floor(u / s) * 1009 + np.floor(v / s)).astype(int)
        uniq, inv = np.unique(ids, return_inverse=True)
        shade = g.uniform(-1, 1, len(uniq))[inv].reshape(h, w)
        p = np.where(joint, -1.5, 0.2 * shade + 0.25 * speck)
    elif kind == "paint":
        p = _smooth_noise(g, h, w, math.ceil(sv / s), math.ceil(su / s)) + \
            0.15 * _smooth_noise(g, h, w, math.ceil(4 * sv / s), math.ceil(4 * su / s))
    else:                                          # pragma: no cover - the schema allows no other
        raise ValueError(f"unknown texture {kind!r}")
    p = p - p.mean()
    return (p / max(1e-6, float(np.abs(p).max()))).astype(np.float32)


def reflectance_map(seed: int, surface: str, reflectance, texture, size_m) -> np.ndarray:
    """(h, w, 1) float32 reflectance in [0, 1] with mean ``reflectance`` (up to clipping); an RGB
    ``reflectance`` gives (h, w, 3): the same pattern, each channel's amplitude its own."""
    g = rng(seed, "texture", surface)
    p = pattern(texture.type, size_m, texture.scale_m, g)
    if isinstance(reflectance, tuple):
        return np.stack([_modulate(r, texture.contrast, p) for r in reflectance], axis=-1)
    return _modulate(reflectance, texture.contrast, p)[..., None]


def _modulate(reflectance: float, contrast: float, p: np.ndarray) -> np.ndarray:
    amp = contrast * min(reflectance, 1 - reflectance, 0.5) * 2
    return np.clip(reflectance + amp * p, 0.0, 1.0).astype(np.float32)


def reflectance_texture(mi, seed: int, surface: str, reflectance, texture=None, size_m=None) -> dict:
    """A Mitsuba reflectance texture: uniform grey, an RGB value, or a procedural bitmap."""
    if texture is not None:
        arr = reflectance_map(seed, surface, reflectance, texture, size_m)
        return {"type": "bitmap", "bitmap": mi.Bitmap(arr), "raw": True,
                "filter_type": "bilinear", "wrap_mode": "clamp"}
    if isinstance(reflectance, tuple):
        return {"type": "rgb", "value": [float(v) for v in reflectance]}
    return {"type": "uniform", "value": float(reflectance)}


COAT_IOR = 1.49          # the clear coat of a glossy surface (acrylic, varnish, gloss paint)


def bsdf(mi, seed: int, surface: str, reflectance, texture=None, size_m=None, *,
         roughness: float | None = None, specular: float | None = None) -> dict:
    """The Mitsuba BSDF of a surface: Lambertian ``diffuse`` when matt (``roughness`` None), else
    ``roughplastic`` (a diffuse base under a clear coat, GGX ``alpha = roughness``; ``plastic``,
    its smooth limit, at roughness 0) whose coat's reflection is scaled by ``specular`` (default
    1)."""
    refl = reflectance_texture(mi, seed, surface, reflectance, texture, size_m)
    if roughness is None:
        return {"type": "diffuse", "reflectance": refl}
    out = {"type": "roughplastic", "distribution": "ggx", "alpha": float(roughness),
           "int_ior": COAT_IOR, "nonlinear": False, "diffuse_reflectance": refl,
           "specular_reflectance": {"type": "uniform",
                                    "value": 1.0 if specular is None else float(specular)}}
    if roughness == 0:       # a perfectly smooth coat: its reflection a delta lobe (``plastic``)
        del out["distribution"], out["alpha"]
        out["type"] = "plastic"
    return out


def diffuse(mi, seed: int, surface: str, material, size_m) -> dict:
    """The Mitsuba BSDF of a room surface (``room.materials.*``): its reflectance (uniform, RGB or
    a procedural texture) and its finish (matt or glossy, :func:`bsdf`)."""
    return bsdf(mi, seed, surface, material.reflectance, getattr(material, "texture", None), size_m,
                roughness=getattr(material, "roughness", None),
                specular=getattr(material, "specular", None))
