"""The sensor's per-pixel noise chain (EMVA 1288 stages 2–5 of :mod:`benchmark.sensor`) as one
fused, multi-threaded Dr.Jit LLVM kernel.

Why: a full-resolution frame is 12.8 M pixels, most of them dark (paper-sim: 99 % below 8 mean
e⁻, the median 0.26 e⁻).  The numpy chain made ~20 passes over frame-sized arrays and drew the
Poisson counts in three regimes through gathers and scatters: 0.7–1.3 s of CPU per frame, more
than the frame's share of the rendering.  This kernel reads the radiance, the electron map and the
DSNU map once and writes the DN once, on all cores (~0.05 s per frame).

Per pixel, with the mean electrons ``μ = L · electron_map + dark current · t_exp``:

- the shot noise and dark current are one Poisson(μ) count (independent Poisson counts add),
  drawn *exactly*: by inversion (sequential search of the CDF from 0) below :data:`PTRS_MIN_E`,
  by Hörmann's transformed rejection with squeeze (PTRS, the method numpy uses for means ≥ 10;
  acceptance test in float64) up to :data:`NORMAL_MIN_E`, and above it as the normal
  approximation N(μ, μ) (skew 1/√μ ≤ 0.045) merged with the read noise into one normal draw;
- read noise N(0, read_noise_e²) (Box–Muller), DSNU (the fixed per-pixel offset), full-well clip,
  gain, black level, rounding and clipping to the ADC's range.  Blooming needs the excess charge
  of whole lines, so :meth:`benchmark.sensor.Sensor.capture_raw` asks this kernel for the
  electrons of the (rare) lines holding a saturated pixel and blooms them in numpy.

Randomness is counter-based (Philox4x32, 7 rounds): pixel ``i``'s draws are a function of the
frame's 64-bit key (drawn from the frame's numpy generator) and ``i`` alone, so the result does
not depend on the thread count, and recomputing a subset of pixels (the bloom lines) gives the
very same draws.

The kernel needs Dr.Jit's LLVM backend (LLVM >= 17; see :mod:`benchmark.render.variant`).  Without
it, or with ``OCCBENCH_SENSOR_KERNEL=numpy``, the sensor falls back to its numpy chain: the same
physics, other random draws (so other bytes, each deterministic).
"""
from __future__ import annotations

import math
import os
import threading

import numpy as np

NORMAL_MIN_E = 500.0     # mean e⁻ from which shot noise is drawn as its normal approximation
PTRS_MIN_E = 10.0        # below this mean, Poisson by inversion (PTRS is valid from 10)
INVERSION_MAX_K = 100    # float32 CDF: a tail under ~1e-7 (P(X > 100 | μ < 10) < 1e-50) ends it
INVERSION_UNROLLED = 3   # inversion steps without a loop (P(X > 3 | μ = 0.26) = 1e-4)
BAD_DN = 0xFFFFFFFF      # the DN of a pixel whose radiance is not finite and non-negative

_lock = threading.Lock()
_available: bool | None = None
#: held while Dr.Jit traces and runs this kernel.  The frames of a pose run in threads; a kernel
#: launch already uses every core, so serialising them costs little, and two threads recording
#: symbolic loops at once is the one piece of shared JIT state in the frame path (a frame once
#: came out differently with frames in threads than without, in one run of the test suite, not
#: reproduced in ~90 processes since)
JIT_LOCK = threading.RLock()


def available() -> bool:
    """Whether the kernel can run: Dr.Jit's LLVM backend with an LLVM >= 17 (checked once; the
    library is chosen as :func:`benchmark.render.variant.setup_variant` chooses it, since an older
    one aborts the process), and ``OCCBENCH_SENSOR_KERNEL`` is not ``numpy``."""
    global _available
    if os.environ.get("OCCBENCH_SENSOR_KERNEL", "").strip().lower() == "numpy":
        return False
    with _lock:
        if _available is None:
            from benchmark.render.variant import find_libllvm
            lib = os.environ.get("DRJIT_LIBLLVM_PATH") or find_libllvm()
            ok = False
            if lib:
                os.environ.setdefault("DRJIT_LIBLLVM_PATH", lib)
                try:
                    import drjit as dr
                    ok = bool(dr.has_backend(dr.JitBackend.LLVM))
                except Exception:           # no usable LLVM: the numpy chain serves
                    ok = False
            _available = ok
        return _available


def to_jit(a: np.ndarray):
    """A flat float32 Dr.Jit LLVM array of ``a`` (for the fixed maps, converted once per sensor)."""
    import drjit.llvm as L
    return L.Float(np.ascontiguousarray(a, dtype=np.float32).reshape(-1))


def expose(radiance, electron_map, dsnu_map, key: int, spec, max_dn: int,
           index: np.ndarray | None = None, electrons: bool = False) -> np.ndarray:
    """The noisy frame of the flat float32 ``radiance``: uint32 DN (:data:`BAD_DN` where the
    radiance is not finite and non-negative), or with ``electrons`` the float32 charge in e⁻
    before the full-well clip (noise and DSNU included).

    ``electron_map`` and ``dsnu_map`` are flat arrays of the same pixels (numpy, or Dr.Jit from
    :func:`to_jit`); ``index`` gives their pixel numbers in the frame (default 0..n-1), which
    seed their draws; ``key`` is the frame's 64-bit random key; ``spec`` a ``SensorSpec``.
    """
    with JIT_LOCK:
        return _expose(radiance, electron_map, dsnu_map, key, spec, max_dn, index, electrons)


def _expose(radiance, electron_map, dsnu_map, key, spec, max_dn, index, electrons):
    import drjit as dr
    import drjit.llvm as L

    Lr = L.Float(np.ascontiguousarray(radiance, dtype=np.float32).reshape(-1))
    n = dr.width(Lr)
    idx = dr.arange(L.UInt32, n) if index is None else L.UInt32(np.asarray(index, np.uint32))
    emap = electron_map if isinstance(electron_map, L.Float) else to_jit(electron_map)
    dsnu = dsnu_map if isinstance(dsnu_map, L.Float) else to_jit(dsnu_map)
    k64 = dr.opaque(L.UInt64, int(key) % (1 << 64))     # opaque: one compiled kernel for all keys

    ok = (Lr >= 0) & (Lr < math.inf)                     # (NaN fails both)
    mu = dr.maximum(Lr * emap, 0.0)
    dark = spec.dark_current_e_per_s * spec.exposure_s
    if dark > 0:
        mu = mu + dark
    mu = dr.select(ok, mu, 0.0)
    r = L.Philox4x32(k64, idx, 0).next_float32x4()       # draw 0: inversion u, Box–Muller pair

    # Poisson by inversion: X = min{k : u <= F(k)}, the pmf p(k) = p(k-1) μ / k.  The first
    # INVERSION_UNROLLED steps are unrolled with constant 1/k (no division, no loop test: most
    # pixels stop there), the rest runs in a loop
    small = mu < PTRS_MIN_E
    u = r[0]
    p = dr.exp(-mu)
    F = L.Float(p)
    k_inv = L.Float(0.0)
    for j in range(1, INVERSION_UNROLLED + 1):
        k_inv = dr.select(u > F, float(j), k_inv)
        p = p * (mu * (1.0 / j))
        F = F + p

    def inv_cond(k, p, F):
        return small & (u > F) & (k < INVERSION_MAX_K)

    def inv_body(k, p, F):
        k = k + 1.0
        p = p * mu / k
        return k, p, F + p

    k_inv, _, _ = dr.while_loop((k_inv, p, F), inv_cond, inv_body)

    # PTRS (W. Hörmann, "The transformed rejection method for generating Poisson random
    # variables", 1993), as numpy's legacy and Generator samplers implement it; attempt j draws
    # Philox counter j + 1
    mid = ~small & (mu < NORMAL_MIN_E)

    def ptrs_cond(k, live, j):
        return live

    def ptrs_body(k, live, j):
        # (the constants are computed in the loop: only the rare packets with a live lane pay)
        b = 0.931 + 2.53 * dr.sqrt(mu)
        a = -0.059 + 0.02483 * b
        vr = 0.9277 - 3.6224 / (b - 2.0)
        q = L.Philox4x32(k64, idx, j).next_float32x4()
        U, V = q[0] - 0.5, q[1]
        us = 0.5 - dr.abs(U)
        kn = dr.floor((2.0 * a / us + b) * U + mu + 0.43)
        quick = (us >= 0.07) & (V <= vr)
        reject = (kn < 0) | ((us < 0.013) & (V > us))
        lhs = L.Float64(dr.log(V) + dr.log(1.1239 + 1.1328 / (b - 3.4)) - dr.log(a / (us * us) + b))
        kn64, mu64 = L.Float64(kn), L.Float64(mu)
        full = ~reject & (lhs <= -mu64 + kn64 * dr.log(mu64) - dr.lgamma(kn64 + 1.0))
        take = live & (quick | full)
        return dr.select(take, kn, k), live & ~take, j + 1

    k_ptrs, _, _ = dr.while_loop((L.Float(0.0), L.Bool(mid), L.UInt32(1)), ptrs_cond, ptrs_body)

    big = ~small & ~mid
    rn = float(spec.read_noise_e)
    z = dr.sqrt(-2.0 * dr.log(1.0 - r[1])) * dr.cos((2.0 * math.pi) * r[2])   # 1 − u ∈ (0, 1]
    e = dr.select(small, k_inv, dr.select(big, mu, k_ptrs))
    sd = dr.select(big, dr.sqrt(mu + rn * rn), rn)
    e = e + z * sd + dsnu
    if electrons:
        e = dr.select(ok, e, math.nan)
        dr.eval(e)
        return np.array(e, dtype=np.float32)
    e = dr.minimum(e, float(spec.full_well_e))
    v = dr.clip(dr.floor(e * float(spec.gain_dn_per_e) + float(spec.black_level_dn + 0.5)), 0.0,
                float(max_dn))
    dn = dr.select(ok, L.UInt32(v), BAD_DN)
    dr.eval(dn)
    return dn.numpy()
