"""The typed records that pass between pipeline stages (docs/design.md, "Stages and records")."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np

from benchmark.core.camera import Camera
# LedMap and ImuPrior are records too: benchmark.core.frames defines them, with the poses.
from benchmark.core.frames import ImuPrior, LedMap


@dataclass(frozen=True, eq=False)
class Detections:
    """One row per blob found in an image.  ``led_id`` is −1 where the id is unknown."""

    led_id: np.ndarray       # (N,) int
    u: np.ndarray            # (N,) distorted pixel coordinates (OpenCV convention)
    v: np.ndarray
    area: np.ndarray         # (N,) pixels
    flux: np.ndarray         # (N,) background-subtracted sum of DN over the blob
    saturated: np.ndarray    # (N,) bool: the blob has clipped pixels
    confidence: np.ndarray | None = None     # (N,) id confidence in [0, 1]
    frequency_hz: np.ndarray | None = None   # (N,) decoded frequency, where frequency ids are used
    truncated: np.ndarray | None = None      # (N,) bool: the blob touches the image border (a cut
                                             # LED: its centroid is not its image's); None: unknown
    frequency_sigma_hz: np.ndarray | None = None   # (N,) its 1σ (NaN where the decoder gives none)

    def __len__(self) -> int:
        return len(self.led_id)

    @property
    def uv(self) -> np.ndarray:
        return np.column_stack([self.u, self.v])

    def take(self, idx: np.ndarray) -> "Detections":
        pick = lambda a: None if a is None else np.asarray(a)[idx]  # noqa: E731
        return Detections(self.led_id[idx], self.u[idx], self.v[idx], self.area[idx], self.flux[idx],
                          self.saturated[idx], pick(self.confidence), pick(self.frequency_hz),
                          pick(self.truncated), pick(self.frequency_sigma_hz))

    @classmethod
    def empty(cls) -> "Detections":
        z = np.zeros(0)
        return cls(np.zeros(0, dtype=int), z, z, z, z, np.zeros(0, dtype=bool), z, z, z)

    @classmethod
    def from_points(cls, led_id, uv, flux=None) -> "Detections":
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        n = len(uv)
        flux = np.ones(n) if flux is None else np.asarray(flux, dtype=float)
        return cls(np.asarray(led_id, dtype=int), uv[:, 0], uv[:, 1], np.ones(n), flux,
                   np.zeros(n, dtype=bool), np.ones(n), None)


@dataclass(frozen=True, eq=False)
class Observation:
    """Everything a real phone would know about one frame, nothing more."""

    frame_id: str
    detections: Detections
    camera: Camera
    leds: LedMap
    imu: ImuPrior | None = None
    load_image: Callable[[], np.ndarray] | None = field(default=None, repr=False)
    # Photometric calibration for flux-based solvers (the camera used as a photometer), as written by
    # benchmark.sensor.photometric_calibration; solvers.rss documents the keys it reads
    # (flux_per_intensity; optional modulation_mean, distortion_area_exponent).  None where unknown.
    photometric: Mapping[str, float] | None = None

    @property
    def image(self) -> np.ndarray | None:
        return None if self.load_image is None else self.load_image()


@dataclass(frozen=True, eq=False)
class Estimate:
    position_m: np.ndarray                    # (3,)
    rotation_wc: np.ndarray | None = None     # (3, 3)
    ok: bool = True
    info: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def fail(cls, reason: str, **info: Any) -> "Estimate":
        return cls(np.full(3, np.nan), None, False, {"reason": reason, **info})


@runtime_checkable
class Solver(Protocol):
    name: str

    def solve(self, obs: Observation) -> Estimate: ...
