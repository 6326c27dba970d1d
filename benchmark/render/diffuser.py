"""An area emitter with a tabulated angular profile (``leds.diffuser: {type: table}``).

Mitsuba's ``area`` emitter is Lambertian: its radiance is the same towards every direction.  A
fixture's diffuser shapes its luminous intensity I(θ) = I₀ t(θ) / t(0) (θ from its normal, t
the scene's table, linear in θ between its angles), so the radiance of its flat face towards θ
is L(θ) = L₀ t(θ) / (t(0) cos θ), L₀ the radiance along the normal (``radiance``, the parameter
:func:`benchmark.render.builder.set_emission` sets, so a profiled fixture lights its layer
exactly like any other).  The plugin evaluates that exactly (the table's pieces, then the
division), for camera rays that hit the fixture and for next-event estimation from the room
alike (``eval``, ``sample_direction``, ``eval_direction``: the same function), and samples
positions on the shape by area, as ``area`` does.  Light tracing (``sample_ray``) is not
provided: the path tracer does not use it.
"""
from __future__ import annotations

import math

PLUGIN_NAME = "occbench_profiled_area"
_registered: set[str] = set()


def emitter_dict(angles_deg, values, key: str) -> dict:
    """The Mitsuba dict of a dark profiled emitter (the renderer lights it by ``radiance``);
    ``key``, its shape's id, keeps Mitsuba's parser from sharing one emitter between the
    fixtures (identical dicts are instantiated once, and an emitter has one shape)."""
    return {"type": PLUGIN_NAME, "radiance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}, "fixture": key,
            "sampling_weight": 1.0,
            "angles_rad": " ".join(repr(math.radians(a)) for a in angles_deg),
            "relative": " ".join(repr(float(v) / float(values[0])) for v in values)}


def register() -> None:
    """Register the plugin for the current Mitsuba variant (idempotent)."""
    import drjit as dr
    import mitsuba as mi

    variant = mi.variant()
    if variant in _registered:
        return

    class ProfiledArea(mi.Emitter):
        def __init__(self, props):
            mi.Emitter.__init__(self, props)
            self.radiance = props.get_emissive_texture("radiance")
            self.th = [float(x) for x in props.get("angles_rad").split()]
            self.t = [float(x) for x in props.get("relative").split()]
            self.fixture = props.get("fixture")
            self.m_flags = mi.EmitterFlags.Surface

        def _profile(self, c):
            """t(θ) / (t(0) cos θ) for cos θ = ``c`` > 0 (0 elsewhere)."""
            th = dr.acos(dr.clip(c, 0.0, 1.0))
            val = mi.Float(0.0)
            for x0, y0, x1, y1 in zip(self.th, self.t, self.th[1:], self.t[1:]):
                inside = (th >= x0) & (th <= x1)
                val = dr.select(inside, y0 + (y1 - y0) * (th - x0) / (x1 - x0), val)
            return dr.select(c > 0, val / dr.maximum(c, 1e-30), 0.0)

        def eval(self, si, active=True):
            c = mi.Frame3f.cos_theta(si.wi)
            return dr.select(active & (c > 0), self.radiance.eval(si, active) * self._profile(c), 0.0)

        def sample_direction(self, it, sample, active=True):
            ds = self.get_shape().sample_direction(it, sample, active)
            active &= (dr.dot(ds.d, ds.n) < 0.0) & (ds.pdf != 0.0)
            si = mi.SurfaceInteraction3f(ds, it.wavelengths)
            si.wi = si.to_local(-ds.d)
            spec = self.eval(si, active) / ds.pdf
            ds.emitter = mi.EmitterPtr(self) if hasattr(mi, "EmitterPtr") else self
            return ds, dr.select(active, spec, 0.0)

        def pdf_direction(self, it, ds, active=True):
            active &= dr.dot(ds.d, ds.n) < 0.0
            return dr.select(active, self.get_shape().pdf_direction(it, ds, active), 0.0)

        def eval_direction(self, it, ds, active=True):
            si = mi.SurfaceInteraction3f(ds, it.wavelengths)
            si.wi = si.to_local(-ds.d)
            return self.eval(si, active)

        def sample_position(self, time, sample, active=True):
            ps = self.get_shape().sample_position(time, sample, active)
            return ps, mi.Float(1.0)

        def traverse(self, callback):
            mi.Emitter.traverse(self, callback)
            callback.put("radiance", self.radiance, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys):
            # (the base marks a changed sampling weight, so that the scene re-weights its emitters)
            mi.Emitter.parameters_changed(self, keys)

        def to_string(self):
            return f"ProfiledArea[{len(self.t)} angles]"

    mi.register_emitter(PLUGIN_NAME, lambda props: ProfiledArea(props))
    _registered.add(variant)
