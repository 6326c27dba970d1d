"""LED modulation for optical camera communication, and its decoding from a rolling-shutter profile.

Two schemes (``leds.modulation`` in a scene):

* ``frequency`` — each LED a square wave at its own frequency and duty (Luxapose, MobiCom 2014).
  The id an LED broadcasts is its frequency (``leds.csv: frequency_hz``).
* ``ook`` — Manchester-coded packets repeated back to back (IEEE 802.15.7's camera modes).  A packet
  is ``HEADER`` (chips 1 1 1 0 0 0: runs of three, which Manchester data never contains) followed by
  the LED id in ``id_bits`` bits, most significant first, and one even-parity bit, each bit two
  chips (1 → 1 0, 0 → 0 1).  ``symbol_rate_hz`` is the chip rate.  The id an LED broadcasts is its
  ``led_id``.

An LED is either on (weight 1: its rendered layer, i.e. its rated flux) or off (0); the rolling
shutter sees, in each line, the waveform's **mean over that line's exposure window** — computed
analytically from the waveform's running integral, never by sampling.

Decoding works on a *line profile*: the lit-disk level of a blob in each line (row or column) across
the stripes, with the time between lines (``row_time_s``):

* :func:`decode_frequency` fits, for every candidate frequency, a Fourier series of the fundamental
  and its harmonics (unknown phase, duty, clipping and blur are absorbed by the harmonics) over
  a quadratic baseline (a bulb's lit level drifts from its rim to its bright core) by
  weighted least squares, and picks the candidate with the smallest residual whose fundamental is
  the dominant component (so that 2 kHz does not win on a 4 kHz LED through its second harmonic);
  the frequency itself is refined on a fine grid around it.
* :func:`decode_frequency_fit` is the decoder for profiles of few periods (a small clipped
  bulb's core and glow, :func:`benchmark.detect.bulbs.glow_profile`): :func:`fit_frequency` estimates
  the frequency with its σ, :func:`assign_frequency` names the listed frequency it is
  compatible with (within 3σ, the next one more than 3σ further), or none.
* :func:`decode_ook` samples the profile chip by chip at every chip phase, finds the header by
  correlation over one packet treated cyclically (packets repeat, so any packet-long window is a
  rotation of the packet), decodes Manchester, and checks the parity.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from benchmark.core.seeds import rng as scene_rng
from benchmark.scene import ModFrequency, ModNone, ModOok

HEADER = np.array([1, 1, 1, 0, 0, 0], dtype=np.int8)


# ------------------------------------------------------------------------------------ waveforms
class Waveform:
    """An LED's on/off waveform s(t) ∈ [0, 1]; :meth:`mean` is its mean over [a, b]."""

    def integral(self, t: np.ndarray) -> np.ndarray:  # ∫_0^t s
        raise NotImplementedError

    def mean(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        width = b - a
        out = np.empty(np.broadcast(a, b).shape)
        pos = width > 0
        out[...] = np.where(pos, (self.integral(b) - self.integral(a)) / np.where(pos, width, 1.0),
                            self.value(a))
        return out

    def value(self, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError


@dataclass(frozen=True)
class Constant(Waveform):
    level: float = 1.0

    def integral(self, t):
        return np.asarray(t, dtype=float) * self.level

    def value(self, t):
        return np.full(np.shape(t), self.level)


@dataclass(frozen=True)
class SquareWave(Waveform):
    """On during [φ + k/f, φ + (k + duty)/f)."""

    frequency_hz: float
    duty: float = 0.5
    phase_s: float = 0.0

    def integral(self, t):
        x = (np.asarray(t, dtype=float) - self.phase_s) * self.frequency_hz
        k = np.floor(x)
        return (k * self.duty + np.minimum(x - k, self.duty)) / self.frequency_hz

    def value(self, t):
        x = (np.asarray(t, dtype=float) - self.phase_s) * self.frequency_hz
        return ((x - np.floor(x)) < self.duty).astype(float)


@dataclass(frozen=True, eq=False)
class ChipSequence(Waveform):
    """A periodic chip sequence (0/1 per chip), chip duration ``chip_s``, starting at ``phase_s``."""

    chips: np.ndarray
    chip_s: float
    phase_s: float = 0.0

    def __post_init__(self):
        c = np.asarray(self.chips, dtype=float)
        object.__setattr__(self, "_cum", np.concatenate([[0.0], np.cumsum(c)]))

    def integral(self, t):
        n = len(self.chips)
        x = (np.asarray(t, dtype=float) - self.phase_s) / self.chip_s   # in chips
        p = np.floor(x / n)                                             # whole packets
        r = x - p * n                                                   # chips into the packet
        k = np.minimum(np.floor(r).astype(np.int64), n - 1)
        frac = r - k
        cum = self._cum
        return (p * cum[-1] + cum[k] + frac * np.asarray(self.chips, dtype=float)[k]) * self.chip_s

    def value(self, t):
        n = len(self.chips)
        x = (np.asarray(t, dtype=float) - self.phase_s) / self.chip_s
        k = np.floor(x).astype(np.int64) % n
        return np.asarray(self.chips, dtype=float)[k]


@dataclass(frozen=True)
class Flicker(Waveform):
    """A mains lamp's light about its rated level: ``1 + depth · cos(2π f t + 2π f φ)`` (mean 1,
    in [1 − depth, 1 + depth]; f the light's frequency, twice the mains')."""

    frequency_hz: float
    depth: float
    phase_s: float = 0.0

    def integral(self, t):
        w = 2 * np.pi * self.frequency_hz
        t = np.asarray(t, dtype=float)
        return t + self.depth * (np.sin(w * (t + self.phase_s)) - np.sin(w * self.phase_s)) / w

    def value(self, t):
        w = 2 * np.pi * self.frequency_hz
        return 1 + self.depth * np.cos(w * (np.asarray(t, dtype=float) + self.phase_s))


def lamp_waveform(ambient, seed: int, k: int = 0) -> Flicker | None:
    """The waveform of ``room.ambient``'s k-th light where it flickers (None: it is steady):
    free-running, its phase drawn from the scene seed and k (the mains' phase at the frame's
    start is as random as the LEDs')."""
    if not getattr(ambient, "flickers", False):
        return None
    f = float(ambient.flicker_hz)
    return Flicker(f, float(ambient.flicker_depth),
                   float(scene_rng(seed, "lamp-phase", k).uniform(0, 1 / f)))


def ook_packet(led_id: int, id_bits: int) -> np.ndarray:
    """The chips of one packet: HEADER + Manchester(id bits MSB first + even parity)."""
    if not 0 <= int(led_id) < 2 ** id_bits:
        raise ValueError(f"LED id {led_id} does not fit in {id_bits} bits")
    bits = [(int(led_id) >> (id_bits - 1 - i)) & 1 for i in range(id_bits)]
    bits.append(sum(bits) % 2)
    chips = [c for b in bits for c in ((1, 0) if b else (0, 1))]
    return np.concatenate([HEADER, np.asarray(chips, dtype=np.int8)])


def packet_chips(id_bits: int) -> int:
    return len(HEADER) + 2 * (id_bits + 1)


def led_waveforms(modulation, led_ids: Iterable[int], seed: int) -> dict[int, Waveform]:
    """Each LED's waveform under a scene's ``leds.modulation``.

    LEDs are free-running: each has a fixed phase (seeded by the scene seed and its id), and the
    frame's start time ``t0`` (drawn per frame) supplies the frame-to-frame randomness.
    """
    out: dict[int, Waveform] = {}
    for i in led_ids:
        i = int(i)
        g = scene_rng(seed, "led-phase", i)
        if modulation is None or isinstance(modulation, ModNone):
            out[i] = Constant(1.0)
        elif isinstance(modulation, ModFrequency):
            f = float(modulation.frequencies_hz[i])
            out[i] = SquareWave(f, float(modulation.duty), float(g.uniform(0, 1 / f)))
        elif isinstance(modulation, ModOok):
            chip = 1.0 / float(modulation.symbol_rate_hz)
            chips = ook_packet(i, int(modulation.id_bits))
            out[i] = ChipSequence(chips, chip, float(g.uniform(0, chip * len(chips))))
        else:
            raise ValueError(f"unknown modulation {modulation!r}")
    return out


def line_weights(wave: Waveform, n_lines: int, t0: float, line_time_s: float,
                 exposure_s: float) -> np.ndarray:
    """Weight of every line: the waveform's mean over [t0 + s·line_time, … + exposure]."""
    a = t0 + np.arange(n_lines, dtype=float) * line_time_s
    return wave.mean(a, a + exposure_s)


# -------------------------------------------------------------------------------------- decoding
@dataclass(frozen=True)
class FrequencyDecode:
    index: int              # index into the candidates, −1 when undecided
    frequency_hz: float     # refined estimate (NaN when there is no periodic signal)
    confidence: float       # [0, 1]
    explained: float        # fraction of the profile's variance the best model explains
    frequency_sigma_hz: float = float("nan")   # 1σ of frequency_hz (decode_frequency_fit only)


POLY_DEGREE = 2   # the slowly varying lit level across a blob (bright core, dim rim): a baseline
N_BASE = POLY_DEGREE + 1


def _design(t: np.ndarray, x: np.ndarray, freqs: np.ndarray, harmonics: int) -> np.ndarray:
    """(F, n, m) design matrices: a degree-``POLY_DEGREE`` Legendre baseline in ``x`` (the line
    position scaled to [−1, 1]) and ``harmonics`` cosine/sine pairs of each frequency at times t."""
    ph = 2 * np.pi * np.asarray(freqs, dtype=float)[:, None] * t[None, :]      # (F, n)
    base = np.polynomial.legendre.legvander(x, POLY_DEGREE)                   # (n, d + 1)
    cols = [np.broadcast_to(base[None, :, k], ph.shape) for k in range(base.shape[1])]
    for h in range(1, harmonics + 1):
        cols += [np.cos(h * ph), np.sin(h * ph)]
    return np.stack(cols, axis=2)


def _fit(t, x, y, w, f, harmonics):
    """Weighted least squares of the model at one frequency: (RSS, amplitude of each harmonic)."""
    A = _design(t, x, np.array([f]), harmonics)[0]
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)
    res = y - A @ coef
    rss = float(np.sum(w * res * res))
    amps = np.hypot(coef[N_BASE::2], coef[N_BASE + 1::2])
    return rss, amps


def _grid_rss(t, x, y, w, grid, harmonics_for) -> np.ndarray:
    """``_fit(t, x, y, w, f, harmonics_for(f))[0]`` for every f of ``grid``, the frequencies with
    the same number of harmonics solved together (normal equations, batched; one at a time where
    a system is singular)."""
    out = np.empty(len(grid))
    hs = np.array([harmonics_for(f) for f in grid])
    sw = np.sqrt(w)
    for h in np.unique(hs):
        sel = np.nonzero(hs == h)[0]
        A = _design(t, x, grid[sel], int(h))                               # (F, n, m)
        Aw = A * sw[None, :, None]
        N = np.einsum("fni,fnj->fij", Aw, Aw)
        b = np.einsum("fni,n->fi", Aw, y * sw)
        try:
            coef = np.linalg.solve(N, b[..., None])[..., 0]
            if not np.all(np.isfinite(coef)) or np.linalg.cond(N).max() > 1e10:
                raise np.linalg.LinAlgError
            res = y[None, :] - np.einsum("fnj,fj->fn", A, coef)
            out[sel] = np.sum(w[None, :] * res * res, axis=1)
        except np.linalg.LinAlgError:
            out[sel] = [_fit(t, x, y, w, f, int(h))[0] for f in grid[sel]]
    return out


def decode_frequency(profile: np.ndarray, weights: np.ndarray | None, line_time_s: float,
                     candidates_hz: Sequence[float], *, min_explained: float = 0.35,
                     min_depth: float = 0.02, min_periods: float = 2.0) -> FrequencyDecode:
    """The candidate frequency that best explains a line profile (see the module docstring).

    ``profile[s]`` is the lit level in line s (any units), ``weights[s]`` its reliability (e.g. the
    number of pixels averaged; 0 drops a line).  Lines are ``line_time_s`` apart in time.  A
    profile whose fundamental's amplitude is below ``min_depth`` of its mean level is unmodulated
    (index −1), as is one where the best model explains less than ``min_explained`` of the variance,
    and one that spans fewer than ``min_periods`` periods of the winner: a single dark band (a
    window's frame across a bright pane) fits a period of something, a stripe pattern repeats.
    """
    y = np.asarray(profile, dtype=float)
    w = np.ones_like(y) if weights is None else np.asarray(weights, dtype=float)
    ok = np.isfinite(y) & (w > 0)
    s = np.nonzero(ok)[0].astype(float)
    y, w = y[ok], w[ok]
    cands = np.asarray(candidates_hz, dtype=float)
    bad = FrequencyDecode(-1, float("nan"), 0.0, 0.0)
    if len(y) < 5 or not len(cands) or line_time_s <= 0:
        return bad
    t = s * line_time_s
    x = 2.0 * (s - s[0]) / max(s[-1] - s[0], 1.0) - 1.0
    ybar = np.sum(w * y) / np.sum(w)
    n = len(y)
    if n < N_BASE + 4:
        return bad
    # the reference: the baseline alone (how a blob's lit level drifts from rim to core is not
    # the modulation's doing)
    rss0 = _fit(t, x, y, w, 0.0, 0)[0]
    if rss0 <= 1e-12 * max(1.0, float(np.sum(w * y * y))):
        return bad
    span = (s[-1] - s[0] + 1) * line_time_s

    def harmonics_for(f):
        # below the line-sampling Nyquist limit, and few enough for the data
        h_nyq = int(np.floor(0.5 / (f * line_time_s) - 1e-9))
        return max(1, min(3, h_nyq, int(n / 3 - N_BASE) // 2))

    def score(f):
        """(RSS, BIC, valid) of the Fourier model at f."""
        h = harmonics_for(f)
        if 0.5 / (f * line_time_s) < 1.0:      # fundamental above Nyquist: aliased, not decodable
            return rss0, np.inf, False
        rss, amps = _fit(t, x, y, w, f, h)
        dominant = amps[0] >= 0.5 * amps.max() - 1e-15
        bic = n * np.log(rss / n + 1e-12 * rss0 / n + 1e-300) + (2 * h + N_BASE) * np.log(n)
        return rss, bic, bool(dominant)

    scores, bics = [], []
    for f in cands:
        rss, bic, dom = score(f)
        scores.append(rss if dom else rss0)
        bics.append(bic if dom else np.inf)
    scores, bics = np.asarray(scores), np.asarray(bics)
    order = np.lexsort((scores, bics))
    best = int(order[0])
    if not np.isfinite(bics[best]):
        return bad
    r1 = scores[best]
    r2 = scores[order[1]] if len(order) > 1 else rss0
    explained = 1.0 - r1 / rss0
    # refine the frequency on a fine grid around the winner (for reporting, and as a check)
    fb = cands[best]
    spacing = np.min(np.diff(np.unique(cands))) if len(np.unique(cands)) > 1 else 0.25 * fb
    grid = fb + np.linspace(-0.5, 0.5, 41) * spacing
    grid = grid[grid > 0]
    gs = _grid_rss(t, x, y, w, grid, harmonics_for)
    j = int(np.argmin(gs))
    if 0 < j < len(grid) - 1:
        d = gs[j - 1] - 2 * gs[j] + gs[j + 1]
        off = 0.5 * (gs[j - 1] - gs[j + 1]) / d if d > 0 else 0.0
        f_est = float(grid[j] + off * (grid[1] - grid[0]))
    else:
        f_est = float(grid[j])
    # confidence: how much better the winner is than the runner-up, times how much it explains,
    # and whether the profile spans enough of a period to tell neighbours apart
    margin = float(np.clip((r2 - r1) / max(r2, 1e-300), 0.0, 1.0))
    periods = span * fb
    conf = float(np.clip(explained, 0, 1) * np.clip(margin / 0.3, 0, 1) * np.clip(periods / 1.0, 0, 1))
    _, amps = _fit(t, x, y, w, fb, harmonics_for(fb))
    depth = amps[0] / max(abs(ybar), 1e-300)
    n_par = 2 * harmonics_for(fb)          # beyond the baseline, which rss0 has too
    if explained < max(min_explained, 3.0 * n_par / n) or depth < min_depth or periods < min_periods:
        return FrequencyDecode(-1, f_est if depth >= min_depth else float("nan"), 0.0, float(explained))
    return FrequencyDecode(best, f_est, conf, float(explained))


@dataclass(frozen=True)
class OokDecode:
    led_id: int             # −1 when no valid packet was found
    confidence: float
    parity_ok: bool


def decode_ook(profile: np.ndarray, weights: np.ndarray | None, line_time_s: float,
               symbol_rate_hz: float, id_bits: int) -> OokDecode:
    """Decode one packet from a line profile; needs at least one packet's length of lines."""
    y = np.asarray(profile, dtype=float)
    w = np.ones_like(y) if weights is None else np.asarray(weights, dtype=float)
    ok = np.isfinite(y) & (w > 0)
    if ok.sum() < 4:
        return OokDecode(-1, 0.0, False)
    idx = np.nonzero(ok)[0]
    lo_i, hi_i = idx[0], idx[-1]
    # fill dropped lines inside the span by interpolation
    s_all = np.arange(lo_i, hi_i + 1)
    y = np.interp(s_all, idx, y[idx])
    chip = 1.0 / (symbol_rate_hz * line_time_s)           # lines per chip
    n_packet = packet_chips(id_bits)
    n_lines = len(y)
    if n_lines < n_packet * chip:
        return OokDecode(-1, 0.0, False)
    lo, hi = np.percentile(y, 10), np.percentile(y, 90)
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        return OokDecode(-1, 0.0, False)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    soft = np.clip((y - mid) / half, -1.5, 1.5)
    cs = np.concatenate([[0.0], np.cumsum(soft)])
    header = 2.0 * HEADER - 1.0
    best = (-np.inf, None)
    rot_idx = (np.arange(n_packet)[:, None] + np.arange(n_packet)[None, :]) % n_packet
    nh = len(HEADER)
    for phase in np.arange(0.0, chip, max(chip / 16, 0.25)):
        n_chips = int(np.floor((n_lines - phase) / chip))
        if n_chips < n_packet:
            continue
        # soft value of each chip: the mean over its central half
        a = phase + (np.arange(n_chips) + 0.25) * chip
        b = phase + (np.arange(n_chips) + 0.75) * chip
        ia = np.clip(np.round(a).astype(int), 0, n_lines)
        ib = np.clip(np.maximum(np.round(b).astype(int), ia + 1), 0, n_lines)
        c = (cs[ib] - cs[ia]) / (ib - ia)
        # any packet-long window is a rotation of the packet: try a few windows, all rotations
        for start in range(0, min(n_chips - n_packet, 3) + 1):
            rots = c[start:start + n_packet][rot_idx]            # (rotation, chip)
            hs = rots[:, :nh] @ header / nh
            data = rots[:, nh:].reshape(n_packet, -1, 2)
            ms = np.mean(np.abs(data[:, :, 0] - data[:, :, 1]), axis=1) / 2
            sc = hs + ms
            k = int(np.argmax(sc))
            if sc[k] > best[0]:
                best = (float(sc[k]), (rots[k], float(hs[k]), float(ms[k])))
    if best[1] is None:
        return OokDecode(-1, 0.0, False)
    pk, hs, ms = best[1]
    data = pk[len(HEADER):].reshape(-1, 2)
    bits = (data[:, 0] > data[:, 1]).astype(int)
    value = 0
    for b in bits[:-1]:
        value = (value << 1) | int(b)
    parity_ok = (int(bits[:-1].sum()) % 2) == int(bits[-1])
    margin = float(np.min(np.abs(data[:, 0] - data[:, 1]))) / 2
    conf = float(np.clip(min(hs, ms, margin), 0, 1)) if parity_ok else 0.0
    return OokDecode(value if parity_ok else -1, conf, parity_ok)


# ------------------------------------------------------------- few-period frequency estimation
# A bulb that holds one or two stripe periods: the frequency is a free parameter of a weighted
# nonlinear least-squares fit (:func:`fit_frequency`), its σ from the fit's curvature, and the id
# the listed frequency the estimate is statistically compatible with (:func:`assign_frequency`).
#
# Why decode_frequency goes wrong on a small clipped bulb (real photos: mostly low by 1-14 %):
# (1) its profile, the mean of a glow ring's pixels per line (or a disk's per-line gains), has a
# *multiplicative* envelope (the ring's lines sample the steep glow at different distances; a
# disk is brighter at its core) fitted as an *additive* baseline: the envelope's odd part times
# the carrier, x·cos ωt, lies along ∂/∂ω of the carrier (t·sin ωt, t ∝ x), so over few periods it
# reads as a frequency shift (on tests/small_bulb_photos.py's bulbs: median −0.7 %, 61 % low, 71 %
# off by more than 1 %, with this estimator as with that one: it is the profile);
# (2) the ring spans one or two periods, where a baseline of degree 1 or 2 and a sinusoid are
# nearly degenerate with a sinusoid of another frequency (1.2 periods, exact model: 13-19 % of
# the estimates off by more than 5 % with a linear baseline, ~50-70 % with a quadratic one, ~1 %
# with a constant); (3) its refinement looks only within half a candidate spacing of the
# candidate picked, so a wrong pick pins the estimate between candidates.
# benchmark.detect.bulbs.glow_profile removes (1) and lengthens the profile to the glow's span (2);
# fit_frequency (a constant baseline, the frequency free over the whole range) removes (2), (3).

FIT_MAX_HARMONICS = 8       # harmonics fitted beyond the fundamental's (square waves, gamma, clip)
FIT_SCAN_OVERSAMPLE = 8     # scan steps per Fourier resolution step (1 / span)
FIT_DEGREE = 0              # the baseline's degree: a constant (see the note above)
FIT_STARTS = 3              # local minima of the scan refined
FIT_START_SLACK = 0.25      # ... whose sinusoid explains at least 3/4 of what the best one does
FIT_DATA_RATIO = 2          # lines per fitted parameter, at least
FIT_REJECT_SIGMA = 4.0      # lines whose residual is beyond this many σ are dropped, and the fit redone
FIT_REJECT_ROUNDS = 2


@dataclass(frozen=True)
class FrequencyFit:
    frequency_hz: float         # NaN when nothing could be fitted
    frequency_sigma_hz: float   # 1σ, from the Gauss–Newton covariance scaled by the residuals
    amplitude: float            # the fundamental's amplitude (profile units)
    amplitude_sigma: float
    level: float                # the baseline's mean (profile units)
    explained: float            # fraction of the baseline-only model's residual that the fit explains
    periods: float              # the profile's span in periods of the estimate
    harmonics: int


_NO_FIT = FrequencyFit(float("nan"), float("inf"), 0.0, float("inf"), float("nan"), 0.0, 0.0, 0)


def _fit_design(tc: np.ndarray, x: np.ndarray, f: float, harmonics: int, degree: int) -> np.ndarray:
    """(n, degree + 1 + 2·harmonics): a Legendre baseline in x ∈ [−1, 1], then cos/sin pairs."""
    cols = [np.polynomial.legendre.legvander(x, degree)]
    ph = 2 * np.pi * f * tc
    for h in range(1, harmonics + 1):
        cols.append(np.stack([np.cos(h * ph), np.sin(h * ph)], axis=1))
    return np.concatenate(cols, axis=1)


def _wls(A: np.ndarray, y: np.ndarray, sw: np.ndarray) -> tuple[np.ndarray, float]:
    coef, *_ = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)
    r = (y - A @ coef) * sw
    return coef, float(r @ r)


def fit_harmonics(n: int, f: float, line_time_s: float, degree: int) -> int:
    """Harmonics a fit at f uses: below the line-sampling Nyquist limit, at most
    ``FIT_MAX_HARMONICS``, and few enough that the lines outnumber the parameters ``FIT_DATA_RATIO`` to one (one
    harmonic at least, from seven lines on)."""
    h_nyq = int(np.floor(0.5 / (f * line_time_s) - 1e-9))
    h_data = (n // FIT_DATA_RATIO - degree - 2) // 2 if n >= degree + 7 else 0
    return max(0, min(FIT_MAX_HARMONICS, h_nyq, max(h_data, 1)))


def _refine(rss, grid: np.ndarray, j: int, h: int, f0: float | None = None) -> tuple[float, float]:
    """The RSS minimum near scan point j (bounded 1-D search over two scan steps each side, moved
    on while it ends on a bound)."""
    from scipy.optimize import minimize_scalar

    step = grid[1] - grid[0] if len(grid) > 1 else 0.05 * grid[0]
    c = grid[j] if f0 is None else f0
    for _ in range(6):
        lo, hi = max(c - 2 * step, grid[0]), min(c + 2 * step, grid[-1])
        r = minimize_scalar(lambda v: rss(v, h), bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-8 * c})
        c = float(r.x)
        if not (c <= lo + 0.05 * step and lo > grid[0]) and not (c >= hi - 0.05 * step and hi < grid[-1]):
            break
    return c, float(r.fun)


def fit_frequency(profile: np.ndarray, weights: np.ndarray | None, line_time_s: float,
                  f_range_hz: tuple[float, float], *, degree: int | None = None,
                  harmonics: int | None = None, reject_sigma: float = FIT_REJECT_SIGMA) -> FrequencyFit:
    """The frequency of a periodic line profile, by weighted nonlinear least squares.

    Model: a Legendre baseline of degree ``degree`` (default ``FIT_DEGREE``, a constant: the
    profile's envelope is the profile builder's to remove) plus the fundamental and as many
    harmonics as the lines allow (:func:`fit_harmonics`), the frequency free.  ``weights[s]`` is
    line s's inverse variance up to a common factor (0 drops it).  The starts are the deepest
    minima of a single sinusoid's RSS on a scan of ``f_range_hz`` (a sinusoid has no
    sub-harmonic ambiguity), each refined as the harmonics are added one by one (a bounded 1-D
    search of the variable-projection RSS: the linear parameters solved exactly at each
    frequency); the one whose fundamental dominates wins by BIC.  Lines beyond ``reject_sigma``
    are dropped and the fit redone.  σ is Gauss–Newton's, ``s² (JᵀWJ)⁻¹`` at the optimum, ``s²``
    the residual variance.  Measured (tests/test_small_bulbs.py): no bias (≤ 0.1 %) over phases
    and frequencies from 1.2 periods on, σ the estimates' spread within 20 % from 1.5 periods (at
    1.2 the tails are heavier: a few per cent beyond 3σ)."""
    degree = FIT_DEGREE if degree is None else int(degree)
    w = np.ones(len(profile)) if weights is None else np.array(weights, dtype=float)
    fit = _NO_FIT
    for _ in range(FIT_REJECT_ROUNDS + 1):
        fit, z = _fit_frequency_once(profile, w, line_time_s, f_range_hz, degree, harmonics)
        # a line far off the fit (a glitch, a line at the bulb's rim whose few pixels the
        # profile's model misses) would pull f: drop those beyond ``reject_sigma``, refit
        if z is None or reject_sigma is None or np.nanmax(np.abs(z), initial=0.0) <= reject_sigma:
            break
        w = np.where(np.abs(np.nan_to_num(z)) > reject_sigma, 0.0, w)
    return fit


def _fit_frequency_once(profile, weights, line_time_s, f_range_hz, degree, harmonics):
    """One fit of :func:`fit_frequency`: (FrequencyFit, each line's residual in σ, NaN where
    unused) or (no fit, None)."""
    y = np.asarray(profile, dtype=float)
    w = np.ones_like(y) if weights is None else np.asarray(weights, dtype=float)
    ok = np.isfinite(y) & np.isfinite(w) & (w > 0)
    s = np.nonzero(ok)[0].astype(float)
    y, w = y[ok], w[ok]
    n = len(y)
    f_lo, f_hi = float(f_range_hz[0]), min(float(f_range_hz[1]), 0.5 / line_time_s)
    if n < degree + 6 or line_time_s <= 0 or not 0 < f_lo < f_hi:
        return _NO_FIT, None
    sw = np.sqrt(w / w.max())
    tc = (s - 0.5 * (s[0] + s[-1])) * line_time_s          # centred: phase and f decorrelate
    x = 2.0 * (s - s[0]) / max(s[-1] - s[0], 1.0) - 1.0
    span = (s[-1] - s[0] + 1) * line_time_s
    base = np.polynomial.legendre.legvander(x, degree)
    _, rss0 = _wls(base, y, sw)
    if rss0 <= 1e-24 * max(float(np.sum(sw * sw * y * y)), 1e-300):
        return _NO_FIT, None

    def rss(f, h):
        return _wls(_fit_design(tc, x, f, h, degree), y, sw)[1]

    step = 1.0 / (FIT_SCAN_OVERSAMPLE * span)
    grid = np.arange(f_lo, f_hi + step, step)
    best = _best_start(rss, grid, n, line_time_s, degree, harmonics, rss0, tc, x, y, sw)
    if best is None:
        return _NO_FIT, None
    f, _, h = best
    return _with_covariance(profile, ok, tc, x, y, sw, f, h, degree, span, rss0)


def _best_start(rss, grid, n, line_time_s, degree, harmonics, rss0, tc, x, y, sw):
    """:func:`_fit_frequency_once`'s scan over ``grid`` (``rss(f, harmonics)``: the fit's
    residual) and the refinement of its deepest minima: (f, BIC, harmonics) or None."""
    scan = np.array([rss(f, 1) for f in grid])
    # the scan's deepest local minima, each refined with all the harmonics it may have; the one
    # whose fundamental dominates (not a sub-harmonic carrying the signal in its harmonics) wins
    interior = np.r_[True, scan[1:] <= scan[:-1]] & np.r_[scan[:-1] <= scan[1:], True]
    starts = np.nonzero(interior)[0]
    starts = starts[np.argsort(scan[starts])][:FIT_STARTS]
    # (a sinusoid at f/2 cannot explain a signal at f: a start whose sinusoid fits far worse than
    # the best one's is a sub-harmonic, however well its harmonics do)
    starts = starts[scan[starts] - scan[starts[0]] <= FIT_START_SLACK * (rss0 - scan[starts[0]])]
    best = None
    for j in starts:
        h_cap = fit_harmonics(n, grid[j], line_time_s, degree) if harmonics is None else int(harmonics)
        f = grid[j]
        # all the harmonics the lines allow: with a period or two, an unfitted harmonic of the
        # waveform biases f (a selection such as BIC's, which drops harmonics the noise hides,
        # flips between counts and biases by several per cent); more cost only variance.  The
        # count is raised one at a time, each starting from the last one's optimum
        for h in range(1, h_cap + 1) if harmonics is None else [h_cap]:
            f, r_f = _refine(rss, grid, j, h, f)
        coef = _wls(_fit_design(tc, x, f, h_cap, degree), y, sw)[0]
        amps = np.hypot(coef[degree + 1::2], coef[degree + 2::2])
        # (starts with different counts compared by BIC)
        bic = n * math.log(max(r_f, 1e-300) / n) + (degree + 2 + 2 * h_cap) * math.log(n)
        if amps[0] >= 0.5 * amps.max() and (best is None or bic < best[1]):
            best = (f, bic, h_cap)
    return best


def _with_covariance(profile, ok, tc, x, y, sw, f, h, degree, span, rss0):
    """The fit at ``f`` with ``h`` harmonics, and its Gauss–Newton covariance: (FrequencyFit,
    each line's residual in σ) or (no fit, None)."""
    A = _fit_design(tc, x, f, h, degree)
    coef, r2 = _wls(A, y, sw)
    m = degree + 1
    hh = np.repeat(np.arange(1, h + 1), 2)
    ph = 2 * np.pi * f * tc[:, None] * hh[None, :]
    a, b = coef[m::2], coef[m + 1::2]
    d_f = (2 * np.pi * tc[:, None] * hh[None, ::2]
           * (-a[None, :] * np.sin(ph[:, ::2]) + b[None, :] * np.cos(ph[:, ::2]))).sum(axis=1)
    J = np.concatenate([A, d_f[:, None]], axis=1) * sw[:, None]
    dof = len(y) - J.shape[1]
    if dof < 1:
        return _NO_FIT, None
    try:
        cov = np.linalg.inv(J.T @ J) * (r2 / dof)
    except np.linalg.LinAlgError:
        return _NO_FIT, None
    sig_f = float(np.sqrt(max(cov[-1, -1], 0.0)))
    amp = float(np.hypot(a[0], b[0]))
    # the amplitude's σ along its own direction (a, b) of the covariance
    u = np.array([a[0], b[0]]) / max(amp, 1e-300)
    c2 = cov[m:m + 2, m:m + 2]
    sig_a = float(np.sqrt(max(u @ c2 @ u, 0.0)))
    level = float(coef[0])                  # Legendre P0: the baseline's mean over [−1, 1]
    res = np.full(len(np.asarray(profile)), np.nan)
    res[ok] = (y - A @ coef) * sw / math.sqrt(r2 / dof)
    return FrequencyFit(f, sig_f, amp, sig_a, level, float(1.0 - r2 / rss0), float(span * f), h), res


def assign_frequency(f_hat: float, sigma_hz: float, candidates_hz: Sequence[float],
                     k_sigma: float = 3.0) -> int:
    """The index of the listed frequency that an estimate ``f_hat ± sigma_hz`` identifies, −1 if
    none: it must lie within ``k_sigma`` σ of the estimate, and the next nearest more than
    ``k_sigma`` σ further away (an estimate between two candidates names neither)."""
    c = np.asarray(candidates_hz, dtype=float)
    if not (len(c) and np.isfinite(f_hat) and np.isfinite(sigma_hz) and sigma_hz >= 0):
        return -1
    d = np.abs(c - f_hat)
    order = np.argsort(d)
    i = int(order[0])
    if d[i] > k_sigma * sigma_hz:
        return -1
    if len(c) > 1 and d[order[1]] - d[i] <= k_sigma * sigma_hz:
        return -1
    return i


DECODE_REL_SIGMA = 0.002    # σ floor, relative: what the model leaves over (waveform, tone curve)
DECODE_MIN_SNR = 3.0        # the fundamental's amplitude over its σ, at least


def decode_frequency_fit(profile: np.ndarray, weights: np.ndarray | None, line_time_s: float,
                         candidates_hz: Sequence[float], *, min_explained: float = 0.5,
                         min_depth: float = 0.05, min_periods: float = 2.0,
                         k_sigma: float = 3.0) -> FrequencyDecode:
    """The id of a line profile from :func:`fit_frequency` and :func:`assign_frequency`, for
    profiles that span few periods (a small bulb's core and glow, :func:`benchmark.detect.bulbs.
    glow_profile`).  Unmodulated (index −1, no frequency) when the fundamental is shallower than
    ``min_depth`` of the level or within ``DECODE_MIN_SNR`` σ of 0; undecided (−1, the estimate
    kept) when the fit explains less than ``min_explained`` of the baseline's residual, or the
    profile spans fewer than ``min_periods`` periods (one dark band across a bright window fits
    about one period of something; stripes repeat).  σ is the fit's, floored at
    ``DECODE_REL_SIGMA`` of the frequency.  Confidence: exp(−z²/2), z the estimate's distance
    from the id in σ."""
    cands = np.asarray(candidates_hz, dtype=float)
    bad = FrequencyDecode(-1, float("nan"), 0.0, 0.0, float("nan"))
    if not len(cands) or line_time_s <= 0:
        return bad
    lo, hi = 0.75 * cands.min(), 1.25 * cands.max()
    fit = fit_frequency(profile, weights, line_time_s, (lo, hi))
    if not np.isfinite(fit.frequency_hz):
        return bad
    level = abs(fit.level)
    if fit.amplitude < min_depth * level or fit.amplitude < DECODE_MIN_SNR * fit.amplitude_sigma:
        return FrequencyDecode(-1, float("nan"), 0.0, float(fit.explained), float("nan"))
    sigma = math.hypot(fit.frequency_sigma_hz, DECODE_REL_SIGMA * fit.frequency_hz)
    out = FrequencyDecode(-1, fit.frequency_hz, 0.0, float(fit.explained), sigma)
    if fit.explained < min_explained or fit.periods < min_periods:
        return out
    i = assign_frequency(fit.frequency_hz, sigma, cands, k_sigma)
    if i < 0:
        return out
    z = (fit.frequency_hz - cands[i]) / sigma
    return FrequencyDecode(i, fit.frequency_hz, float(math.exp(-0.5 * z * z)), float(fit.explained), sigma)
