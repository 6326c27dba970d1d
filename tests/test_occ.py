"""LED modulation waveforms (analytic exposure means) and decoding from line profiles."""
from __future__ import annotations

import numpy as np
import pytest

from benchmark.world.occ import (
    HEADER,
    ChipSequence,
    SquareWave,
    decode_frequency,
    decode_ook,
    led_waveforms,
    line_weights,
    ook_packet,
    packet_chips)
from benchmark.scene import ModFrequency, ModOok


def sampled_mean(wave, a, b, n=400001):
    return wave.value(np.linspace(a, b, n)).mean()


@pytest.mark.parametrize("duty", [0.2, 0.5, 0.8])
def test_square_wave_exposure_mean_is_exact(duty):
    w = SquareWave(2500.0, duty, 1.3e-4)
    g = np.random.default_rng(0)
    for _ in range(20):
        a = g.uniform(0, 0.01)
        b = a + g.uniform(1e-6, 2e-3)
        assert w.mean(a, b) == pytest.approx(sampled_mean(w, a, b), abs=2e-5)
    # long windows average to the duty
    assert w.mean(0.0, 1.0) == pytest.approx(duty, abs=1e-3)


def test_chip_sequence_exposure_mean_is_exact():
    chips = ook_packet(37, 6)
    w = ChipSequence(chips, 1 / 4000, 3.1e-4)
    g = np.random.default_rng(1)
    for _ in range(20):
        a = g.uniform(0, 0.02)
        b = a + g.uniform(1e-6, 8e-3)
        assert w.mean(a, b) == pytest.approx(sampled_mean(w, a, b), abs=2e-5)
    assert w.mean(0.0, len(chips) / 4000 * 7) == pytest.approx(chips.mean(), abs=1e-9)


def test_ook_packet_layout():
    p = ook_packet(0b101101, 6)
    assert len(p) == packet_chips(6) == 6 + 2 * 7
    assert list(p[:6]) == list(HEADER)
    bits = [1 if (a, b) == (1, 0) else 0 for a, b in p[6:].reshape(-1, 2)]
    assert all(a != b for a, b in p[6:].reshape(-1, 2))          # Manchester
    assert bits[:6] == [1, 0, 1, 1, 0, 1] and bits[6] == sum(bits[:6]) % 2
    with pytest.raises(ValueError):
        ook_packet(64, 6)


def test_waveforms_from_modulation_are_seeded():
    m = ModFrequency(type="frequency", frequencies_hz=[2000.0, 2500.0], duty=0.4)
    a = led_waveforms(m, [0, 1], seed=3)
    b = led_waveforms(m, [0, 1], seed=3)
    assert a[1] == b[1] and a[1].frequency_hz == 2500.0 and a[1].duty == 0.4
    assert a[0].phase_s != led_waveforms(m, [0], seed=4)[0].phase_s
    o = led_waveforms(ModOok(type="ook", symbol_rate_hz=4000.0, id_bits=6), [5], seed=3)[5]
    assert np.array_equal(o.chips, ook_packet(5, 6))


CANDS = np.arange(2000.0, 6001.0, 500.0)
LUX = np.array([2000.0, 2500.0, 3000.0, 3500.0, 4000.0])      # Luxapose's five ids


def harsh_profile(g, f, line_time, periods):
    """A real-photo-like line profile: unknown phase and duty, exposure blur, saturation, blooming
    blur, noise, sometimes a gamma curve; ``periods`` stripe periods across the blob."""
    n = int(np.ceil(periods / (f * line_time)))
    duty = g.uniform(0.3, 0.7)
    wave = SquareWave(f, duty, g.uniform(0, 1 / f))
    y = line_weights(wave, n, g.uniform(0, 1), line_time, g.uniform(0.05, 0.5) / f)
    y = np.minimum(g.uniform(0.5, 3.0) * y + 0.05, 1.0)           # saturated cores
    y = np.convolve(y, [0.15, 0.7, 0.15], "same")                  # blooming / JPEG blur
    y = y + g.normal(0, 0.02, n)
    if g.uniform() < 0.5:
        y = np.clip(y, 0, 1) ** (1 / 2.2)
    x = np.linspace(-1, 1, n)
    chord = 50 * np.sqrt(np.clip(1 - x * x, 0, 1)) + 1e-3         # a disk's chord lengths
    return y, chord


@pytest.mark.parametrize("line_time", [1e-5, 2e-5])
def test_frequency_ids_from_three_periods(line_time):
    """≥ 99 % correct with three stripe periods, ids 500 Hz apart, harsh real-photo conditions."""
    g = np.random.default_rng(7)
    ok = n = 0
    for _ in range(300):
        k = int(g.integers(len(CANDS)))
        y, w = harsh_profile(g, CANDS[k], line_time, 3.0)
        r = decode_frequency(y, w, line_time, CANDS)
        n += 1
        ok += r.index == k
        if r.index == k:
            assert abs(r.frequency_hz - CANDS[k]) < 150
    assert ok / n >= 0.99, ok / n


def test_frequency_unmodulated_is_unknown():
    g = np.random.default_rng(8)
    for _ in range(50):
        y = 0.8 + g.normal(0, 0.01, 60)
        assert decode_frequency(y, None, 1e-5, CANDS).index == -1


def test_frequency_single_dark_band_is_unknown():
    """One dark band across a bright blob (a window's frame between two panes) spans about a period
    of some candidate, and is no stripe pattern; the same band repeated is."""
    line_time = 2.1e-5
    for dark in (8, 10, 12, 14):
        y = np.full(2 * dark + 6, 0.9)
        y[dark // 2 + 3:dark // 2 + 3 + dark] = 0.05
        assert decode_frequency(y, None, line_time, LUX).index == -1, dark
    f = LUX[1]
    y = line_weights(SquareWave(f, 0.5, 0.0), int(3.0 / (f * line_time)), 0.0, line_time, 1e-5)
    assert LUX[decode_frequency(y, None, line_time, LUX).index] == f


def test_frequency_confidence_is_high_when_clean():
    f = 3500.0
    y = line_weights(SquareWave(f, 0.5, 1e-5), 120, 0.3, 1e-5, 2e-5)
    r = decode_frequency(y, None, 1e-5, CANDS)
    assert CANDS[r.index] == f and r.confidence > 0.9 and abs(r.frequency_hz - f) < 20


@pytest.mark.parametrize("symbol_rate, line_time", [(4000.0, 2e-5), (8000.0, 1e-5)])
def test_ook_decodes_ids(symbol_rate, line_time):
    """Packets: header correlation + Manchester, unknown phase, ≥ 99 % over random ids."""
    g = np.random.default_rng(9)
    bits = 6
    chip_lines = 1 / (symbol_rate * line_time)
    ok = 0
    trials = 60
    for _ in range(trials):
        led = int(g.integers(0, 2 ** bits))
        wave = ChipSequence(ook_packet(led, bits), 1 / symbol_rate, g.uniform(0, 1))
        n = int(np.ceil(packet_chips(bits) * chip_lines * g.uniform(1.05, 1.6)))
        y = line_weights(wave, n, g.uniform(0, 1), line_time, 0.3 / symbol_rate)
        y = np.minimum(1.5 * y, 1.0) + g.normal(0, 0.03, n)
        r = decode_ook(y, None, line_time, symbol_rate, bits)
        ok += r.led_id == led
    assert ok / trials >= 0.99


def test_ook_too_short_is_unknown():
    wave = ChipSequence(ook_packet(9, 6), 1 / 4000, 0.0)
    y = line_weights(wave, 100, 0.1, 2e-5, 5e-5)            # 100 lines < one 250-line packet
    assert decode_ook(y, None, 2e-5, 4000.0, 6).led_id == -1
