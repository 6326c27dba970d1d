"""The camera's sensor: rolling-shutter composition of radiance layers, the EMVA 1288 linear model,
an optional phone ISP, and image encoding.

Chain (one pixel, one frame), with the units of docs/design.md ("Rendering: light is linear"):

1. radiance L (W m⁻² sr⁻¹) → image-plane irradiance ``E = L · π / (4 N²) · cos⁴ θ``
   (N the f-number, θ the pixel's field angle from :meth:`Camera.field_cos`, distortion included);
2. mean photons ``μ_p = E · A_pix · t_exp / (h c / λ̄)``; electrons ``μ_e = QE · μ_p · (1 + PRNU_map)``
   (PRNU fixed per camera: a seeded normal map with standard deviation ``prnu``);
3. shot noise Poisson(μ_e), dark current Poisson(``dark_current_e_per_s`` · t_exp), DSNU (a fixed
   per-pixel offset in e⁻, seeded, standard deviation ``dsnu_e``), read noise Normal(0, ``read_noise_e``);
   (drawn in float32 over the whole frame; the two Poisson counts as one of their summed mean, and
   above ``NORMAL_MIN_E`` = 500 e⁻ as its normal approximation, see :meth:`Sensor.capture_raw`);
4. full-well clip, with the excess charge blooming into the neighbouring pixels along the readout
   direction (``readout: rows`` → up and down the columns, ``columns`` → along the rows): at each
   step a saturated pixel hands a quarter of its excess to each of its two neighbours and its
   anti-blooming drain takes the other half (a chosen, leaky model: streaks grow only with the
   logarithm of the over-exposure);
5. gain (DN/e⁻), black level, quantisation (rounding) and clipping to ``bit_depth``.

The pixel is always the camera file's pixel: ``scale`` (a render at reduced resolution) changes how
finely the image is sampled, not how much light a pixel collects, so exposure, saturation and noise
look the same at every scale.

ISP (optional, after the raw stage, when ``bayer``, ``gamma ≠ 1``, a white balance ≠ 1 or
``output: jpeg``): black-level subtraction, RGGB mosaic + OpenCV demosaic (the layers are
monochrome, so the three colour sites see the same signal: the mosaic contributes demosaicing
artefacts and per-channel white-balance gains), white balance, gamma curve ``y = x^(1/γ)``, and
either 16-bit (``png16``) or 8-bit (``jpeg``) output; the JPEG compression itself happens in
:func:`encode`.
"""
from __future__ import annotations

import hashlib
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import cv2
import numpy as np

from benchmark.core.camera import Camera
from benchmark.core.exceptions import DetectError
from benchmark.core.photometry import PHOTON_ENERGY_J
from benchmark.core.seeds import rng as scene_rng
from benchmark.scene import CameraSpec, SensorSpec
from benchmark.sensor import kernel as sensor_kernel
from benchmark.world.occ import Constant, lamp_waveform, led_waveforms, line_weights

BLOOM_SHARE = 0.25      # of a saturated pixel's excess, to each neighbour per step (chosen)
BLOOM_STEPS = 24
NORMAL_MIN_E = sensor_kernel.NORMAL_MIN_E   # mean e⁻ from which shot noise is drawn as a normal
_SENSORS: dict = {}
_SENSORS_LOCK = threading.Lock()
MAX_CACHED_SENSORS = 2


def _camera_seed(spec: CameraSpec) -> int:
    """Seed of a camera's fixed patterns (PRNU, DSNU): one camera model, one physical sensor."""
    h = hashlib.blake2b(repr(("sensor-pattern", spec.name, tuple(spec.resolution_px))).encode(),
                        digest_size=8).digest()
    return int.from_bytes(h, "little") % (1 << 62)


def needs_isp(s: SensorSpec) -> bool:
    return bool(s.bayer or s.gamma != 1.0 or tuple(s.white_balance) != (1.0, 1.0, 1.0)
                or s.output == "jpeg")


@dataclass(eq=False)
class Sensor:
    spec: SensorSpec
    camera: Camera
    pixel_area_m2: float
    pattern_seed: int
    _cache: dict = field(default_factory=dict, repr=False)

    # -------------------------------------------------------------------------- construction
    @classmethod
    def from_spec(cls, camera_spec: CameraSpec, scale: float = 1.0, seed: int | None = None) -> "Sensor":
        """The sensor of ``camera_spec`` at render ``scale``; ``seed`` fixes the PRNU/DSNU patterns
        (default: derived from the camera's name and resolution, so one camera model is one sensor).

        The last few sensors are kept (their fixed maps take ~1 s of CPU to build at 12.8 MP, and
        every pose of a render asks for the same one); treat a sensor as immutable."""
        key = (camera_spec.model_dump_json(), float(scale), seed)
        with _SENSORS_LOCK:
            hit = _SENSORS.pop(key, None)
            if hit is None:
                pw, ph = (p * 1e-3 for p in camera_spec.pixel_size_mm)
                hit = cls(spec=camera_spec.sensor, camera=Camera.from_spec(camera_spec, scale),
                          pixel_area_m2=pw * ph,
                          pattern_seed=_camera_seed(camera_spec) if seed is None else int(seed))
            _SENSORS[key] = hit                         # most recently used last
            while len(_SENSORS) > MAX_CACHED_SENSORS:
                _SENSORS.pop(next(iter(_SENSORS)))
        return hit

    @property
    def shape(self) -> tuple[int, int]:
        return (self.camera.height, self.camera.width)

    @property
    def max_dn(self) -> int:
        return (1 << self.spec.bit_depth) - 1

    @property
    def saturation_dn(self) -> int:
        """Raw DN of a pixel at full well (or the ADC's top, whichever comes first)."""
        s = self.spec
        return int(min(self.max_dn, math.floor(s.full_well_e * s.gain_dn_per_e + s.black_level_dn + 0.5)))

    @property
    def electrons_per_radiance(self) -> float:
        """Mean photo-electrons per (W m⁻² sr⁻¹) for an on-axis pixel (no PRNU)."""
        s = self.spec
        return (math.pi / (4 * s.f_number ** 2) * self.pixel_area_m2 * s.exposure_s
                / PHOTON_ENERGY_J * s.quantum_efficiency)

    @property
    def falloff(self) -> np.ndarray:
        """cos⁴ θ per pixel, (H, W) float32 (θ through the exact inverse lens model; float32's
        resolution is far below the 1e-5 error of the interpolation that makes large maps)."""
        if "falloff" not in self._cache:
            self._cache["falloff"] = _falloff(self.camera)
        return self._cache["falloff"]

    @property
    def prnu_map(self) -> np.ndarray:
        """1 + PRNU: the fixed per-pixel gain (seeded by the camera)."""
        if "prnu" not in self._cache:
            self._cache["prnu"] = 1.0 + self.spec.prnu * _pattern(self.pattern_seed, "prnu", self.shape)
        return self._cache["prnu"]

    @property
    def dsnu_map(self) -> np.ndarray:
        """DSNU: the fixed per-pixel dark offset in e⁻ (seeded by the camera)."""
        if "dsnu" not in self._cache:
            self._cache["dsnu"] = self.spec.dsnu_e * _pattern(self.pattern_seed, "dsnu", self.shape)
        return self._cache["dsnu"]

    # ------------------------------------------------------------------------------- capture
    @property
    def electron_map(self) -> np.ndarray:
        """Mean e⁻ per (W m⁻² sr⁻¹) per pixel, PRNU and cos⁴θ included: (H, W) float32."""
        if "emap" not in self._cache:
            self._cache["emap"] = np.maximum(self.electrons_per_radiance * self.falloff
                                             * self.prnu_map, 0.0).astype(np.float32, copy=False)
        return self._cache["emap"]

    def jit_maps(self):
        """The electron and DSNU maps as flat Dr.Jit arrays (for :mod:`.sensor_kernel`), once."""
        with sensor_kernel.JIT_LOCK:          # the frames of a pose run in threads
            if "jit_maps" not in self._cache:
                self._cache["jit_maps"] = (sensor_kernel.to_jit(self.electron_map),
                                           sensor_kernel.to_jit(self.dsnu_map))
        return self._cache["jit_maps"]

    def capture_raw(self, radiance_hw: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The raw frame (EMVA 1288 stages 1–5), uint16 DN.

        Shot noise and dark current are one Poisson draw of their summed mean (exact:
        independent Poisson counts add), drawn exactly below :data:`NORMAL_MIN_E` e⁻ and as the
        normal approximation N(μ, μ) above it (skew 1/√μ ≤ 0.045), where it merges with the read
        noise into one draw.  Computed by the fused Dr.Jit kernel of :mod:`.sensor_kernel` (its
        draws keyed by one 64-bit number from ``rng``), or where Dr.Jit's LLVM backend is
        unavailable by the numpy chain (:meth:`_capture_raw_numpy`).
        """
        L = np.asarray(radiance_hw, dtype=np.float32)
        if L.shape != self.shape:
            raise ValueError(f"radiance has shape {L.shape}, the sensor is {self.shape} (H, W)")
        if not sensor_kernel.available():
            return self._capture_raw_numpy(L, rng)
        s = self.spec
        key = int(rng.integers(0, 1 << 63))
        emap, dsnu = self.jit_maps()
        dn = sensor_kernel.expose(L, emap, dsnu, key, s, self.max_dn)
        top = int(dn.max())
        if top == sensor_kernel.BAD_DN:
            raise ValueError("radiance must be finite and non-negative")
        out = dn.astype(np.uint16).reshape(self.shape)
        # a pixel at full well reads saturation_dn (or one less, float32 rounding): its lines may
        # hold excess charge; their electrons are drawn again (the same draws) and bloomed
        if s.blooming and top >= self.saturation_dn - 1:
            axis = 0 if s.readout == "rows" else 1
            H, W = self.shape
            lines = np.flatnonzero((out >= self.saturation_dn - 1).any(axis=axis))
            pix = (np.arange(H)[:, None] * W + lines[None, :] if axis == 0
                   else lines[:, None] * W + np.arange(W)[None, :])
            e = sensor_kernel.expose(L.reshape(-1)[pix], self.electron_map.reshape(-1)[pix],
                                     self.dsnu_map.reshape(-1)[pix], key, s, self.max_dn,
                                     index=pix.reshape(-1), electrons=True).reshape(pix.shape)
            q = self._quantise(bloom(e.astype(np.float64), s.full_well_e, axis).astype(np.float32))
            if axis == 0:
                out[:, lines] = q
            else:
                out[lines, :] = q
        return out

    def _quantise(self, e: np.ndarray) -> np.ndarray:
        """Electrons (float32, modified in place) → uint16 DN: full-well clip, gain, black level,
        rounding, the ADC's range."""
        s = self.spec
        np.minimum(e, np.float32(s.full_well_e), out=e)
        e *= np.float32(s.gain_dn_per_e)
        e += np.float32(s.black_level_dn + 0.5)
        np.floor(e, out=e)
        np.clip(e, 0, self.max_dn, out=e)
        return e.astype(np.uint16)

    def _capture_raw_numpy(self, L: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """:meth:`capture_raw` in numpy, float32 (the fallback without Dr.Jit's LLVM backend):
        the Poisson count by :func:`poisson_small` (inversion, then numpy's Poisson) below
        :data:`NORMAL_MIN_E`."""
        lo, hi = L.min(), L.max()
        if not (lo >= 0 and np.isfinite(hi)):
            raise ValueError("radiance must be finite and non-negative")
        e = self._electrons_numpy(L.reshape(-1), self.electron_map.reshape(-1), rng).reshape(self.shape)
        e += self.dsnu_map
        return self._bloom_quantise(e)

    def _electrons_numpy(self, flat_L: np.ndarray, flat_emap: np.ndarray,
                         rng: np.random.Generator) -> np.ndarray:
        """Photo-electrons, dark current and read noise (no DSNU) of flat float32 pixels, numpy."""
        s = self.spec
        mu = np.multiply(flat_L, flat_emap, dtype=np.float32)
        dark_mu = s.dark_current_e_per_s * s.exposure_s
        if dark_mu > 0:
            mu += np.float32(dark_mu)
        flat = mu
        e = poisson_small(flat, rng, NORMAL_MIN_E)          # 0 where μ >= NORMAL_MIN_E
        big = np.flatnonzero(flat >= NORMAL_MIN_E)
        r2 = np.float32(s.read_noise_e ** 2)
        if s.read_noise_e > 0 or big.size:
            z = rng.standard_normal(flat.shape, dtype=np.float32)
            if big.size:
                mb = flat[big]
                zb = z[big]
            z *= np.float32(s.read_noise_e)
            if big.size:
                z[big] = zb * np.sqrt(mb + r2)
                e[big] = mb
            e += z
        return e

    def _bloom_quantise(self, e: np.ndarray) -> np.ndarray:
        """Charge (float32, (h, w), noise and DSNU in) → DN: blooming where it overflows, then
        :meth:`_quantise`."""
        s = self.spec
        if s.blooming and e.max() > s.full_well_e:
            e = bloom(e.astype(np.float64), s.full_well_e,
                      axis=0 if s.readout == "rows" else 1).astype(np.float32)
        return self._quantise(e)

    # ------------------------------------------------------------------- windows of a frame
    def capture_raw_windows(self, radiance: list[np.ndarray], origins: list[tuple[int, int]],
                            rng: np.random.Generator) -> list[np.ndarray]:
        """The raw DN of windows of a frame: ``radiance[j]`` (h, w) is the frame's radiance in the
        window whose top-left pixel is ``origins[j]`` = (row, column).  For repeated exposures of
        a few pixels (the centroid noise of each LED's blob) without the cost of a whole frame.

        The windows take one key from ``rng``, as :meth:`capture_raw` does, and every pixel keeps
        its fixed pattern (PRNU, DSNU) and, with the fused kernel, its own draws: the windows hold
        exactly the pixels that :meth:`capture_raw` with the same generator gives there.  Blooming
        stays inside a window (identical where the window holds the whole streak, which spreads at
        most ``BLOOM_STEPS`` px).  The numpy chain draws the windows' noise afresh (the same
        statistics, other draws than its whole frame would have).
        """
        H, W = self.shape
        Ls, idx = [], []
        for L, (y0, x0) in zip(radiance, origins):
            L = np.asarray(L, dtype=np.float32)
            h, w = L.shape
            if not (0 <= y0 and 0 <= x0 and y0 + h <= H and x0 + w <= W):
                raise ValueError(f"window {h}x{w} at row {y0}, column {x0} leaves the {H}x{W} frame")
            Ls.append(L)
            idx.append(((np.arange(y0, y0 + h) * W)[:, None] + np.arange(x0, x0 + w)[None, :]).ravel())
        if not Ls:
            return []
        flat_L, pix = np.concatenate([L.ravel() for L in Ls]), np.concatenate(idx)
        if not (flat_L.min() >= 0 and np.isfinite(flat_L.max())):
            raise ValueError("radiance must be finite and non-negative")
        emap, dsnu = self.electron_map.reshape(-1)[pix], self.dsnu_map.reshape(-1)[pix]
        cuts = np.cumsum([L.size for L in Ls])[:-1]
        if not sensor_kernel.available():
            e = self._electrons_numpy(flat_L, emap, rng) + dsnu
            return [self._bloom_quantise(q.reshape(L.shape)) for q, L in zip(np.split(e, cuts), Ls)]
        s = self.spec
        key = int(rng.integers(0, 1 << 63))
        dn = sensor_kernel.expose(flat_L, emap, dsnu, key, s, self.max_dn, index=pix)
        out = []
        for j, (q, L, lo) in enumerate(zip(np.split(dn, cuts), Ls, np.r_[0, cuts])):
            q = q.astype(np.uint16).reshape(L.shape)
            if s.blooming and int(q.max()) >= self.saturation_dn - 1:
                # as capture_raw: the lines holding a pixel at full well, from their charge
                part = slice(lo, lo + L.size)
                e = sensor_kernel.expose(L.reshape(-1), emap[part], dsnu[part], key, s, self.max_dn,
                                         index=idx[j], electrons=True).reshape(L.shape)
                axis = 0 if s.readout == "rows" else 1
                lines = np.flatnonzero((q >= self.saturation_dn - 1).any(axis=axis))
                b = self._quantise(bloom(e.astype(np.float64), s.full_well_e, axis).astype(np.float32))
                if axis == 0:
                    q[:, lines] = b[:, lines]
                else:
                    q[lines, :] = b[lines, :]
            out.append(q)
        return out

    def mean_windows(self, radiance: list[np.ndarray], origins: list[tuple[int, int]]
                     ) -> list[tuple[np.ndarray, np.ndarray]]:
        """(mean raw DN, its variance in DN²) of each window's pixels over the noise draws: the
        noise-free exposure (charge μ = L·electron map + dark current + DSNU, blooming and the
        full-well clip applied to μ, the gain and black level without rounding) and the
        variance of one exposure there: gain² (μ − DSNU + read noise²) + 1/12 (the rounding),
        zero where the pixel is clipped (a clipped pixel reads the same in every exposure).
        The linearised centroid noise of :mod:`benchmark.detect.noise_table` is built on these."""
        s = self.spec
        H, W = self.shape
        k = np.float32(s.gain_dn_per_e)
        dark = np.float32(s.dark_current_e_per_s * s.exposure_s)
        out = []
        for L, (y0, x0) in zip(radiance, origins):
            L = np.asarray(L, dtype=np.float32)
            h, w = L.shape
            if not (0 <= y0 and 0 <= x0 and y0 + h <= H and x0 + w <= W):
                raise ValueError(f"window {h}x{w} at row {y0}, column {x0} leaves the {H}x{W} frame")
            box = (slice(y0, y0 + h), slice(x0, x0 + w))
            shot = L * self.electron_map[box] + dark
            e = shot + self.dsnu_map[box]
            if s.blooming and e.max() > s.full_well_e:
                e = bloom(e.astype(np.float64), s.full_well_e,
                          axis=0 if s.readout == "rows" else 1).astype(np.float32)
            clipped = e >= s.full_well_e
            dn = np.minimum(e, np.float32(s.full_well_e)) * k + np.float32(s.black_level_dn)
            clipped |= dn >= self.max_dn
            dn = np.clip(dn, 0, self.max_dn)
            var = k * k * (np.maximum(shot, 0) + np.float32(s.read_noise_e ** 2)) + np.float32(1 / 12)
            out.append((dn, np.where(clipped, 0.0, var)))
        return out

    def capture_windows(self, radiance: list[np.ndarray], origins: list[tuple[int, int]],
                        rng: np.random.Generator) -> list[np.ndarray]:
        """:meth:`capture_raw_windows` through the ISP, window by window (as :meth:`capture`; a
        Bayer mosaic keeps its phase only for windows at even rows and columns)."""
        raws = self.capture_raw_windows(radiance, origins, rng)
        return [self.isp(r) for r in raws] if needs_isp(self.spec) else raws

    def isp(self, raw: np.ndarray) -> np.ndarray:
        """Phone ISP on a raw frame: → (H, W) or (H, W, 3) uint16 (png16) or uint8 (jpeg)."""
        s = self.spec
        white = float(self.saturation_dn)
        black = float(s.black_level_dn)
        x = (raw.astype(np.float32) - black) / max(white - black, 1.0)
        x = np.clip(x, 0.0, 1.0)
        if s.bayer:
            mosaic = np.round(x * 65535.0).astype(np.uint16)
            rgb = cv2.cvtColor(mosaic, cv2.COLOR_BayerRGGB2RGB).astype(np.float32) / 65535.0
            x = rgb * np.asarray(s.white_balance, dtype=np.float32)[None, None, :]
        elif tuple(s.white_balance) != (1.0, 1.0, 1.0):
            x = x * float(s.white_balance[1])           # a monochrome sensor: green's gain
        x = np.clip(x, 0.0, 1.0)
        if s.gamma != 1.0:
            x = np.power(x, 1.0 / s.gamma, dtype=np.float32)
        if s.output == "jpeg":
            return np.round(x * 255.0).astype(np.uint8)
        return np.round(x * self.max_dn).astype(np.uint16)

    def capture(self, radiance_hw: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Radiance (H, W) in W m⁻² sr⁻¹ → the camera's output image in DN (see the module doc)."""
        raw = self.capture_raw(radiance_hw, rng)
        return self.isp(raw) if needs_isp(self.spec) else raw


_FALLOFF_CACHE: dict = {}
_PATTERN_CACHE: dict = {}
FALLOFF_STEP = 16     # cos⁴θ is smooth: exact on a coarse grid, bilinear in between


POISSON_INVERSION_MAX = 8.0   # below this mean, Poisson by vectorised inversion


def poisson_small(mu: np.ndarray, rng: np.random.Generator, upper: float) -> np.ndarray:
    """Poisson(mu) as float32 for the entries of the 1-D float32 ``mu`` below ``upper`` (0 for the
    others): by vectorised inversion (one uniform per entry, the search carried on only by the
    entries still above the CDF) below :data:`POISSON_INVERSION_MAX`, numpy's Poisson between."""
    n = mu.size
    out = np.zeros(n, dtype=np.float32)
    u = rng.random(n, dtype=np.float32)
    inv = mu < np.float32(POISSON_INVERSION_MAX)
    p = np.exp(-mu)                                        # P(X = 0)
    idx = np.flatnonzero(inv & (u > p))                    # entries with X >= 1
    if idx.size:
        m, uu, pk = mu[idx], u[idx], p[idx]
        F, cnt = pk.copy(), np.ones(idx.size, dtype=np.float32)
        k, live, levels = 1, idx.size, []
        while True:          # X = min{k : u <= F_k}; F grows, so a finished entry stays finished
            pk *= m
            pk *= np.float32(1.0 / k)
            F += pk
            go = uu > F
            n = int(np.count_nonzero(go))
            if n == 0 or k >= 200:         # (float32 CDF: a tail under 1e-7 ends the search)
                break
            cnt += go
            k += 1
            if 16 * n < live:              # carry on with the entries still searching
                sel = np.flatnonzero(go)
                levels.append((cnt, sel))
                m, uu, pk, F, cnt = m[sel], uu[sel], pk[sel], F[sel], cnt[sel]
                live = n
        for parent, sel in reversed(levels):
            parent[sel] = cnt
            cnt = parent
        out[idx] = cnt
    mid = np.flatnonzero(~inv & (mu < np.float32(upper)))
    if mid.size:
        out[mid] = rng.poisson(mu[mid].astype(np.float64))
    return out


def _falloff(cam: Camera) -> np.ndarray:
    key = (cam.K.tobytes(), cam.dist.tobytes(), cam.width, cam.height)
    hit = _FALLOFF_CACHE.get(key)
    if hit is not None:
        return hit
    W, H = cam.width, cam.height
    # bilinear error ≈ (step / f)² / 2 relative: keep it below 1e-5
    st = int(min(FALLOFF_STEP, np.floor(0.0045 * min(cam.fx, cam.fy))))
    if not np.any(cam.dist):
        # no distortion: cos⁴θ = 1 / (1 + x² + y²)², exact, from the normalised coordinates of
        # the rows and columns (a fisheye-wide camera such as paper-sim's table one would need a
        # 2-pixel grid below: 1.5 s instead of ~0.05)
        y = ((np.arange(H) - cam.cy) / cam.fy).astype(np.float32)[:, None]
        x = ((np.arange(W) - cam.cx) / cam.fx).astype(np.float32)[None, :] - np.float32(cam.K[0, 1] / cam.fx) * y
        out = x * x + y * y
        out += 1
        np.square(out, out=out)
        np.reciprocal(out, out=out)
    elif st <= 1 or W * H <= 250_000:
        out = (cam.field_cos().astype(np.float64) ** 4).astype(np.float32)
    else:
        gx = np.arange(-1, (W - 1) // st + 3) * float(st)
        gy = np.arange(-1, (H - 1) // st + 3) * float(st)
        u, v = np.meshgrid(gx, gy)
        xn = cam.undistort_normalized(np.stack([u, v], axis=-1))
        coarse = (1.0 / (1.0 + (xn ** 2).sum(-1))) ** 2                  # cos⁴ = 1/(1+r²)²
        # separable bilinear weights (exact grid nodes; the error is O(step² θ'')): down the
        # rows at the coarse width in float64 first, then across in float32 (two full-frame
        # passes, not a dozen in float64: ~0.2 s of a 12.8 MP render's set-up instead of 1.5)
        fx = np.arange(W) / st + 1.0
        fy = np.arange(H) / st + 1.0
        ix, iy = np.floor(fx).astype(np.intp), np.floor(fy).astype(np.intp)
        tx, ty = (fx - ix).astype(np.float32)[None, :], (fy - iy)[:, None]
        rows = (coarse[iy] * (1 - ty) + coarse[iy + 1] * ty).astype(np.float32)   # (H, coarse W)
        out = np.take(rows, ix, axis=1)
        out *= 1 - tx
        out += np.take(rows, ix + 1, axis=1) * tx
    if len(_FALLOFF_CACHE) >= 4:
        _FALLOFF_CACHE.pop(next(iter(_FALLOFF_CACHE)))
    _FALLOFF_CACHE[key] = out
    return out


def _pattern(seed: int, what: str, shape: tuple[int, int]) -> np.ndarray:
    """A fixed standard-normal map per (camera seed, purpose, shape); float32 storage."""
    key = (seed, what, tuple(shape))
    hit = _PATTERN_CACHE.get(key)
    if hit is None:
        hit = scene_rng(seed, what, tuple(shape)).standard_normal(shape, dtype=np.float32)
        if len(_PATTERN_CACHE) >= 8:
            _PATTERN_CACHE.pop(next(iter(_PATTERN_CACHE)))
        _PATTERN_CACHE[key] = hit
    return hit


def bloom(e: np.ndarray, full_well: float, axis: int) -> np.ndarray:
    """Spread charge above the full well to the neighbours along ``axis`` (leaky; see module doc)."""
    over = e > full_well
    if not over.any():
        return e
    e = np.array(e, dtype=np.float64, copy=True)
    # only the lines (columns for axis 0) that hold excess charge take part
    other = 1 - axis
    lines = np.nonzero(over.any(axis=axis))[0]
    sub = np.take(e, lines, axis=other)
    for _ in range(BLOOM_STEPS):
        ex = np.maximum(sub - full_well, 0.0)
        if not ex.any():
            break
        sub = sub - ex
        share = BLOOM_SHARE * ex
        if axis == 0:
            sub[1:] += share[:-1]
            sub[:-1] += share[1:]
        else:
            sub[:, 1:] += share[:, :-1]
            sub[:, :-1] += share[:, 1:]
    if axis == 0:
        e[:, lines] = sub
    else:
        e[lines, :] = sub
    return e


# ------------------------------------------------------------------------- rolling shutter
def frame_start_time(rng: np.random.Generator) -> float:
    """The frame's start time t0 (s): uniform over one second, far longer than any LED period."""
    return float(rng.uniform(0.0, 1.0))


def _get(obj: Any, name: str) -> Any:
    return obj[name] if isinstance(obj, Mapping) else getattr(obj, name)


def compose(layers: Any, active_leds: Iterable[int], scene, frame_key: Any = None,
            rng: np.random.Generator | None = None, *, t0: float | None = None,
            return_weights: bool = False):
    """One frame's radiance: ``ambient + Σ_k w_k(line) · lamp_k + Σ_i w_i(line) · layer_i`` over
    the active LEDs and the flickering lamps of ``room.ambient`` (``layers.lamps``, each weighted
    by its waveform, :func:`benchmark.world.occ.lamp_waveform`).

    ``layers``: anything with ``ambient`` (H, W) and ``leds`` {led_id: (H, W)} (``PoseLayers`` or a
    mapping).  Inactive LEDs contribute nothing, not even reflections.  With rolling shutter, line s
    (a row, or a column for ``readout: columns``) is exposed over
    ``[t0 + s·line_time, t0 + s·line_time + exposure]`` and ``w_i`` is LED i's waveform mean over it
    (:mod:`benchmark.world.occ`); ``line_time`` is the camera's ``row_time_s`` at the layers' resolution.
    ``t0`` is drawn from ``rng`` (or, when ``rng`` is None, from the scene seed and ``frame_key``).
    With ``return_weights`` it returns ``(radiance, {led_id: w}, t0)``.
    """
    ambient = np.asarray(_get(layers, "ambient"), dtype=np.float32)
    led_layers = _get(layers, "leds")
    H, W = ambient.shape
    cam = scene.camera
    s = cam.sensor
    w0, h0 = cam.resolution_px
    if s.readout == "rows":
        n_lines, line_time = H, s.row_time_s * h0 / H
    else:
        n_lines, line_time = W, s.row_time_s * w0 / W
    if t0 is None:
        g = rng if rng is not None else scene_rng(scene.seed, "frame-t0", frame_key)
        t0 = frame_start_time(g)
    active = [int(i) for i in active_leds]
    waves = led_waveforms(scene.leds.modulation, active, scene.seed)
    lamps = (layers.get("lamps") if isinstance(layers, Mapping) else getattr(layers, "lamps", None))
    for k, lay in (lamps or {}).items():     # a mains lamp: its layer weighted per line like an LED's
        # (a lamp the scene calls steady, e.g. layers re-composed without flicker: at its mean)
        wave = lamp_waveform(scene.room.ambients[k][1], scene.seed, k) or Constant(1.0)
        lw = line_weights(wave, n_lines, t0, line_time, s.exposure_s).astype(np.float32)
        ambient = ambient + lay * (lw[:, None] if s.readout == "rows" else lw[None, :])
    weights = {}
    # sparse layers (benchmark.render.LedLayers) are summed without being made dense
    sparse = hasattr(led_layers, "weighted_sum")
    out = None if sparse else ambient.astype(np.float32, copy=True)
    for i in active:
        if i not in led_layers:
            raise KeyError(f"no layer for active LED {i}")
        lay = None if sparse else np.asarray(led_layers[i], dtype=np.float32)
        shape = tuple(led_layers.shape_of(i)) if sparse else lay.shape
        if shape != (H, W):
            raise ValueError(f"layer of LED {i} has shape {shape}, ambient {(H, W)}")
        w = line_weights(waves[i], n_lines, t0, line_time, s.exposure_s).astype(np.float32)
        weights[i] = w
        if not sparse:
            out += lay * (w[:, None] if s.readout == "rows" else w[None, :])
    if sparse:
        out = led_layers.weighted_sum(weights, 0 if s.readout == "rows" else 1, (H, W))
        has_ambient = (layers.get("has_ambient", True) if isinstance(layers, Mapping)
                       else getattr(layers, "has_ambient", True))
        if has_ambient or lamps:     # (a render without an ambient light has a zero layer)
            out += ambient
    return (out, weights, t0) if return_weights else out


# ------------------------------------------------------------------------------ calibration
def photometric_calibration(camera_spec: CameraSpec, scale: float = 1.0) -> dict:
    """How output values relate to radiance: the camera used as a photometer.

    Contract (mean values, below saturation, no modulation):

    * a pixel that sees radiance ``L`` (W m⁻² sr⁻¹) at field angle θ reads, in the *linear* domain,
      ``black_level_dn + dn_per_radiance · L · cos⁴θ`` (± PRNU);
    * the background-subtracted sum of a small source's blob (a detection's ``flux``) is
      ``flux_per_intensity · I · cos θ / d²`` with ``I`` its radiant intensity towards the camera
      (W sr⁻¹; a Lambertian disk of radiance L and area A seen at emission angle φ has I = L A cos φ)
      and d its distance (m); this is ``dn_per_radiance · fx · fy``, scale included;
    * ``linear`` is False when the output went through a gamma curve; then first linearise:
      ``lin = black_level_dn + (white_dn − black_level_dn) · (out / out_max) ** gamma``.
      Output values above ``saturation_dn`` (linear) are clipped.
    * A modulated LED's blob is dimmer by its waveform's mean over the lines it covers (its duty).

    ``dn_per_radiance`` is per camera-file pixel, so it does not change with ``scale``; the blob of
    a source covers ``scale²`` times as many pixels, which ``flux_per_intensity`` includes.
    """
    sen = Sensor.from_spec(camera_spec, scale)
    s = sen.spec
    e_per_L = sen.electrons_per_radiance
    out_scale = 1.0
    isp = needs_isp(s)
    if isp:
        out_max = 255 if s.output == "jpeg" else sen.max_dn
        out_scale = out_max / max(sen.saturation_dn - s.black_level_dn, 1.0) * float(s.white_balance[1])
    dn_per_L = e_per_L * s.gain_dn_per_e * (out_scale if isp and s.gamma == 1.0 else 1.0)
    black = 0.0 if isp else float(s.black_level_dn)
    cam = sen.camera
    return {
        "dn_per_radiance": float(dn_per_L),
        "flux_per_intensity": float(dn_per_L * cam.fx * cam.fy),
        "electrons_per_radiance": float(e_per_L),
        "gain_dn_per_e": float(s.gain_dn_per_e),
        "black_level_dn": black,
        "saturation_dn": float(255 if isp and s.output == "jpeg" else
                               (sen.max_dn if isp else sen.saturation_dn)),
        "linear": bool(s.gamma == 1.0),
        "gamma": float(s.gamma),
        "white_dn": float(sen.saturation_dn),
        "raw_black_level_dn": float(s.black_level_dn),
        "out_max": float(255 if s.output == "jpeg" else sen.max_dn),
        "exposure_s": float(s.exposure_s),
        "f_number": float(s.f_number),
        "pixel_area_m2": float(sen.pixel_area_m2),
        "photon_energy_j": float(PHOTON_ENERGY_J),
    }


# ---------------------------------------------------------------------------------- encoding
def encode(dn: np.ndarray, sensor_spec: SensorSpec) -> bytes:
    """The image file's bytes: 16-bit PNG (``png16``, :func:`png_bytes`) or baseline JPEG at
    ``jpeg_quality``."""
    img = np.asarray(dn)
    if sensor_spec.output != "jpeg":
        return png_bytes(img.astype(np.uint16, copy=False))
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(sensor_spec.jpeg_quality),
                                         cv2.IMWRITE_JPEG_OPTIMIZE, 0])
    if not ok:
        raise ValueError("OpenCV could not encode the image")
    return buf.tobytes()


PNG_DEFLATE_LEVEL = 1


def png_bytes(img: np.ndarray) -> bytes:
    """A (H, W) grey or (H, W, 3) RGB uint8/uint16 image as a PNG file: no row filter, one IDAT
    chunk compressed by Intel's ISA-L (``isal``) at level :data:`PNG_DEFLATE_LEVEL`.

    Why ISA-L: on a noisy 12.8 MP 16-bit frame its level 1 is the fastest deflate at a near-best
    size (measured: ISA-L 54 ms, 4.4 MB; libdeflate level 1 84 ms, 3.9 MB; zlib level 1, as
    OpenCV writes PNGs, 168 ms, 4.3 MB; zlib-ng level 1 72 ms, 7.7 MB).  It releases the GIL
    (two frames deflate in two threads in about the time of one), so the frames of a pose overlap
    in threads.  (Row filters do not pay on sensor noise.)  Deterministic: same pixels, same bytes."""
    from isal import isal_zlib

    img = np.asarray(img)
    if img.dtype not in (np.uint8, np.uint16) or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise ValueError(f"PNG: expected (H, W) or (H, W, 3) uint8/uint16, got {img.shape} {img.dtype}")
    H, W = img.shape[:2]
    row = img.reshape(H, -1)
    raw = np.empty((H, 1 + row.shape[1] * img.itemsize), dtype=np.uint8)
    raw[:, 0] = 0                                   # filter type 0 (none) on every row
    raw[:, 1:].view(">u2" if img.itemsize == 2 else np.uint8)[:] = row   # PNG is big-endian
    idat = isal_zlib.compress(raw, PNG_DEFLATE_LEVEL)              # zlib stream

    def chunk(kind: bytes, data: bytes) -> list[bytes]:
        # (parts, joined once below: the IDAT is megabytes; ISA-L's CRC is 5x zlib's)
        return [len(data).to_bytes(4, "big"), kind, data,
                isal_zlib.crc32(data, isal_zlib.crc32(kind)).to_bytes(4, "big")]

    ihdr = (W.to_bytes(4, "big") + H.to_bytes(4, "big")
            + bytes([8 * img.itemsize, 0 if img.ndim == 2 else 2, 0, 0, 0]))
    return b"".join([b"\x89PNG\r\n\x1a\n", *chunk(b"IHDR", ihdr), *chunk(b"IDAT", idat),
                     *chunk(b"IEND", b"")])


def decode(data: bytes | bytearray | str | Path, name: str = "<bytes>") -> np.ndarray:
    """An image file (path or bytes) → (H, W) or (H, W, 3) RGB array, its own dtype; a file that
    cannot be read or decoded is a DetectError naming it (bytes: as ``name``)."""
    if isinstance(data, (str, Path)):
        name = str(data)
        try:
            data = Path(data).read_bytes()
        except OSError as exc:
            raise DetectError(f"{name}: cannot read image: {exc.strerror or exc}") from None
    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    except cv2.error as exc:        # e.g. more pixels than CV_IO_MAX_IMAGE_PIXELS
        raise DetectError(f"{name}: not a readable image (OpenCV: {str(exc).strip().splitlines()[-1]})") from None
    if img is None:
        raise DetectError(f"{name}: not a readable image (PNG or JPEG expected)")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        if np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 1], img[..., 2]):
            img = np.ascontiguousarray(img[..., 0])
    return img
