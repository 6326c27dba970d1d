"""Photometry: from an LED's luminous flux to radiance, and from irradiance to photons.

One chain of units from the LED to the pixel: an LED of luminous flux Φ (lm), Lambertian, of
emitting area A has radiance ``L = Φ / (K · π · A)`` (W m⁻² sr⁻¹), K the luminous efficacy of its
spectrum; the sensor counts photons of energy ``h c / λ̄``, λ̄ the spectrum's mean wavelength.
"""
from __future__ import annotations

import math

# A phosphor-white LED's luminous efficacy of radiation, and the mean wavelength of its spectrum.
LUMINOUS_EFFICACY_LM_PER_W = 300.0
MEAN_WAVELENGTH_M = 550e-9
PLANCK_J_S = 6.62607015e-34
LIGHT_SPEED_M_S = 299792458.0
PHOTON_ENERGY_J = PLANCK_J_S * LIGHT_SPEED_M_S / MEAN_WAVELENGTH_M


def led_radiance(luminous_flux_lm: float, radius_m: float) -> float:
    """Radiance (W m⁻² sr⁻¹) of a Lambertian disk emitter: L = Φ / (K π A)."""
    return luminous_flux_lm / (LUMINOUS_EFFICACY_LM_PER_W * math.pi * math.pi * radius_m ** 2)


def shape_radiance(luminous_flux_lm: float, shape) -> float:
    """Radiance of a Lambertian fixture of any ``leds.shape``: L = Φ / (K π A), A its area
    (a disk through :func:`led_radiance`, to the bit)."""
    if shape.type == "disk":
        return led_radiance(luminous_flux_lm, shape.radius_m)
    return luminous_flux_lm / (LUMINOUS_EFFICACY_LM_PER_W * math.pi * shape.area_m2)
