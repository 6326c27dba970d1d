"""The pinhole + Brown–Conrady camera, exactly OpenCV's model and pixel convention.

Pixels: the centre of the top-left pixel is (0, 0) (OpenCV).  Camera frame: x right, y down,
z along the optical axis.  A pose is the camera centre ``C`` (world) and ``R_wc`` (camera to world),
so a world point X has camera coordinates ``R_wc.T @ (X - C)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


@dataclass(frozen=True, eq=False)
class Camera:
    K: np.ndarray                      # (3, 3)
    dist: np.ndarray                   # (5,) k1 k2 p1 p2 k3
    width: int
    height: int
    row_time_s: float = 0.0
    name: str = ""
    pixel_size_m: tuple[float, float] = field(default=(0.0, 0.0))

    # ------------------------------------------------------------------ construction / storage
    @classmethod
    def from_spec(cls, spec, scale: float = 1.0) -> "Camera":
        """From a :class:`benchmark.scene.CameraSpec`; ``scale`` resizes the image consistently.

        Resizing by s maps OpenCV pixel coordinates as ``u' = (u + 0.5) s - 0.5`` (pixel edges,
        not centres, scale), so fx scales by s and cx by the same affine map.  The per-axis factor
        is taken from the rounded resolution so that the image edges stay exact.
        """
        w0, h0 = spec.resolution_px
        w, h = max(1, round(w0 * scale)), max(1, round(h0 * scale))
        sx, sy = w / w0, h / h0
        pw, ph = (p * 1e-3 for p in spec.pixel_size_mm)
        f = spec.focal_length_mm * 1e-3
        cx0, cy0 = spec.principal_point_px if spec.principal_point_px is not None else ((w0 - 1) / 2, (h0 - 1) / 2)
        K = scaled_intrinsics(np.array([[f / pw, 0.0, cx0], [0.0, f / ph, cy0], [0.0, 0.0, 1.0]]), sx, sy)
        row_time = spec.sensor.row_time_s / (sy if spec.sensor.readout == "rows" else sx)
        return cls(K=K, dist=spec.distortion.as_array(), width=w, height=h, row_time_s=row_time,
                   name=spec.name, pixel_size_m=(pw / sx, ph / sy))

    def to_json(self) -> dict:
        return {"K": self.K.tolist(), "distortion": self.dist.tolist(),
                "resolution_px": [self.width, self.height], "row_time_s": self.row_time_s,
                "name": self.name, "pixel_size_m": list(self.pixel_size_m)}

    @classmethod
    def from_json(cls, d: dict) -> "Camera":
        K = np.asarray(d["K"], dtype=float)
        dist = np.zeros(5)
        dd = np.asarray(d.get("distortion", []), dtype=float).ravel()
        dist[: min(5, dd.size)] = dd[:5]
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError("K must be a 3x3 matrix of finite numbers with positive focal lengths")
        w, h = (int(x) for x in d["resolution_px"])
        return cls(K=K, dist=dist, width=w, height=h, row_time_s=float(d.get("row_time_s", 0.0)),
                   name=str(d.get("name", "")), pixel_size_m=tuple(d.get("pixel_size_m", (0.0, 0.0))))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    # ------------------------------------------------------------------------------- projection
    @cached_property
    def dist5(self) -> np.ndarray:
        """The distortion as exactly five float64 coefficients k1 k2 p1 p2 k3 (missing ones 0)."""
        d = np.zeros(5)
        dd = np.asarray(self.dist, dtype=float).ravel()[:5]
        d[: dd.size] = dd
        return d

    @cached_property
    def _lens(self) -> tuple[float, float, float, float, float] | None:
        """The distortion coefficients as floats, or None for a distortion-free lens (the
        projection's hot path then skips the polynomial)."""
        return tuple(float(c) for c in self.dist5) if np.any(self.dist5) else None

    def distort(self, xn: np.ndarray) -> np.ndarray:
        """Normalised undistorted (x, y) → normalised distorted (x_d, y_d)."""
        if self._lens is None:
            return np.array(xn, dtype=float)
        k1, k2, p1, p2, k3 = self._lens
        x, y = xn[..., 0], xn[..., 1]
        xy = x * y
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        out = np.empty(np.shape(xn))
        out[..., 0] = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x)
        out[..., 1] = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy
        return out

    def _distort_jacobian(self, xn: np.ndarray) -> np.ndarray:
        """d(x_d, y_d) / d(x, y), shape (..., 2, 2)."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)           # d radial / d r2
        J = np.empty(xn.shape[:-1] + (2, 2))
        J[..., 0, 0] = radial + x * drad * 2 * x + 2 * p1 * y + 6 * p2 * x
        J[..., 0, 1] = x * drad * 2 * y + 2 * p1 * x + 2 * p2 * y
        J[..., 1, 0] = y * drad * 2 * x + 2 * p1 * x + 2 * p2 * y
        J[..., 1, 1] = radial + y * drad * 2 * y + 6 * p1 * y + 2 * p2 * x
        return J

    def to_pixels(self, xd: np.ndarray) -> np.ndarray:
        return xd @ self.K[:2, :2].T + self.K[:2, 2]

    def to_normalized_distorted(self, uv: np.ndarray) -> np.ndarray:
        """Pixels → normalised distorted (x_d, y_d): the inverse of :meth:`to_pixels`."""
        return (np.asarray(uv, dtype=float) - self.K[:2, 2]) @ self._K2_inv_T

    @cached_property
    def _K2_inv_T(self) -> np.ndarray:
        return np.linalg.inv(self.K[:2, :2]).T

    def project_cam(self, Xc: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) → distorted pixels (N, 2) (points must have z > 0)."""
        Xc = np.asarray(Xc, dtype=float)
        xn = Xc[..., :2] / Xc[..., 2:3]
        return self.to_pixels(xn if self._lens is None else self.distort(xn))

    def project(self, Xw: np.ndarray, R_wc: np.ndarray, C: np.ndarray) -> np.ndarray:
        """World points (N, 3) seen from pose (R_wc, C) → distorted pixels (N, 2)."""
        return self.project_cam(world_to_camera(Xw, R_wc, C))

    def projection_jacobian_cam(self, Xc: np.ndarray) -> np.ndarray:
        """d(u, v) / d(X_c), shape (N, 2, 3)."""
        Xc = np.asarray(Xc, dtype=float)
        z = Xc[..., 2]
        xn = Xc[..., :2] / z[..., None]
        dn = np.zeros(Xc.shape[:-1] + (2, 3))
        dn[..., 0, 0] = 1 / z
        dn[..., 1, 1] = 1 / z
        dn[..., 0, 2] = -xn[..., 0] / z
        dn[..., 1, 2] = -xn[..., 1] / z
        A = np.array([[self.fx, self.K[0, 1]], [0.0, self.fy]])
        return A @ self._distort_jacobian(xn) @ dn

    def pose_jacobian(self, Xw: np.ndarray, R_wc: np.ndarray, C: np.ndarray) -> np.ndarray:
        """d(u, v) / d(δθ, δC), shape (N, 2, 6).

        The rotation is perturbed on the right, ``R_wc ← R_wc · exp([δθ]×)``, so that
        ``X_c ← exp(-[δθ]×) X_c`` and ``dX_c/dδθ = [X_c]×``; ``dX_c/dC = -R_wcᵀ``.  Analytic, so
        there is no small-angle loss of the kind ``cv2.Rodrigues`` has near zero.
        """
        Xc = world_to_camera(Xw, R_wc, C)
        Jp = self.projection_jacobian_cam(Xc)
        dth = skew(Xc)
        dC = np.broadcast_to(-np.asarray(R_wc).T, Xc.shape[:-1] + (3, 3))
        return np.concatenate([Jp @ dth, Jp @ dC], axis=-1)

    # ----------------------------------------------------------------------------- undistortion
    def undistort_normalized(self, uv: np.ndarray, iters: int = 30) -> np.ndarray:
        """Distorted pixels (N, 2) → normalised undistorted (x, y), by Newton's method.

        OpenCV's ``undistortPoints`` stops after a fixed number of fixed-point steps and is
        visibly inexact for strong distortion; Newton converges to machine precision.
        """
        target = self.to_normalized_distorted(uv)
        if self._lens is None:
            return target
        x = target.copy()
        for _ in range(iters):
            r = self.distort(x) - target
            J = self._distort_jacobian(x)
            step = np.linalg.solve(J, r[..., None])[..., 0]
            x = x - step
            if np.max(np.abs(step), initial=0.0) < 1e-15:
                break
        return x

    def bearings(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) → unit bearing vectors in the camera frame (N, 3)."""
        xn = self.undistort_normalized(uv)
        b = np.concatenate([xn, np.ones(xn.shape[:-1] + (1,))], axis=-1)
        return b / np.linalg.norm(b, axis=-1, keepdims=True)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        u, v = uv[..., 0], uv[..., 1]
        return ((u >= -0.5 + margin) & (u <= self.width - 0.5 - margin)
                & (v >= -0.5 + margin) & (v <= self.height - 0.5 - margin))

    @cached_property
    def _valid_radius2(self) -> float:
        """Largest r² up to which the radial distortion is monotone (the model is invertible)."""
        k1, k2, p1, p2, k3 = self.dist
        r2 = np.linspace(0, 25, 200001)
        # d/dr of r·radial(r²) = 1 + 3 k1 r² + 5 k2 r⁴ + 7 k3 r⁶
        d = 1 + r2 * (3 * k1 + r2 * (5 * k2 + r2 * 7 * k3))
        bad = np.nonzero(d <= 0)[0]
        return float(r2[bad[0]]) if bad.size else float("inf")

    def sees(self, Xc: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Which camera-frame points are imaged: in front, inside the lens model's valid zone, and
        projecting inside the frame."""
        Xc = np.asarray(Xc, dtype=float)
        front = Xc[..., 2] > 1e-9
        z = np.where(front, Xc[..., 2], 1.0)
        r2 = (Xc[..., 0] ** 2 + Xc[..., 1] ** 2) / z ** 2
        ok = front & (r2 < self._valid_radius2)
        uv = self.project_cam(np.where(ok[..., None], Xc, [0.0, 0.0, 1.0]))
        return ok & self.in_image(uv, margin_px)

    def field_cos(self) -> np.ndarray:
        """cos θ of every pixel's ray against the optical axis, (H, W) float32 (for cos⁴ fall-off)."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        xn = self.undistort_normalized(np.stack([u, v], axis=-1))
        return (1.0 / np.sqrt(1.0 + (xn ** 2).sum(-1))).astype(np.float32)


def scaled_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of the same camera's image resized by (sx, sy).  OpenCV pixel coordinates map as
    ``u' = (u + 0.5) sx − 0.5`` (pixel edges, not centres, scale), so the focal lengths (and skew)
    scale by the factors and the principal point by the same affine map."""
    K = np.asarray(K, dtype=float)
    out = K.copy()
    out[0, :2] = K[0, :2] * sx
    out[1, :2] = K[1, :2] * sy
    out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out


def world_to_camera(Xw: np.ndarray, R_wc: np.ndarray, C: np.ndarray) -> np.ndarray:
    return (np.asarray(Xw, dtype=float) - np.asarray(C, dtype=float)) @ np.asarray(R_wc, dtype=float)


def skew(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S
