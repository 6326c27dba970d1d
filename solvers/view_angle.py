"""The study's view-angle (VA) method: ``va_ica_paper`` (the method alone), ``va_ica`` (the same ICA
with occbench's LM polish and 3-LED root rule) and ``va_lm`` (the same cost by LM).

The view angle of a pair of LEDs is the angle between their bearings at the lens centre; it holds in
the world whatever the camera's rotation.  For a candidate position C the predicted view angle of
LEDs i, j is the angle between ``L_i − C`` and ``L_j − C``.  The cost, shared by every VA solver, is

    f(C) = Σ_{i<j} (θ_ij(C) − θ̂_ij)²                       (all pairs of the frame's LEDs)

with angles computed as ``atan2(|a × b|, a · b)`` (accurate for small and large angles).  A point and
its mirror image in the LED plane have the same view angles, so C is confined below the LEDs.

The position is the method's output; ``rotation_wc`` is then the proper rotation (Kabsch) that best
maps the bearings onto the LED directions from C, which also rejects frames no real camera could
take (e.g. LEDs behind the camera: same view angles, but a mirrored bearing set).

Search box (every VA solver; ``box`` overrides it): x and y span the LED map's extents widened by
``margin_m`` on each side (the scene's room is not part of an Observation; the world convention puts
the floor at z = 0), z spans from ``below_floor_m`` under the floor (or under the lowest LED minus
one metre, whichever is lower) up to ``ceiling_gap_m`` below the lowest LED the frame uses.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations
from typing import ClassVar

import numpy as np
from scipy.optimize import least_squares

from benchmark.core.records import Estimate, Observation
from solvers import _common as cm
from solvers.ica import IcaParams, ica_minimize


# ------------------------------------------------------------------------------------ the cost
@lru_cache(maxsize=64)
def pair_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(n, 1)
    i.flags.writeable = False
    j.flags.writeable = False
    return i, j


def _angles(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Angle between the rows of A and B, atan2(|a × b|, a · b): accurate near 0 and π."""
    cx = A[..., 1] * B[..., 2] - A[..., 2] * B[..., 1]
    cy = A[..., 2] * B[..., 0] - A[..., 0] * B[..., 2]
    cz = A[..., 0] * B[..., 1] - A[..., 1] * B[..., 0]
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), (A * B).sum(-1))


def measured_view_angles(bearings: np.ndarray) -> np.ndarray:
    i, j = pair_index(len(bearings))
    return _angles(bearings[i], bearings[j])


def predicted_view_angles(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """View angles of every LED pair seen from each row of ``P (M, 3)``: shape (M, n_pairs)."""
    i, j = pair_index(len(X))
    D = X[None, :, :] - np.atleast_2d(P)[:, None, :]
    return _angles(D[:, i], D[:, j])


def va_cost(P: np.ndarray, X: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """f(C) for each row of ``P (M, 3)``, vectorised for the ICA's population.

    The same function as ``Σ va_residual²`` (to ~1e-14), computed through the Gram matrix of the
    unit directions and ``arccos``, which is three times faster and precise enough for the search.
    """
    i, j = pair_index(len(X))
    D = X[None, :, :] - np.atleast_2d(P)[:, None, :]
    U = D / np.sqrt(np.einsum("mnk,mnk->mn", D, D))[..., None]
    G = U @ U.transpose(0, 2, 1)
    r = np.arccos(np.clip(G[:, i, j], -1.0, 1.0)) - measured
    return np.einsum("mp,mp->m", r, r)


def va_residual(C: np.ndarray, X: np.ndarray, measured: np.ndarray) -> np.ndarray:
    i, j = pair_index(len(X))
    D = X - C
    return _angles(D[i], D[j]) - measured


def va_jacobian(C: np.ndarray, X: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """d(va_residual)/dC, (n_pairs, 3), analytic."""
    i, j = pair_index(len(X))
    D = X - C
    nrm = np.sqrt((D * D).sum(1))
    U = D / nrm[:, None]
    a, b = U[i], U[j]
    cos = (a * b).sum(1)
    sin = np.maximum(np.sin(_angles(a, b)), 1e-15)
    return ((b - cos[:, None] * a) / (nrm[i] * sin)[:, None]
            + (a - cos[:, None] * b) / (nrm[j] * sin)[:, None])


def search_box(obs: Observation, X: np.ndarray, margin_m: float, below_floor_m: float,
               ceiling_gap_m: float) -> np.ndarray:
    L = obs.leds.positions
    zmin = float(np.min(X[:, 2]))
    return np.array([[L[:, 0].min() - margin_m, L[:, 0].max() + margin_m],
                     [L[:, 1].min() - margin_m, L[:, 1].max() + margin_m],
                     [min(0.0, zmin - 1.0) - below_floor_m, zmin - ceiling_gap_m]])


def lm_polish(C0: np.ndarray, X: np.ndarray, measured: np.ndarray, max_nfev: int = 100):
    """LM (scipy, MINPACK) on the VA residuals from C0: (C, cost, nfev)."""
    r = least_squares(va_residual, np.asarray(C0, dtype=float), jac=va_jacobian, method="lm",
                      args=(X, measured), xtol=1e-13, ftol=1e-13, gtol=1e-13, max_nfev=max_nfev)
    return r.x, float(2 * r.cost), int(r.nfev)


@dataclass
class _VaBase:
    """Parameters shared by the VA solvers."""
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {"margin_m": (0.0, 100.0), "below_floor_m": (0.0, 100.0), "ceiling_gap_m": (0.0, 10.0), "max_rms_px": (0.0, None)}

    margin_m: float = 1.0          # search box: beyond the LED map's x/y extents
    below_floor_m: float = 0.25    # search box: below the floor (z = 0)
    ceiling_gap_m: float = 0.01    # search box: top, below the lowest LED
    max_rms_px: float = 5.0        # bearing residual (as pixels at the mean focal length) to accept
    box: tuple | None = None       # explicit ((x0, x1), (y0, y1), (z0, z1)) instead of the default

    def _box(self, obs, prep) -> np.ndarray:
        if self.box is not None:
            return np.asarray(self.box, dtype=float)
        return search_box(obs, prep.X, self.margin_m, self.below_floor_m, self.ceiling_gap_m)

    def _finish(self, obs, prep, C, box, extra: dict, rootinfo: dict | None = None,
                R: np.ndarray | None = None) -> Estimate:
        if R is None:
            R = cm.rotation_from_position(C, prep.bearings, prep.X)
        info = dict(extra, **(rootinfo or {}))
        info["residual_rad"] = float(np.sqrt(np.mean(va_residual(C, prep.X, measured_view_angles(prep.bearings)) ** 2)))
        info["box"] = np.round(box, 6).tolist()
        if not cm.in_box(C, box, tol=1e-6):
            return cm.fail("the minimum lies on or outside the search box: no position in the room "
                           "below the LEDs explains the view angles", prep, **info,
                           position_found=np.round(C, 6).tolist())
        why = cm.check_pose(C, R, prep.X, prep.bearings, cm.angle_tolerance(obs.camera, self.max_rms_px))
        if why:
            return cm.fail(why, prep, **info)
        return cm.estimate(C, R, prep, **info)

    def _three(self, obs, prep, box, extra_cands=()):
        """All zeros of the 3-LED VA cost below the LEDs, and the rule's pick (see _common)."""
        extra = [(C, cm.rotation_from_position(C, prep.bearings, prep.X)) for C in extra_cands]
        cands = cm.three_led_candidates(prep.bearings, prep.X, cm.angle_tolerance(obs.camera, self.max_rms_px))
        cands += extra                  # last, so that the ICA's own zero is matched to a root first
        k, info = cm.choose_root(cands, prep.X, imu=None, box=box, dedupe_m=1e-4)
        return cands, k, info


# ------------------------------------------------------------------------------------- va_ica
@dataclass
class _IcaSearch(_VaBase):
    """The ICA on the view-angle cost, shared by ``va_ica`` and ``va_ica_paper``.

    The study gives none of the ICA's parameters; the defaults are occbench's choices (see
    :class:`solvers.ica.IcaParams`).  ``seed`` with the frame id seeds the ICA, through the stream
    ``(seed, 'va_ica', frame id)`` whichever of the two solvers runs it, so that on the same frame
    both run the same ICA: ``va_ica_paper``'s answer is ``va_ica``'s ``info['ica_position']``.
    """
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {**_VaBase.OPTION_RANGES, "n_countries": (2, 100_000), "n_imperialists": (1, 100_000), "max_decades": (1, 1_000_000), "beta": (0.0, 10.0), "gamma": (0.0, 3.1416), "revolution_rate": (0.0, 1.0), "revolution_damping": (0.0, 1.0), "xi": (0.0, 1.0), "seed": (0, None)}

    STREAM: ClassVar[str] = "va_ica"

    n_countries: int = 80
    n_imperialists: int = 8
    max_decades: int = 200
    beta: float = 2.0
    gamma: float = float(np.pi / 4)
    revolution_rate: float = 0.3
    revolution_damping: float = 0.98
    xi: float = 0.1
    seed: int = 0

    def _ica(self, obs, prep, box, meas):
        """(the ICA's result, its info)."""
        g = cm.frame_rng(self.seed, self.STREAM, obs.frame_id)
        params = IcaParams(self.n_countries, self.n_imperialists, self.max_decades, self.beta, self.gamma,
                           self.revolution_rate, self.revolution_damping, self.xi)
        X = prep.X
        res = ica_minimize(lambda P: va_cost(P, X, meas), box, g, params)
        info = {"iterations": res.decades, "ica_stop": res.stop, "ica_empires_left": res.empires_left,
                "evaluations": res.evaluations, "ica_position": np.round(res.x, 9).tolist(),
                "ica_cost": res.f}
        return res, info

    def _start(self, obs):
        """(prep, box, measured view angles), or the failed Estimate."""
        try:
            prep = cm.prepare(obs, 3, solver=self.name)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        box = self._box(obs, prep)
        if not box[2, 0] < box[2, 1]:
            return cm.fail("empty search box", prep)
        return prep, box, measured_view_angles(prep.bearings)


@dataclass
class VaIca(_IcaSearch):
    """The study's method: view angles of all LED pairs, minimised by the imperialist competitive
    algorithm (:mod:`solvers.ica`, Atashpaz-Gargari and Lucas 2007) over the room below the LEDs,
    with two additions of occbench's: an LM polish, and at 3 LEDs the shared root rule.  The study's
    method alone is ``va_ica_paper``.

    Parameters: the ICA's (``n_countries`` … ``xi``, see :class:`solvers.ica.IcaParams`), the search
    box (:class:`_VaBase`), ``seed`` (:class:`_IcaSearch`), and ``polish``.

    ``polish`` (default on): the ICA stops when one empire remains or after ``max_decades``, at a
    precision set by its population, its decades and the LED count (the defaults, noise-free
    frames, 60 poses each: 4 LEDs median error 8e-6 m, p90 6 mm, worst 3.5 cm; 6 LEDs worst
    2e-7 m; 9 LEDs worst 4e-9 m).  The polish runs
    Levenberg–Marquardt on the *same* VA cost from the ICA's best country and keeps it only if it
    lowers that cost and stays in the box;
    ``info['ica_position']``, ``info['ica_cost']`` and ``info['polish_shift_m']`` record what the
    ICA alone found and how far the polish moved it.

    Exactly 3 LEDs: the cost then has up to four zeros below the LEDs (the P3P roots), all equally
    good to the ICA, which lands on one depending on its seed.  The solver lists the candidates (the
    closed-form P3P roots, the reprojection error's local minima reached by LM from below the LEDs,
    and the ICA's own zero) and returns the one the shared rule picks
    (``solvers._common``: the most upright camera); ``info['ica_root']`` says which zero the ICA
    itself had found.  A closed-form pick is polished on the VA cost like the ICA's answer.

    ``polish=False`` switches off the LM on the VA cost, both steps: with 4 or more LEDs the answer
    is then the ICA's best country; with 3 the root rule still picks among the candidates, and the
    pick is returned as the candidate list gave it (the bare ICA is ``va_ica_paper``).
    """

    name: ClassVar[str] = "va_ica"
    description: ClassVar[str] = "the study's view angles + ICA, with an LM polish and the 3-LED root rule"
    inputs: ClassVar[str] = "bearings"

    polish: bool = True

    def solve(self, obs: Observation) -> Estimate:
        start = self._start(obs)
        if isinstance(start, Estimate):
            return start
        prep, box, meas = start
        X = prep.X
        res, info = self._ica(obs, prep, box, meas)
        C, f = res.x, res.f
        info["polished"] = False
        if self.polish:
            Cp, fp, nfev = lm_polish(C, X, meas)
            info["polish_nfev"] = nfev
            if np.isfinite(fp) and fp <= f and cm.in_box(Cp, box, tol=1e-6):
                info.update(polished=True, polish_shift_m=float(np.linalg.norm(Cp - C)))
                C, f = Cp, fp
        info["cost"] = f
        if len(prep) == 3:
            cands, k, rinfo = self._three(obs, prep, box, extra_cands=[C])
            if k is None:
                return cm.fail("no zero of the view-angle cost lies below the LEDs with every LED in front",
                               prep, **info, **rinfo)
            kept = rinfo.get("root_candidates", [])
            rinfo["ica_root"] = int(np.argmin([np.linalg.norm(np.asarray(z) - C) for z in kept])) if kept else None
            C_sel, R_sel = cands[k]
            if self.polish and k != len(cands) - 1:   # a closed-form root: polish it like the ICA's
                C_sel, f_sel, _ = lm_polish(C_sel, X, meas)
                R_sel = cm.rotation_from_position(C_sel, prep.bearings, X)
            return self._finish(obs, prep, C_sel, box, info, rinfo, R_sel)
        return self._finish(obs, prep, C, box, info)


# ------------------------------------------------------------------------------- va_ica_paper
@dataclass
class VaIcaPaper(_IcaSearch):
    """The study's method and nothing more: the view-angle cost of all LED pairs, minimised by the
    ICA over the search box below the LEDs (:class:`_VaBase`: the mirror image in the LED plane has
    the same view angles), and the best imperialist as the answer.

    No LM polish, no P3P candidates, no root rule: at 3 LEDs the answer is whichever zero of the
    cost the ICA landed on, the true pose or a P3P twin (noise-free, flat phone, random LED
    triples: 31 answers of 60 were a twin more than 0.25 m from the truth; ``va_ica`` got all 60
    right).  The answer is checked as every built-in's
    is (``_VaBase._finish``: inside the box, every LED in front of the camera, the bearings
    explained within ``max_rms_px``), which refuses frames no camera could take or no position
    explains but never changes an answer; the rotation is the Kabsch rotation at that position.

    The ICA's parameters and ``seed`` are ``va_ica``'s (:class:`_IcaSearch`): the study gives none,
    so population, decades, β, γ, revolution rate and damping and ξ are occbench's choices, and on
    the same frame this solver's answer is exactly the ICA's answer inside ``va_ica`` (its
    ``info['ica_position']``, before the polish and the root rule).  Its precision on noise-free
    frames falls with fewer LEDs (60 poses each: 4 LEDs median error 8e-6 m, p90 6 mm, worst
    3.5 cm; 6 LEDs worst 2e-7 m; 9 LEDs worst 4e-9 m; at 3 LEDs, within the true root's basin,
    errors of a micrometre to 5 cm): with few LEDs the ICA stops at a higher cost (median
    5e-13 rad² at 4 LEDs against 2e-25 at 9, 15 poses each) on a less well-conditioned minimum
    (the VA Jacobian's smallest singular value ten times smaller).
    """

    name: ClassVar[str] = "va_ica_paper"
    description: ClassVar[str] = "the study's method alone: view angles + ICA, its best imperialist as the answer"
    inputs: ClassVar[str] = "bearings"

    def solve(self, obs: Observation) -> Estimate:
        start = self._start(obs)
        if isinstance(start, Estimate):
            return start
        prep, box, meas = start
        res, info = self._ica(obs, prep, box, meas)
        info["cost"] = res.f
        return self._finish(obs, prep, res.x, box, info)


# -------------------------------------------------------------------------------------- va_lm
@dataclass
class VaLm(_VaBase):
    """The study's view-angle cost minimised by Levenberg–Marquardt (scipy ``least_squares``,
    ``method='lm'``, analytic Jacobian).

    Initialisation (closed form, then multi-start): the P3P roots (Lambda Twist) of the three LEDs
    whose bearings span the largest solid angle, plus ``n_starts`` points straight below the LEDs'
    centroid; LM runs from each start inside the box and the lowest cost wins.

    Exactly 3 LEDs: the zeros are the P3P roots; the shared rule picks one (``solvers._common``).
    Parameters: the search box (:class:`_VaBase`), ``n_starts``, ``max_nfev``.
    """
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {**_VaBase.OPTION_RANGES, "n_starts": (1, 1000), "max_nfev": (1, 1_000_000)}

    name: ClassVar[str] = "va_lm"
    description: ClassVar[str] = "view-angle cost minimised by Levenberg-Marquardt (P3P + multi-start init)"
    inputs: ClassVar[str] = "bearings"

    n_starts: int = 2
    max_nfev: int = 100

    def solve(self, obs: Observation) -> Estimate:
        try:
            prep = cm.prepare(obs, 3, solver=self.name)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        box = self._box(obs, prep)
        meas = measured_view_angles(prep.bearings)
        X, b = prep.X, prep.bearings
        if len(prep) == 3:
            cands, k, rinfo = self._three(obs, prep, box)
            if k is None:
                return cm.fail("no P3P root lies below the LEDs with every LED in front", prep, **rinfo)
            C, f, nfev = lm_polish(cands[k][0], X, meas, self.max_nfev)
            return self._finish(obs, prep, C, box, {"iterations": nfev, "cost": f, "starts": len(cands)}, rinfo)
        tri = best_triple(b)
        starts = [C for C, _ in cm.three_led_roots(b[list(tri)], X[list(tri)])
                  if np.all(np.isfinite(C)) and cm.in_box(C, box)]
        cxy = X[:, :2].mean(0)
        top = box[2, 1]
        for s in range(self.n_starts):
            z = box[2, 0] + (top - box[2, 0]) * (s + 0.5) / self.n_starts
            starts.append(np.array([cxy[0], cxy[1], z]))
        # LM from the starts in order of their cost; stop at the first that fits within tolerance
        f0 = va_cost(np.array(starts), X, meas)
        tol = cm.angle_tolerance(obs.camera, self.max_rms_px)
        best, nfev_all, tried = None, 0, 0
        for s in np.argsort(f0):
            C, f, nfev = lm_polish(starts[s], X, meas, self.max_nfev)
            nfev_all += nfev
            tried += 1
            if not cm.in_box(C, box, tol=1e-6):
                continue
            if best is None or f < best[1]:
                best = (C, f)
            if np.sqrt(f / len(meas)) <= tol:
                break
        if best is None:
            return cm.fail("every LM start left the search box", prep, starts=len(starts))
        return self._finish(obs, prep, best[0], box, {"iterations": nfev_all, "cost": best[1],
                                                      "starts": len(starts), "starts_tried": tried})


def best_triple(bearings: np.ndarray) -> tuple[int, int, int]:
    """The three bearings spanning the largest |det| (the best-conditioned P3P)."""
    n = len(bearings)
    if n <= 3:
        return (0, 1, 2)
    T = np.array(list(combinations(range(n), 3)))
    return tuple(int(i) for i in T[int(np.argmax(np.abs(np.linalg.det(bearings[T]))))])
