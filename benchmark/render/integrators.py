"""Integrators for the split (fast) render of an LED layer.

A layer is ``direct + bounce`` exactly, sample by sample:

- **direct**: what a camera ray sees *emitted* at its first hit (Mitsuba's ``path`` with
  ``max_depth = 1``): the LED's disk, exact inside, antialiased at its rim; rendered at high spp
  in small film windows around the disks;
- **bounce**: everything else (:class:`BounceIntegrator`): the path tracer's radiance minus the
  emission at the first hit.  The disk itself stays in the scene and reflects the room like the
  ceiling it is part of, so nothing is lost (Mitsuba's own ``hide_emitters`` ends a path that
  starts on an emitter, which would drop that reflected light).  Rendered over the full frame at
  low spp (and at reduced resolution where the frame is large: it is smooth).
"""
from __future__ import annotations

PLUGIN_NAME = "occbench_bounce"
_registered: set[str] = set()


def register() -> None:
    import drjit as dr
    import mitsuba as mi

    variant = mi.variant()
    if variant in _registered:
        return

    class BounceIntegrator(mi.SamplingIntegrator):
        """``path`` minus first-hit emission (the direct image of emitters)."""

        def __init__(self, props):
            super().__init__(props)
            self.inner = mi.load_dict({"type": "path",
                                       "max_depth": int(props.get("max_depth", -1)),
                                       "rr_depth": int(props.get("rr_depth", 5))})
            self.jit = dr.is_jit_v(mi.Float)

        def sample(self, scene, sampler, ray, medium=None, active=True):
            L, valid, aovs = self.inner.sample(scene, sampler, ray, medium, active)
            si = scene.ray_intersect(mi.Ray3f(ray), active)
            emitter = si.emitter(scene, active)
            if self.jit:    # an array of emitter pointers, null where no emitter was hit
                Le = dr.select(si.is_valid(), emitter.eval(si, active & (emitter != None)), 0.0)  # noqa: E711
            elif emitter is not None and si.is_valid():
                Le = emitter.eval(si, active)
            else:
                return L, valid, aovs
            return L - Le, valid, aovs

        def aov_names(self):
            return []

        def to_string(self):
            return f"BounceIntegrator[{self.inner}]"

    mi.register_integrator(PLUGIN_NAME, lambda props: BounceIntegrator(props))
    _registered.add(variant)
