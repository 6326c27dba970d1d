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
