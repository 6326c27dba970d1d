"""Photometry: from an LED's luminous flux to radiance, and from irradiance to photons.

One chain of units from the LED to the pixel: an LED of luminous flux Φ (lm), Lambertian, of
emitting area A has radiance ``L = Φ / (K · π · A)`` (W m⁻² sr⁻¹), K the luminous efficacy of its
spectrum; the sensor counts photons of energy ``h c / λ̄``, λ̄ the spectrum's mean wavelength.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# A phosphor-white LED's luminous efficacy of radiation, and the mean wavelength of its spectrum.
LUMINOUS_EFFICACY_LM_PER_W = 300.0
MEAN_WAVELENGTH_M = 550e-9
PLANCK_J_S = 6.62607015e-34
LIGHT_SPEED_M_S = 299792458.0
PHOTON_ENERGY_J = PLANCK_J_S * LIGHT_SPEED_M_S / MEAN_WAVELENGTH_M


def led_radiance(luminous_flux_lm: float, radius_m: float) -> float:
    """Radiance (W m⁻² sr⁻¹) of a Lambertian disk emitter: L = Φ / (K π A)."""
    return luminous_flux_lm / (LUMINOUS_EFFICACY_LM_PER_W * math.pi * math.pi * radius_m ** 2)


def shape_radiance(luminous_flux_lm: float, shape, diffuser=None) -> float:
    """Radiance of a Lambertian fixture of any ``leds.shape``: L = Φ / (K π A), A its area
    (a disk through :func:`led_radiance`, to the bit).  With a ``table`` diffuser
    (``leds.diffuser``), the radiance along the normal, L₀ = Φ t(0) / (K 2π A ∫ t(θ) sin θ dθ), t the
    table's relative intensity (the radiance towards θ is then L₀ t(θ) / (t(0) cos θ))."""
    if diffuser is not None and diffuser.type == "table":
        t0 = diffuser.relative_intensity[0]
        return luminous_flux_lm * t0 / (LUMINOUS_EFFICACY_LM_PER_W * 2 * math.pi * shape.area_m2
                                         * profile_integral(diffuser.angles_deg, diffuser.relative_intensity))
    if shape.type == "disk":
        return led_radiance(luminous_flux_lm, shape.radius_m)
    return luminous_flux_lm / (LUMINOUS_EFFICACY_LM_PER_W * math.pi * shape.area_m2)


def radiant_intensity(luminous_flux_lm, cos_phi, profile=None):
    """Radiant intensity (W sr⁻¹) of a flat fixture of luminous flux Φ towards the angle φ from its
    normal, whatever its shape and size (far field): Lambertian, ``Φ cos φ / (K π)``; with a table
    ``profile`` ``(angles_deg, relative_intensity)`` (``leds.diffuser``), ``Φ t(φ) / (K 2π ∫ t sin θ
    dθ)``.  It is what the renderer emits (:func:`shape_radiance` times the area, times cos φ or
    t(φ) / t(0)), so that an RSS solver's model is the renderer's."""
    cos_phi = np.clip(np.asarray(cos_phi, dtype=float), 0.0, 1.0)
    if profile is None:
        return np.asarray(luminous_flux_lm, dtype=float) * cos_phi / (LUMINOUS_EFFICACY_LM_PER_W * math.pi)
    angles, t = (np.asarray(x, dtype=float) for x in profile)
    rel = np.interp(np.degrees(np.arccos(cos_phi)), angles, t)
    return np.asarray(luminous_flux_lm, dtype=float) * rel / (
        LUMINOUS_EFFICACY_LM_PER_W * 2 * math.pi * profile_integral(angles, t))


def profile_integral(angles_deg, values) -> float:
    """∫₀^{π/2} t(θ) sin θ dθ of the piecewise-linear t through (``angles_deg``, ``values``),
    exactly: on each piece t = a + bθ, and ∫ (a + bθ) sin θ dθ = −a cos θ + b (sin θ − θ cos θ)."""
    th = [math.radians(a) for a in angles_deg]
    total = 0.0
    for (x0, y0), (x1, y1) in zip(zip(th, values), zip(th[1:], values[1:])):
        b = (y1 - y0) / (x1 - x0)
        a = y0 - b * x0
        F = lambda x: -a * math.cos(x) + b * (math.sin(x) - x * math.cos(x))  # noqa: E731
        total += F(x1) - F(x0)
    return total


@dataclass(frozen=True)
class ToneCurve:
    """An ISP's tone curve undone: output value → linear DN above black, as the photometric
    contract (``benchmark.sensor.photometric_calibration``) states it for a non-linear output:
    ``(white_dn − black) · (out / out_max) ** gamma``.  A blob's flux must be summed in this
    domain: summed gamma-encoded values are not proportional to the light."""
    gamma: float
    out_max: float
    white_dn: float            # linear DN above black at ``out_max``

    def __call__(self, out: np.ndarray) -> np.ndarray:
        return self.white_dn * (np.clip(out, 0.0, None) / self.out_max) ** self.gamma

    @classmethod
    def from_photometric(cls, photometric: dict) -> "ToneCurve | None":
        """The curve of a camera.json's ``photometric`` block; None when its output is linear."""
        if photometric.get("linear", True):
            return None
        return cls(float(photometric["gamma"]), float(photometric["out_max"]),
                   float(photometric["white_dn"]) - float(photometric["raw_black_level_dn"]))
