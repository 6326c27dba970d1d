"""Step 5 of :func:`benchmark.detect.detect`: LED ids for the measured blobs.

``oracle`` (:func:`oracle_ids`): each blob to the nearest expected (projected ground-truth)
centre within a gate, one blob per LED (Hungarian assignment), the rest −1.  ``decoded``
(:func:`decoded_ids`): a striped blob's line profile is turned into an id with a confidence by
:func:`benchmark.world.occ.decode_frequency` (the LED map's frequencies) or, for OOK packets,
:func:`benchmark.world.occ.decode_ook`; an id claimed by two blobs goes to the more confident one.
A small bulb (its disk spans under three periods of the highest frequency: a phone photo's
clipped core) is decoded from its core and glow (:func:`benchmark.detect.bulbs.decode_bulb`), and from
its disk's profile as above when that gives no id.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from benchmark.core.exceptions import DetectError
from benchmark.core.frames import LedMap
from benchmark.detect.background import Frame
from benchmark.detect.bulbs import decode_bulb, few_periods, glow_crop_box
from benchmark.detect.measure import Measured
from benchmark.scene import ModOok
from benchmark.world.occ import FrequencyDecode, decode_frequency, decode_ook


def frequencies(leds: LedMap | None) -> np.ndarray:
    """The LED map's frequencies (Hz; 0 for an LED without one), in its order."""
    return np.asarray(leds.frequency_hz, dtype=float) if leds is not None and len(leds) else np.zeros(0)


def max_stripe_gap(leds: LedMap | None, row_time: float) -> float | None:
    """Lines: the longest dark stripe the LED map's lowest frequency can make (None: no limit)."""
    f = frequencies(leds)
    fpos = f[f > 0]
    return (1.0 / (fpos.min() * row_time)) if (fpos.size and row_time > 0) else None


def check_decode_inputs(row_time: float, leds: LedMap | None, modulation=None, *,
                        camera: str = "camera", led_map: str = "leds") -> list[str]:
    """Refuse inputs no id can be decoded from, naming ``camera`` and ``led_map`` (a file, or the
    argument): no row time, no LED with a frequency (frequency ids), or two LEDs on one frequency
    (the decoder cannot tell them apart: one would take the other's blobs).  Returns notes: LEDs
    without a frequency, which are never identified (the map may list unmodulated lights)."""
    if not (np.isfinite(row_time) and row_time > 0):
        raise DetectError(f"{camera}: no row_time_s (the time between two sensor lines, in seconds): "
                          f"decoded ids need it; give the camera's, e.g. \"row_time_s\": 2.1e-05")
    if isinstance(modulation, ModOok):
        return []
    f = frequencies(leds)
    if not (f > 0).any():
        raise DetectError(f"{led_map}: no LED has a frequency_hz: decoded ids need each LED's "
                          "modulation frequency; add a frequency_hz column (Hz)")
    ids = np.asarray(leds.ids)
    on = np.nonzero(f > 0)[0]
    vals, counts = np.unique(f[on], return_counts=True)
    if (counts > 1).any():
        v = vals[np.argmax(counts > 1)]
        two = ids[on[f[on] == v]][:2]
        raise DetectError(f"{led_map}: led_id {two[0]} and {two[1]} share frequency_hz {v:g}: decoded "
                          "ids need a frequency of its own for each LED; give one of them another, "
                          "or leave its frequency_hz empty")
    off = ids[f <= 0]
    if len(off):
        listed = ", ".join(str(int(i)) for i in off[:10]) + (" …" if len(off) > 10 else "")
        return [f"{led_map}: led_id {listed}: no frequency_hz, so never identified"]
    return []


def oracle_ids(found: list[Measured], expected: dict[int, tuple[float, float]] | None,
               gate_px: float | None) -> tuple[np.ndarray, np.ndarray]:
    """(ids, confidences): each blob to the nearest expected centre within its gate (default:
    its radius + 2 px, at least 3 px, at most half the distance between expected centres), one
    blob per LED; the rest −1."""
    n = len(found)
    ids, conf = np.full(n, -1, dtype=int), np.zeros(n)
    if not expected:
        return ids, conf
    u = np.array([m.u for m in found])
    v = np.array([m.v for m in found])
    radius = np.array([m.radius for m in found])
    keys = list(expected.keys())
    E = np.array([expected[k] for k in keys], dtype=float).reshape(-1, 2)
    D = np.hypot(u[:, None] - E[None, :, 0], v[:, None] - E[None, :, 1])
    if len(E) > 1:
        dd = np.hypot(E[:, None, 0] - E[None, :, 0], E[:, None, 1] - E[None, :, 1])
        np.fill_diagonal(dd, np.inf)
        half = 0.5 * dd.min()
    else:
        half = np.inf
    gate = (np.full(n, float(gate_px)) if gate_px is not None
            else np.minimum(np.maximum(radius + 2.0, 3.0), max(half, 3.0)))
    cost = np.where(D <= gate[:, None], D, 1e6)
    ri, ci = linear_sum_assignment(cost)
    for i, j in zip(ri, ci):
        if cost[i, j] < 1e6:
            ids[i] = int(keys[j])
            conf[i] = 1.0
    return ids, conf


def decoded_ids(found: list[Measured], leds: LedMap | None, row_time: float, modulation=None,
                fr: Frame | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(ids, confidences, decoded frequencies, their 1σ (NaN: none)) from the striped blobs' line
    profiles: OOK packets when ``modulation`` is a :class:`benchmark.scene.ModOok`, else the LED
    map's frequencies (a small bulb's from its core and glow in ``fr``, the frame, where given);
    one blob per LED, the most confident."""
    n = len(found)
    ids, conf = np.full(n, -1, dtype=int), np.zeros(n)
    fhz, fsig = np.full(n, np.nan), np.full(n, np.nan)
    freqs = frequencies(leds)
    fpos = freqs[freqs > 0]
    if isinstance(modulation, ModOok):
        known = None if leds is None else set(int(i) for i in leds.ids)
        for k, m in enumerate(found):
            if m.profile is None:
                continue
            res = decode_ook(m.profile, m.weights, row_time, modulation.symbol_rate_hz, modulation.id_bits)
            if res.led_id >= 0 and (known is None or res.led_id in known):
                ids[k], conf[k] = res.led_id, res.confidence
    elif fpos.size:
        cand_ids = np.asarray(leds.ids)[freqs > 0]
        for k, m in enumerate(found):
            if m.profile is None:
                continue
            res = _decode_frequency(m, fr, row_time, fpos)
            fhz[k], fsig[k] = res.frequency_hz, res.frequency_sigma_hz
            if res.index >= 0:
                ids[k], conf[k] = int(cand_ids[res.index]), res.confidence
    _one_blob_per_led(ids, conf)
    return ids, conf, fhz, fsig


def _decode_frequency(m: Measured, fr: Frame | None, row_time: float, fpos: np.ndarray) -> FrequencyDecode:
    """A small bulb's frequency from its core and glow; the disk profile's when the bulb is big
    or the glow gives no id."""
    if fr is not None and m.disk is not None and few_periods(m.disk, m.axis, row_time, fpos):
        y0, y1, x0, x1 = glow_crop_box(m.disk, (fr.H, fr.W))
        crop = fr.gray(y0, y1, x0, x1).astype(np.float64)
        sat = crop + fr.black >= (np.inf if fr.saturation_dn is None else fr.saturation_dn - 0.5)
        u, v = m.disk[:2]
        res = decode_bulb(crop, sat, (u - x0, v - y0, *m.disk[2:]), m.axis, fr.sigma_px, row_time, fpos)
        if res.index >= 0:
            return res
    return decode_frequency(m.profile, m.weights, row_time, fpos)


def _one_blob_per_led(ids: np.ndarray, conf: np.ndarray) -> None:
    """An id claimed by several blobs stays with the most confident; the others become −1."""
    for lid in np.unique(ids[ids >= 0]):
        ks = np.nonzero(ids == lid)[0]
        if len(ks) > 1:
            keep = ks[np.argmax(conf[ks])]
            for k in ks:
                if k != keep:
                    ids[k] = -1
