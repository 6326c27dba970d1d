"""PnP with the IMU's gravity: the maximum-a-posteriori pose in pixels, with a prior on the camera's tilt.

Why: where the LEDs form a small, distant patch, the image alone hardly tells a tilt of the camera
from a sideways shift (both move the patch across the image; only its perspective tells them apart),
and a bearing-only PnP's position error grows along that direction.  A phone's accelerometer measures
gravity in the camera frame (``Observation.imu``, :class:`benchmark.core.frames.ImuPrior`) to about half a
degree, whatever the image; the prior pins the tilt and leaves the image to fix the rest.

The cost, minimised by Levenberg–Marquardt over the 6-DoF pose (the rotation perturbed on the right,
as in :meth:`benchmark.core.camera.Camera.pose_jacobian`)::

    Σ_i |π(X_i; R_wc, C) − u_i|² / σ_px²  +  |Eᵀ g(R_wc)|² / σ_tilt²  [+ wrap(ψ(R_wc) − ψ_imu)² / σ_yaw²]

``π`` is the real camera (distorted pixels), ``g(R_wc) = R_wcᵀ (0, 0, −1)`` the pose's gravity and
``E`` an orthonormal basis of the plane perpendicular to the measured gravity: the prior term is the
tilt error (its sine) in two components, each against the IMU's per-axis σ (``tilt_sigma_rad``).
With Gaussian centroid noise σ_px and the IMU's Gaussian tilt noise this is the negative
log-posterior.  ``pixel_sigma_px`` is σ_px (the observation does not carry it): a larger value
trusts the IMU more.  A σ given as 0 (an exact IMU) is raised to ``min_sigma_deg``.

Yaw: only gravity by default.  A compass indoors is disturbed by steel and wiring by tens of degrees,
far more than its stated σ, so the yaw term is added only when the IMU states ``yaw_sigma_rad`` at
most ``yaw_max_sigma_deg`` (1°; a stated 0 counts as exact); a phone's compass (3° in the scenes) is
left out.  ``info['yaw_prior']`` says which.

Starts, each refined; the lower posterior cost wins (``info['start']``):

* ``'vertical'``, a linear known-vertical PnP.  With the tilt ``R_0`` from the measured gravity, the
  pose is ``R_wc = R_z(ψ) R_0`` and each LED's levelled bearing ``l_i = R_0 b_i`` is parallel to
  ``R_z(ψ)ᵀ X_i + t`` (``t = −R_z(ψ)ᵀ C``): ``l_i × (R_z(ψ)ᵀ X_i + t) = 0`` is linear in
  ``(cos ψ, sin ψ, t)``, two equations per LED for five unknowns.  Three LEDs over-determine it and
  the answer is unique, so there is no P3P root to choose.
* ``'pnp'``: ``pnp_sqpnp``'s bearing-only pose, where it gives one.

At least 3 LEDs, not collinear.  (Two LEDs fix a known-vertical pose too, but the tilt then rests on
the IMU alone and nothing checks it: ``aoa_imu`` serves that case.)  A frame fails without an IMU,
when no start gives a pose with every LED in front, when the pose is impossible
(:func:`solvers._common.check_pose`), or when the pixel RMS alone exceeds ``max_rms_px`` (a
mislabelled LED: the prior cannot hide it).  ``info['tilt_residual_deg']`` is the angle between the
estimate's gravity and the IMU's; a large one is not a failure (a biased IMU errs the answer, not the
frame).

Parameters: ``pixel_sigma_px`` (0.1 px: a sub-pixel centroid on a phone; occbench's clean scenes
measure 0.02–0.03 px), ``min_sigma_deg`` (0.01°), ``yaw_max_sigma_deg`` (1°), ``max_rms_px`` (5 px),
``max_iter`` (50).

Where it wins and loses (``python tests/test_baselines.py`` measures it): it wins where the image is
weak on tilt — a small distant patch (3.8 mm against SQPnP's 104 mm with an exact IMU) and 3 or 4
LEDs, where there is no root to choose; it loses where the IMU is worse than it says (a 5° tilt bias
swings the camera about the LEDs by about h·tan 5°), and, at the default weighting, where the image
alone fixes the tilt better than the IMU does (9 LEDs at 0.02 px: 6.3 mm against 3.2 mm): the prior
then adds the IMU's noise.  It uses the IMU, so a camera-only Cramér–Rao bound does not bound it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np

from benchmark.core.camera import Camera, skew, world_to_camera
from benchmark.core.frames import ImuPrior, rot_z, rotation_from_imu, rotvec_to_matrix
from benchmark.core.records import Estimate, Observation
from solvers import _common as cm
from solvers.pnp import PnpSqpnp

_DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class _Prior:
    """The IMU terms of the cost, whitened: tilt (2 rows) and, where used, yaw (1 row)."""

    E: np.ndarray                # (3, 2) basis perpendicular to the measured gravity
    tilt_sigma: float
    yaw: float | None            # the compass yaw, where its term is used
    yaw_sigma: float

    @classmethod
    def of(cls, imu: ImuPrior, min_sigma: float, yaw_max_sigma: float) -> "_Prior":
        g = np.asarray(imu.gravity_c, dtype=float)
        g = g / np.linalg.norm(g)
        E = np.linalg.svd(g[None, :])[2][1:].T        # the two right singular vectors ⊥ g
        use_yaw = imu.yaw_sigma_rad <= yaw_max_sigma and math.isfinite(imu.yaw_rad)
        return cls(E, max(float(imu.tilt_sigma_rad), min_sigma), float(imu.yaw_rad) if use_yaw else None,
                   max(float(imu.yaw_sigma_rad), min_sigma))

    def residual(self, R: np.ndarray) -> np.ndarray:
        r = self.E.T @ (R.T @ _DOWN) / self.tilt_sigma
        if self.yaw is None:
            return r
        dyaw = math.remainder(math.atan2(R[1, 0], R[0, 0]) - self.yaw, 2 * math.pi)
        return np.append(r, dyaw / self.yaw_sigma)

    def jacobian(self, R: np.ndarray) -> np.ndarray:
        # g ← exp(−[δ]×) g, so dg/dδ = [g]×; the heading x_w = R e_x moves by −R [e_x]× δ
        J = np.zeros((2 if self.yaw is None else 3, 6))
        J[:2, :3] = self.E.T @ skew(R.T @ _DOWN) / self.tilt_sigma
        if self.yaw is not None:
            x, y = R[0, 0], R[1, 0]
            dx = -R @ skew(np.array([1.0, 0.0, 0.0]))
            J[2, :3] = (x * dx[1] - y * dx[0]) / (x * x + y * y) / self.yaw_sigma
        return J


def map_refine(camera: Camera, X: np.ndarray, uv: np.ndarray, R: np.ndarray, C: np.ndarray, prior: _Prior,
               sigma_px: float, max_iter: int = 50) -> tuple[np.ndarray, np.ndarray, float, int]:
    """LM on the posterior cost of the module docstring.  Returns (R_wc, C, cost, iterations); the cost
    is infinite where the start has an LED behind the camera."""

    def residual(R, C):
        Xc = world_to_camera(X, R, C)
        if np.any(Xc[:, 2] <= 1e-9):
            return None
        return np.concatenate([(camera.project_cam(Xc) - uv).ravel() / sigma_px, prior.residual(R)])

    def jacobian(R, C):
        return np.vstack([camera.pose_jacobian(X, R, C).reshape(-1, 6) / sigma_px, prior.jacobian(R)])

    return _lm(residual, jacobian, np.asarray(R, dtype=float), np.asarray(C, dtype=float), max_iter)


def _lm(residual: Callable, jacobian: Callable, R: np.ndarray, C: np.ndarray,
        max_iter: int) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Levenberg–Marquardt over (R_wc · exp([δθ]×), C + δC) with Marquardt's diagonal scaling;
    ``residual`` returns None where a pose is not allowed."""
    r = residual(R, C)
    if r is None:
        return R, C, math.inf, 0
    cost, lam, it = float(r @ r), 1e-4, 0
    for it in range(1, max_iter + 1):
        J = jacobian(R, C)
        H, g = J.T @ J, J.T @ r
        D = np.diag(np.maximum(np.diag(H), 1e-12))
        accepted = converged = False
        for _ in range(12):
            step = np.linalg.solve(H + lam * D, -g)
            # the decrease the linear model predicts; none left to gain: converged
            if not -(2 * g @ step + step @ H @ step) > 1e-14 * cost + 1e-300:
                converged = True
                break
            Rn, Cn = R @ rotvec_to_matrix(step[:3]), C + step[3:]
            rn = residual(Rn, Cn)
            if rn is not None and float(rn @ rn) < cost:
                R, C, r, cost = Rn, Cn, rn, float(rn @ rn)
                lam, accepted = max(lam * 0.1, 1e-12), True
                break
            lam *= 10
        if converged or not accepted:
            break
    U, _, Vt = np.linalg.svd(R)       # re-orthonormalise the product of many small rotations
    return U @ Vt, C, cost, it


def vertical_pnp(bearings: np.ndarray, X: np.ndarray, gravity_c: np.ndarray,
                 grid: int = 256) -> tuple[np.ndarray, np.ndarray] | None:
    """The linear known-vertical PnP of the module docstring: (C, R_wc), or None where the LEDs do
    not determine it.

    The equations are solved with ``cos²ψ + sin²ψ = 1`` imposed: ``t`` is eliminated (it enters
    linearly), which leaves a quadratic in ``(cos ψ, sin ψ)`` on the unit circle, minimised on a grid
    of ``grid`` headings and then by Newton's method.  (Unconstrained, the system is homogeneous for
    LEDs at one height and has no scale.)  Of ψ and ψ + π, which fit equally well for LEDs at one
    height (the second is the pose mirrored in their plane), the one with the LEDs in front is kept."""
    R0 = rotation_from_imu(gravity_c, 0.0)
    m = X.sum(0) / len(X)
    P = X - m
    Lx = skew(bearings @ R0.T)                            # levelled bearings, as cross-product matrices
    A = np.zeros((len(P), 3, 5))                          # R_z(ψ)ᵀ X + t = A (c, s, t) + (0, 0, z)
    A[:, 0, 0], A[:, 1, 0] = P[:, 0], P[:, 1]
    A[:, 0, 1], A[:, 1, 1] = P[:, 1], -P[:, 0]
    A[:, :, 2:] = np.eye(3)
    M = (Lx @ A).reshape(-1, 5)
    b = -(Lx[:, :, 2] * P[:, 2:3]).ravel()
    Mt_pinv = np.linalg.pinv(M[:, 2:], rcond=1e-10)
    if np.linalg.matrix_rank(M[:, 2:]) < 3:
        return None
    N = M[:, :2] - M[:, 2:] @ (Mt_pinv @ M[:, :2])        # t eliminated: f(u) = |N u − β|²
    beta = b - M[:, 2:] @ (Mt_pinv @ b)
    psi = np.linspace(-np.pi, np.pi, grid, endpoint=False)
    U = np.column_stack([np.cos(psi), np.sin(psi)])
    T = (b[None, :] - U @ M[:, :2].T) @ Mt_pinv.T          # t at each heading
    front = np.einsum("nij,kj->kni", A, np.column_stack([U, T])) + P[None, :, 2:3] * [0.0, 0.0, 1.0]
    depth = np.einsum("nj,knj->kn", bearings @ R0.T, front).min(1)
    F = ((U @ N.T - beta) ** 2).sum(1)
    if not (depth > 0).any():
        return None
    p = float(psi[np.argmin(np.where(depth > 0, F, np.inf))])
    for _ in range(8):                                    # Newton on f(ψ)
        u, du = np.array([math.cos(p), math.sin(p)]), np.array([-math.sin(p), math.cos(p)])
        r = N @ u - beta
        d1, d2 = 2 * r @ (N @ du), 2 * ((N @ du) @ (N @ du) - r @ (N @ u))
        if not d2 > 0:
            break
        p -= d1 / d2
    u = np.array([math.cos(p), math.sin(p)])
    Rz = rot_z(p)
    return m - Rz @ (Mt_pinv @ (b - M[:, :2] @ u)), Rz @ R0


@dataclass
class PnpGravity:
    """Pixel-space MAP pose with the IMU's gravity as a tilt prior (yaw only from a precise compass)."""
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {"pixel_sigma_px": (0.0, None), "min_sigma_deg": (0.0, 180.0), "yaw_max_sigma_deg": (0.0, 180.0), "max_rms_px": (0.0, None), "max_iter": (0, 100_000)}

    name: ClassVar[str] = "pnp_gravity"
    description: ClassVar[str] = ("MAP pose in pixels with the IMU's gravity as a tilt prior, from a linear "
                                  "known-vertical PnP and SQPnP")
    inputs: ClassVar[str] = "bearings+imu"

    pixel_sigma_px: float = 0.1
    min_sigma_deg: float = 0.01
    yaw_max_sigma_deg: float = 1.0
    max_rms_px: float = 5.0
    max_iter: int = 50

    def __post_init__(self) -> None:
        cm.require_positive(self, "pixel_sigma_px", "min_sigma_deg")

    def solve(self, obs: Observation) -> Estimate:
        try:
            prep = cm.prepare(obs, 3, solver=self.name)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        if obs.imu is None:
            return cm.fail("no IMU prior in the observation (pnp_gravity needs gravity)", prep)
        try:
            starts = {"vertical": vertical_pnp(prep.bearings, prep.X, obs.imu.gravity_c)}   # checks the IMU
            prior = _Prior.of(obs.imu, math.radians(self.min_sigma_deg), math.radians(self.yaw_max_sigma_deg))
        except (ValueError, np.linalg.LinAlgError) as e:
            return cm.fail(f"IMU prior unusable: {e}", prep)
        pnp = PnpSqpnp(max_iter=self.max_iter).solve(obs)
        if pnp.ok:
            starts["pnp"] = (pnp.position_m, pnp.rotation_wc)
        best = None
        for label, start in starts.items():
            if start is None:
                continue
            R, C, cost, it = map_refine(obs.camera, prep.X, prep.uv, start[1], start[0], prior,
                                        self.pixel_sigma_px, self.max_iter)
            if best is None or cost < best[2]:
                best = (R, C, cost, it, label)
        if best is None or not math.isfinite(best[2]):
            return cm.fail("no start gives a pose with every LED in front of the camera", prep,
                           pnp_reason=pnp.info.get("reason", ""))
        R, C, cost, it, label = best
        rms = cm.rms(cm.reprojection_errors(obs.camera, prep.X, prep.uv, R, C))
        g, gp = np.asarray(obs.imu.gravity_c, dtype=float), R.T @ _DOWN
        tilt = math.degrees(math.atan2(float(np.linalg.norm(np.cross(gp, g))), float(gp @ g)))
        info = {"start": label, "iterations": it, "residual_px": rms, "map_cost": cost,
                "tilt_residual_deg": tilt, "yaw_prior": prior.yaw is not None,
                "tilt_sigma_deg": math.degrees(prior.tilt_sigma), "pixel_sigma_px": self.pixel_sigma_px}
        why = cm.check_pose(C, R, prep.X)
        if why:
            return cm.fail(why, prep, **info)
        if not rms <= self.max_rms_px:
            return cm.fail(f"RMS reprojection error {rms:.3g} px exceeds max_rms_px = {self.max_rms_px:g} "
                           "(inconsistent input: a mislabelled LED)", prep, **info)
        return cm.estimate(C, R, prep, **info)
