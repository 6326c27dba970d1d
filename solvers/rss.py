"""Received signal strength (RSS) trilateration in 2-D: the camera used as a photometer.

Photometric contract (``Observation.photometric``, written by ``benchmark.sensor.photometric_calibration``):

* ``flux_per_intensity`` (required, DN · m² · sr / W): a small source of radiant intensity ``I``
  (W sr⁻¹) towards the camera at distance ``d`` and field angle θ gives a blob whose
  background-subtracted DN sum (``Detections.flux``) is ``flux_per_intensity · I · cos θ / d²``,
  times ``|det J_d|^a`` where ``J_d`` is the lens distortion's Jacobian at the LED's image point
  (a per-pixel-radiance sensor samples the scene per *distorted* pixel, so distortion changes how
  many pixels a source covers) and ``a = distortion_area_exponent`` (optional, default 1; 0 for a
  pipeline whose blob sums do not change with distortion);
* ``modulation_mean`` (optional, default 1): the LEDs' mean emitted fraction over an exposure
  (a square-wave id's duty cycle) when the flux has not already been corrected for it.

Each LED is a downward flat fixture of luminous flux Φ (``LedMap.luminous_flux_lm``), of radiant
intensity ``I(φ)`` towards the angle φ from straight down, ``cos φ = h / d`` for the height
difference ``h`` (``benchmark.core.photometry.radiant_intensity``, the renderer's own model): Lambertian,
``I(φ) = I₀ cos φ`` with ``I₀ = Φ / (K π)`` whatever its shape and size, or the fixtures' diffuser
table (``LedMap.intensity_profile``).  So, Lambertian,

    F = κ · m · I₀ · (h / d) · cos θ · |det J_d|^a / d²    ⇒    d³ = κ m I₀ h cos θ |det J_d|^a / F

with θ measured from the LED's pixel and ``d_i² = |(x, y) − (x_i, y_i)|² + h_i²``.  The classical
closed form (ranges ``d_i``, horizontal ranges ``√(d_i² − h_i²)``, circle equations differenced and
solved by linear least squares) and the best point of a coarse grid over the room start
Levenberg–Marquardt on the *log-flux* residuals ``log F_i − log F̂_i(x, y)``: flux errors are
multiplicative (shot noise, PRNU and, with frequency ids, the rolling shutter's on/off stripes
over a blob), and ranges from a flux are very sensitive right under an LED, where ``d ≈ h``.
With ``fit_scale`` one unknown factor on every flux is fitted too (an uncertain calibration or
duty cycle; needs 4 LEDs).  The camera height is *known*, not estimated: ``camera_z_m`` (default 0:
the phone on the floor, as in the study); the returned z is that value.

Saturated blobs (their flux is clipped) are not used.  Needs 3 unsaturated LEDs not on one line
(two give two mirror solutions).  A frame fails when the fluxes disagree with every position (RMS
log-flux residual above ``max_log_residual``) or the answer lies more than ``margin_m`` outside the
LED map's extents.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.optimize import least_squares

from benchmark.core.photometry import radiant_intensity
from benchmark.core.records import Estimate, Observation
from solvers import _common as cm


@dataclass
class RssTrilateration:
    """2-D trilateration from each LED's received flux (the fixtures' intensity profile, known camera height)."""
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {"camera_z_m": (-100.0, 100.0), "max_log_residual": (0.0, None), "margin_m": (0.0, 100.0)}

    name: ClassVar[str] = "rss_trilateration"
    description: ClassVar[str] = "2-D RSS: blob fluxes -> ranges (Lambertian or the diffuser's profile) -> trilateration (known height)"
    inputs: ClassVar[str] = "fluxes"

    camera_z_m: float = 0.0
    max_log_residual: float = 1.0    # RMS of log(measured / modelled flux) above which the frame fails
    margin_m: float = 1.0            # the answer must lie within the LED map's x/y extents ± this
    fit_scale: bool = False          # also fit one unknown factor on all fluxes (needs 4 LEDs)

    def solve(self, obs: Observation) -> Estimate:
        cal = obs.photometric
        if not cal or "flux_per_intensity" not in cal:
            return cm.fail("no photometric calibration (Observation.photometric['flux_per_intensity'])")
        if obs.leds.luminous_flux_lm is None:
            return cm.fail("the LED map has no luminous flux per LED")
        try:
            prep = cm.prepare(obs, 3, solver=self.name, check_collinear=False)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        det = obs.detections
        flux = np.asarray(det.flux, dtype=float)[prep.index]
        sat = np.asarray(det.saturated, dtype=bool)[prep.index]
        use = ~sat & np.isfinite(flux) & (flux > 0)
        h = prep.X[:, 2] - self.camera_z_m
        use &= h > 0
        skipped = {"saturated": prep.ids[sat].tolist()} if sat.any() else {}
        if use.sum() < 3:
            return cm.fail(f"{int(use.sum())} LEDs with a usable flux (unsaturated, positive, above the "
                           f"camera); {self.name} needs 3", prep, skipped=skipped)
        k = np.nonzero(use)[0]
        p = prep.take(k)
        q = p.X[:, :2]
        try:
            cm.collinear_reason(np.column_stack([q, np.zeros(len(q))]))
        except cm.Degenerate as e:
            return cm.fail(f"{e} (seen from above: trilateration has two mirror solutions)", p)
        idx = np.searchsorted(obs.leds.ids, p.ids) if np.all(np.diff(obs.leds.ids) > 0) else \
            np.array([int(np.nonzero(obs.leds.ids == i)[0][0]) for i in p.ids])
        phi = np.asarray(obs.leds.luminous_flux_lm, dtype=float)[idx]
        profile = obs.leds.intensity_profile
        cos_t = p.bearings[:, 2]
        a = float(cal.get("distortion_area_exponent", 1.0))
        jac = np.abs(np.linalg.det(obs.camera._distort_jacobian(p.xn))) ** a if a else 1.0
        kappa = float(cal["flux_per_intensity"]) * float(cal.get("modulation_mean", 1.0))
        hh = h[k]
        F = flux[k]
        cam_k = kappa * cos_t * jac                   # F_i = cam_k_i · I_i(φ) / d_i²
        L = obs.leds.positions
        lo = np.array([L[:, 0].min(), L[:, 1].min()]) - self.margin_m
        hi = np.array([L[:, 0].max(), L[:, 1].max()]) + self.margin_m
        fit_scale = self.fit_scale and len(p) >= 4

        def log_model(V):                             # V (..., 2) → log F̂ (..., n)
            d2 = ((q - np.asarray(V)[..., None, :]) ** 2).sum(-1) + hh ** 2
            intensity = radiant_intensity(phi, hh / np.sqrt(d2), profile)
            return np.log(cam_k * np.maximum(intensity, 1e-300)) - np.log(d2)

        def res(v):
            return np.log(F) - log_model(v[:2]) - (v[2] if fit_scale else 0.0)

        def jacf(v):           # Lambertian: log F̂ = const − 1.5 log d²
            d2 = ((q - v[:2]) ** 2).sum(1) + hh ** 2
            J = 3.0 * (v[:2] - q) / d2[:, None]
            return np.column_stack([J, -np.ones(len(q))]) if fit_scale else J

        # start: the classical closed form (Lambertian ranges, then linearised trilateration; for a
        # diffuser table only a start) and the best point of a coarse grid under the full model
        d = np.cbrt(cam_k * radiant_intensity(phi, 1.0) * hh / F)
        r = np.sqrt(np.maximum(d ** 2 - hh ** 2, 0.0))
        A = -2 * (q - q.mean(0))
        b = r ** 2 - (r ** 2).mean() - ((q ** 2).sum(1) - (q ** 2).sum(1).mean())
        xy0, *_ = np.linalg.lstsq(A, b, rcond=None)
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 25), np.linspace(lo[1], hi[1], 25))
        G = np.column_stack([gx.ravel(), gy.ravel()])
        rg = np.log(F)[None] - log_model(G)
        if fit_scale:
            rg = rg - rg.mean(1, keepdims=True)
        starts = [xy0, G[int(np.argmin((rg ** 2).sum(1)))]]
        best = None
        nfev = 0
        for xy in starts:
            v0 = np.append(xy, np.mean(res(np.append(xy, 0.0)))) if fit_scale else np.asarray(xy, float)
            if not np.all(np.isfinite(v0)):
                continue
            sol = least_squares(res, v0, jac=jacf if profile is None else "2-point", method="lm",
                                xtol=1e-15, ftol=1e-15, gtol=1e-15)
            nfev += int(sol.nfev)
            if best is None or sol.cost < best.cost:
                best = sol
        if best is None:
            return cm.fail("no usable start for the trilateration", p)
        xy = best.x[:2]
        rms = float(np.sqrt(np.mean(res(best.x) ** 2)))
        C = np.array([xy[0], xy[1], self.camera_z_m])
        info = {"iterations": nfev, "ranges_m": np.round(np.sqrt(((q - xy) ** 2).sum(1) + hh ** 2), 9).tolist(),
                "residual_log_flux": rms, "used_ids": p.ids.tolist(), **({"skipped": skipped} if skipped else {})}
        if fit_scale:
            info["fitted_scale"] = float(np.exp(best.x[2]))
        if not np.all(np.isfinite(C)):
            return cm.fail("trilateration did not converge", p, **info)
        if rms > self.max_log_residual:
            return cm.fail(f"the fluxes are inconsistent with any position (RMS log-flux residual {rms:.3g} > "
                           f"{self.max_log_residual:g}): wrong calibration, mislabelled LEDs or merged blobs",
                           p, **info)
        L = obs.leds.positions
        if not (L[:, 0].min() - self.margin_m <= C[0] <= L[:, 0].max() + self.margin_m
                and L[:, 1].min() - self.margin_m <= C[1] <= L[:, 1].max() + self.margin_m):
            return cm.fail(f"the trilaterated position ({C[0]:.2f}, {C[1]:.2f}) m is more than margin_m = "
                           f"{self.margin_m:g} m outside the LED map: wrong calibration or fluxes", p, **info)
        return cm.estimate(C, None, p, **info)
