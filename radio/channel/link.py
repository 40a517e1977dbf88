"""Per-link deterministic channel parts for the emulator: delay, fractional delay, CFO, power, noise level.

Power convention (used by every function here and by the emulator)
-------------------------------------------------------------------
IQ sample amplitudes are in sqrt(mW): a signal whose mean |x|^2 is P has a power of P mW, so 0 dBm is a
mean |x|^2 of 1 and p dBm is 10^(p/10). A loss of L dB scales amplitudes by 10^(-L/20)
(`amplitude_gain(-L)`), and receiver noise of power N dBm over the sample-rate bandwidth is complex
white noise of variance 10^(N/10) per sample (`dbm_to_mw(noise_power_dbm(fs, nf))`, to pass to
`radio.channel.noise.awgn`).

The project's SC-FDMA modulator (`radio.ofdm.ScFdmaModulator`) uses a unitary IFFT: a resource element
of grid amplitude a contributes |a|^2 / N_FFT to the mean sample power of its symbol body (Parseval;
the cyclic prefix copies a stretch of the body, so it has the same mean power on average). A full
100-RB grid of unit-energy REs therefore comes out at 1200 / 2048 = 0.586 (-2.32 dBm in this
convention), and a 10-RB PSSCH at 120 / 2048. The modulator output is not a power level; a
transmitter at p dBm calls `scale_to_power(x, p)`, which scales the subframe so that its mean power
over the transmitted part (all samples before the guard symbol 13, TS 36.211 §9.2.5; 28 528 of the
30 720 samples at 20 MHz) is p dBm. The power is the total over the occupied bandwidth, however many
RBs that is, as a UE's transmit power is.

Shadowing sign: `shadowing_db` is a loss added to the path loss (large-scale loss = PL + SF).

Delay. `propagation_delay_samples` gives d / c in samples; `fractional_delay` and `DelayLine` apply it
as an integer shift plus a 32-tap Kaiser-windowed sinc (beta = 10) for the fractional part mu. The
taps are normalised to unit DC gain. Accuracy, max |H(f) - exp(-j 2 pi f mu)| over mu in [0, 1):
-99 dB for |f| <= 0.3 fs (the +/-9 MHz of a 20 MHz LTE signal at 30.72 Msps is 0.293 fs), -92 dB
for |f| <= 0.4 fs, then it rises to -20 dB at 0.45 fs (near fs/2, where a sampled LTE signal has only
its spectral sidelobes). The float32 arithmetic adds about -125 dB. Integer delays are exact copies.
Samples after the end of x are taken as zero (they belong to the next subframe, which the caller does
not have yet), so the last ~16 outputs miss the precursor of the next subframe's first samples; in a
sidelink subframe those outputs fall in the guard symbol.

Simplifications: the delay is constant within a call (at 30 m/s relative speed it changes by 0.003
samples per subframe); the sample-clock offset that comes with a frequency offset is not modelled
(the emulator keeps every node on one sample clock).
"""
from __future__ import annotations

import math
import numbers

import numpy as np
from numba import njit

from radio.channel._checks import real
from radio.channel.noise import thermal_noise_dbm
from radio.numerology import GUARD_SYMBOL, NUMEROLOGY_20MHZ, Numerology

__all__ = [
    "SPEED_OF_LIGHT_MPS",
    "FRACTIONAL_DELAY_TAPS",
    "FRACTIONAL_DELAY_KAISER_BETA",
    "propagation_delay_samples",
    "fractional_delay_taps",
    "fractional_delay",
    "DelayLine",
    "LinkPath",
    "cfo_hz",
    "apply_cfo",
    "received_power_dbm",
    "noise_power_dbm",
    "dbm_to_mw",
    "mw_to_dbm",
    "amplitude_gain",
    "transmitted_samples",
    "mean_power_dbm",
    "power_scale",
    "scale_to_power",
    "PEAK_MARGIN_DB",
    "FILTER_SAFE_AMPLITUDE",
    "mean_and_peak_mw",
]

SPEED_OF_LIGHT_MPS = 299_792_458.0
FRACTIONAL_DELAY_TAPS = 32
FRACTIONAL_DELAY_KAISER_BETA = 10.0
# Tap k of the interpolator sits at offset k - _FD_CENTRE - mu from the interpolated instant.
_FD_CENTRE = FRACTIONAL_DELAY_TAPS // 2 - 1
# Block size of the CFO ramp factorisation exp(j w (bB + m)) = exp(j w bB) exp(j w m).
_CFO_BLOCK = 256
# Output block of the FIR kernels, in samples: a block and the inputs it reads stay in L1 across the taps.
_FIR_BLOCK = 1024
_UNIT_TAP = np.ones(1, np.float32)
_MIN_LINK_HISTORY = 64
# What a transmitter may put on air (the emulator's bound): no sample's power more than this above the
# scenario's transmit power. SC-FDMA's peak-to-average power is ~8-10 dB (a 64QAM subframe's highest
# sample is ~11 dB above its mean); 30 dB leaves room for any real waveform and keeps every sum of
# links, and a receiver's |x|^2, far inside float32.
PEAK_MARGIN_DB = 30.0
# Raw samples above this magnitude are brought to their power before the float32 filters (delay taps,
# fading gains), whose sums of products would overflow near float32's maximum (3.4e38).
FILTER_SAFE_AMPLITUDE = 1e15


def _as_iq(x, what: str = "x") -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != 1:
        raise ValueError(f"{what} must be a 1-D array of IQ samples, got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.complexfloating) or np.issubdtype(arr.dtype, np.floating)
            or np.issubdtype(arr.dtype, np.integer)) or arr.dtype == bool:
        raise ValueError(f"{what} must hold numbers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.complex64)


def _sample_index(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{what} must be an integer sample index, got {value!r}")
    if int(value) < 0:
        raise ValueError(f"{what} must be >= 0, got {value}")
    return int(value)


def propagation_delay_samples(d_m, sample_rate_hz: float):
    """Propagation delay d / c of distances d_m (m) in (fractional) samples at sample_rate_hz."""
    fs = real(sample_rate_hz, "sample_rate_hz", above=0)
    try:
        d = np.asarray(d_m, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"d_m must be distances in metres, got {d_m!r}") from None
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("d_m must be finite and >= 0")
    out = d * (fs / SPEED_OF_LIGHT_MPS)
    return float(out) if out.ndim == 0 else out


@njit(cache=True)
def _bessel_i0(x):
    # Power series sum_k ((x/2)^2)^k / (k!)^2; for x <= 10 it converges to double precision in < 40 terms.
    q = 0.25 * x * x
    term = 1.0
    total = 1.0
    for k in range(1, 200):
        term *= q / (k * k)
        total += term
        if term < 1e-17 * total:
            break
    return total


@njit(cache=True)
def _kaiser_sinc_taps(mu, n_taps, centre, beta, out):
    norm = 0.0
    for k in range(n_taps):
        t = k - centre - mu
        arg = 1.0 - (2.0 * t / n_taps) ** 2
        w = _bessel_i0(beta * math.sqrt(arg)) if arg > 0.0 else 1.0
        s = 1.0 if t == 0.0 else math.sin(math.pi * t) / (math.pi * t)
        out[k] = s * w
        norm += out[k]
    for k in range(n_taps):
        out[k] /= norm


def fractional_delay_taps(mu: float) -> np.ndarray:
    """32 Kaiser(beta=10)-windowed sinc taps h[k] = sinc(k - 15 - mu) w(k - 15 - mu), unit DC gain; delay 15 + mu."""
    m = real(mu, "mu")
    if not 0.0 <= m < 1.0:
        raise ValueError(f"mu must be in [0, 1), got {mu!r}")
    out = np.empty(FRACTIONAL_DELAY_TAPS)
    _kaiser_sinc_taps(m, FRACTIONAL_DELAY_TAPS, float(_FD_CENTRE), FRACTIONAL_DELAY_KAISER_BETA, out)
    return out


@njit(cache=True, fastmath=True, nogil=True)
def _fir_block(dst, buf_v, taps, base, c0):
    # dst[q] = sum_k taps[k] buf[base - k + (c0 + q) / 2] on complex samples stored as interleaved float32
    # (re, im), dst covering output floats c0 .. c0 + dst.size; the real taps act on both halves alike.
    # Away from the buffer's ends the taps go eight at a time, so each output is loaded and stored once
    # per eight taps rather than once per tap (the loop is load/store-bound); near the ends each tap is
    # one clipped axpy, reading indices outside buf as zero.
    w = dst.size
    m2 = buf_v.size
    nt = taps.size
    dst[:] = 0.0
    k0 = 0
    if nt % 8 == 0 and c0 + 2 * (base - (nt - 1)) >= 0 and c0 + w + 2 * base <= m2:
        k0 = nt
        for k in range(0, nt, 8):
            s = c0 + 2 * (base - k)
            h0 = taps[k]; h1 = taps[k + 1]; h2 = taps[k + 2]; h3 = taps[k + 3]
            h4 = taps[k + 4]; h5 = taps[k + 5]; h6 = taps[k + 6]; h7 = taps[k + 7]
            s0 = buf_v[s:s + w]; s1 = buf_v[s - 2:s - 2 + w]; s2 = buf_v[s - 4:s - 4 + w]
            s3 = buf_v[s - 6:s - 6 + w]; s4 = buf_v[s - 8:s - 8 + w]; s5 = buf_v[s - 10:s - 10 + w]
            s6 = buf_v[s - 12:s - 12 + w]; s7 = buf_v[s - 14:s - 14 + w]
            for q in range(w):
                dst[q] += (h0 * s0[q] + h1 * s1[q] + h2 * s2[q] + h3 * s3[q]
                           + h4 * s4[q] + h5 * s5[q] + h6 * s6[q] + h7 * s7[q])
    for k in range(k0, nt):
        h = taps[k]
        shift = 2 * (base - k)
        lo = max(c0, -shift)
        hi = min(c0 + w, m2 - shift)
        if hi <= lo:
            continue
        d = dst[lo - c0:hi - c0]
        src = buf_v[lo + shift:hi + shift]
        for q in range(hi - lo):
            d[q] += h * src[q]


@njit(cache=True, fastmath=True, nogil=True)
def _fir(buf_v, taps, base, out_v):
    # out[n] = sum_k taps[k] buf[base + n - k], in blocks of _FIR_BLOCK samples so a block and its
    # inputs stay in L1 across the taps.
    for c0 in range(0, out_v.size, 2 * _FIR_BLOCK):
        _fir_block(out_v[c0:min(out_v.size, c0 + 2 * _FIR_BLOCK)], buf_v, taps, base, c0)


@njit(cache=True, fastmath=True, nogil=True)
def _fir_rotate_add(acc_v, buf_v, taps, base, gain, cycle0, r, fine_v):
    # acc[n] += gain exp(j 2 pi (cycle0 + r n)) sum_k taps[k] buf[base + n - k]: the FIR of `_fir`, the
    # CFO ramp of `apply_cfo` (block b's phase exp(j 2 pi (cycle0 + r b B)) in float64 times the fine table
    # fine[m] = exp(j 2 pi r m), B = _FIR_BLOCK) and the sum, in one pass over each block.
    n2 = acc_v.size
    tmp = np.empty(2 * _FIR_BLOCK, np.float32)
    b = 0
    for c0 in range(0, n2, 2 * _FIR_BLOCK):
        w = min(n2, c0 + 2 * _FIR_BLOCK) - c0
        y = tmp[:w]
        _fir_block(y, buf_v, taps, base, c0)
        a = acc_v[c0:c0 + w]
        if r == 0.0:
            g = np.float32(gain)
            for q in range(w):
                a[q] += g * y[q]
        else:
            phase = 2.0 * math.pi * ((cycle0 + r * (b * _FIR_BLOCK)) % 1.0)
            cr = np.float32(gain * math.cos(phase))
            ci = np.float32(gain * math.sin(phase))
            for q in range(w // 2):
                fr = fine_v[2 * q]
                fi = fine_v[2 * q + 1]
                pr = cr * fr - ci * fi
                pi = cr * fi + ci * fr
                yr = y[2 * q]
                yi = y[2 * q + 1]
                a[2 * q] += pr * yr - pi * yi
                a[2 * q + 1] += pr * yi + pi * yr
        b += 1


def _delay(buf: np.ndarray, n_hist: int, n_out: int, delay: float) -> np.ndarray:
    """Outputs n = 0..n_out-1 of buf (whose sample n_hist is output time 0) delayed by `delay` samples."""
    i_delay = math.floor(delay)
    mu = delay - i_delay
    out = np.zeros(n_out, np.complex64)
    if mu == 0.0:
        # y[n] = buf[n_hist + n - I]: an exact copy, zeros before the buffer starts.
        first = n_hist - i_delay
        lo = max(0, -first)
        hi = min(n_out, buf.size - first)
        if hi > lo:
            out[lo:hi] = buf[first + lo:first + hi]
        return out
    taps = fractional_delay_taps(mu).astype(np.float32)
    _fir(buf.view(np.float32), taps, n_hist - i_delay + _FD_CENTRE, out.view(np.float32))
    return out


def _check_delay(delay_samples) -> float:
    d = real(delay_samples, "delay_samples")
    if d < 0:
        raise ValueError(f"delay_samples must be >= 0, got {delay_samples!r}")
    return d


def fractional_delay(x, delay_samples: float, history=None) -> np.ndarray:
    """y[n] = x(n - D): x (complex64) delayed by D = I + mu >= 0 samples, integer shift plus windowed sinc.

    `history` holds the samples just before x (oldest first); without it the signal is taken as zero
    before x. The output has the length of x; what would spill past its end is dropped (use `DelayLine`
    to carry it into the next subframe). Accuracy: see the module docstring.
    """
    arr = _as_iq(x)
    d = _check_delay(delay_samples)
    if history is None:
        return _delay(arr, 0, arr.size, d)
    hist = _as_iq(history, "history")
    return _delay(np.concatenate([hist, arr]), hist.size, arr.size, d)


class DelayLine:
    """Integer-plus-fractional delay of one link with memory across contiguous calls (windowed sinc).

    `apply(x, delay_samples, start_sample)` delays x, whose first sample is absolute sample start_sample.
    A call that continues the previous one (start_sample == previous start + previous length) uses the
    samples kept from it, so a burst delayed past the end of one subframe arrives in the next; any other
    call assumes silence before x. Keeps max_delay_samples + 32 samples of history.
    """

    def __init__(self, max_delay_samples: int = 1024) -> None:
        if (isinstance(max_delay_samples, bool) or not isinstance(max_delay_samples, numbers.Integral)
                or max_delay_samples < 0):
            raise ValueError(f"max_delay_samples must be an integer >= 0, got {max_delay_samples!r}")
        self.max_delay_samples = int(max_delay_samples)
        self._hist_len = self.max_delay_samples + FRACTIONAL_DELAY_TAPS
        self.reset()

    def reset(self) -> None:
        """Forget the history, so the next call starts from silence."""
        self._history = np.zeros(self._hist_len, np.complex64)
        self._next_sample: int | None = None

    def apply(self, x, delay_samples: float, start_sample: int) -> np.ndarray:
        """x delayed by delay_samples (<= max_delay_samples), continuing the previous call if contiguous."""
        arr = _as_iq(x)
        d = _check_delay(delay_samples)
        if d > self.max_delay_samples:
            raise ValueError(f"delay_samples ({d:g}) exceeds max_delay_samples ({self.max_delay_samples})")
        start = _sample_index(start_sample, "start_sample")
        if self._next_sample != start:
            self._history[:] = 0
        buf = np.concatenate([self._history, arr])
        out = _delay(buf, self._hist_len, arr.size, d)
        self._history = buf[buf.size - self._hist_len:].copy()
        self._next_sample = start + arr.size
        return out


class LinkPath:
    """One ordered link's propagation delay and CFO, added straight into a receiver's sum: the emulator's inner loop.

    `add_to(acc, x, delay_samples, start_sample, gain)` does acc += gain * apply_cfo(DelayLine.apply(x,
    delay_samples, start_sample), cfo_hz, sample_rate_hz, start_sample) in one pass (`_fir_rotate_add`),
    equal to that composition to float32 rounding but without its intermediate arrays. History is kept
    as in `DelayLine` (a call continuing the previous one, start_sample == previous start + length, uses
    it; any other call starts from silence). There is no delay limit: a delay longer than the kept
    history grows it, keeping what it holds (samples older than that were already dropped and count as
    zeros, which they are unless the link's delay more than doubled in one subframe).
    """

    def __init__(self, cfo_hz: float, sample_rate_hz: float) -> None:
        f = real(cfo_hz, "cfo_hz")
        fs = real(sample_rate_hz, "sample_rate_hz", above=0)
        self.cfo_hz = f
        self._r = f / fs  # cycles per sample
        self._fine = np.exp(2j * np.pi * (self._r * np.arange(_FIR_BLOCK))).astype(np.complex64)
        self._hist_len = 0
        self._buf = np.zeros(0, np.complex64)  # history (oldest first), then this call's input
        self._next_sample: int | None = None
        self._grow(_MIN_LINK_HISTORY)

    def _grow(self, hist_len: int) -> None:
        old = self._buf[:self._hist_len]
        self._hist_len = hist_len
        self._buf = np.zeros(hist_len, np.complex64)
        self._buf[hist_len - old.size:] = old

    def add_to(self, acc: np.ndarray, x, delay_samples: float, start_sample: int, gain: float) -> None:
        """acc (complex64, the length of x) += gain * CFO(x delayed by delay_samples), x starting at start_sample."""
        arr = _as_iq(x)
        if not (isinstance(acc, np.ndarray) and acc.dtype == np.complex64 and acc.shape == arr.shape
                and acc.flags.c_contiguous):
            raise ValueError(f"acc must be a contiguous complex64 array of shape {arr.shape}")
        d = _check_delay(delay_samples)
        g = real(gain, "gain")
        start = _sample_index(start_sample, "start_sample")
        if self._next_sample != start:
            self._buf[:self._hist_len] = 0
        need = math.floor(d) + FRACTIONAL_DELAY_TAPS
        if need > self._hist_len:
            self._grow(1 << math.ceil(math.log2(2 * need)))  # slack: a slowly growing delay keeps its history
        h, n = self._hist_len, arr.size
        if self._buf.size != h + n:
            self._buf = np.concatenate([self._buf[:h], np.empty(n, np.complex64)])
        self._buf[h:] = arr
        i_delay = math.floor(d)
        mu = d - i_delay
        if mu == 0.0:
            taps, base = _UNIT_TAP, h - i_delay
        else:
            taps, base = fractional_delay_taps(mu).astype(np.float32), h - i_delay + _FD_CENTRE
        cycle0 = math.fmod(self._r * float(start), 1.0)
        _fir_rotate_add(acc.view(np.float32), self._buf.view(np.float32), taps, base, g, cycle0, self._r,
                        self._fine.view(np.float32))
        self._buf[:h] = self._buf[n:]  # numpy copies overlapping slices correctly
        self._next_sample = start + n


def cfo_hz(ppm_tx: float, ppm_rx: float, fc_hz: float) -> float:
    """Carrier frequency offset (ppm_tx - ppm_rx) 1e-6 f_c in Hz seen by the receiver of a TX at ppm_tx."""
    return (real(ppm_tx, "ppm_tx") - real(ppm_rx, "ppm_rx")) * 1e-6 * real(fc_hz, "fc_hz", above=0)


def apply_cfo(x, cfo_hz: float, sample_rate_hz: float, start_sample: int = 0) -> np.ndarray:
    """y[n] = x[n] exp(j 2 pi f_cfo (start_sample + n) / fs), phase a pure function of the absolute sample.

    The start phase is (f_cfo / fs * start_sample) mod 1 cycle in float64: after 10 hours at 30.72 Msps
    (1.1e12 samples) and 1 kHz offset its error is ~1e-8 cycle, so consecutive subframes join up.
    """
    arr = _as_iq(x)
    f = real(cfo_hz, "cfo_hz")
    fs = real(sample_rate_hz, "sample_rate_hz", above=0)
    start = _sample_index(start_sample, "start_sample")
    n = arr.size
    if n == 0 or f == 0.0:
        return arr.copy()
    r = f / fs
    c0 = math.fmod(r * float(start), 1.0)
    nb = -(-n // _CFO_BLOCK)
    coarse_cycles = np.mod(c0 + (r * _CFO_BLOCK) * np.arange(nb), 1.0)
    coarse = np.exp(2j * np.pi * coarse_cycles).astype(np.complex64)
    fine = np.exp(2j * np.pi * (r * np.arange(_CFO_BLOCK))).astype(np.complex64)
    ramp = (coarse[:, None] * fine[None, :]).reshape(-1)[:n]
    ramp *= arr
    return ramp


def received_power_dbm(tx_power_dbm, path_loss_db, shadowing_db=0.0, antenna_gains_db=0.0):
    """Mean received power P_tx + G_tx + G_rx - PL - SF in dBm (shadowing as a loss); broadcasts arrays."""
    out = (np.asarray(tx_power_dbm, float) + np.asarray(antenna_gains_db, float)
           - np.asarray(path_loss_db, float) - np.asarray(shadowing_db, float))
    return out[()] if out.ndim == 0 else out


def noise_power_dbm(bandwidth_hz: float = NUMEROLOGY_20MHZ.sample_rate_hz, noise_figure_db: float = 9.0) -> float:
    """Receiver noise kTB + NF in dBm over bandwidth_hz (default: 30.72 MHz sample rate, NF 9 dB of TR 36.885 A.1.1)."""
    return thermal_noise_dbm(bandwidth_hz, noise_figure_db)


def dbm_to_mw(p_dbm):
    """10^(p/10): a power in dBm as mW, i.e. as mean |x|^2 in this module's sqrt(mW) IQ convention."""
    out = 10.0 ** (np.asarray(p_dbm, float) / 10.0)
    return out[()] if out.ndim == 0 else out


def mw_to_dbm(p_mw):
    """10 log10(p): a power in mW (mean |x|^2) as dBm; p must be > 0."""
    p = np.asarray(p_mw, float)
    if np.any(~(p > 0)):
        raise ValueError("p_mw must be > 0")
    out = 10.0 * np.log10(p)
    return out[()] if out.ndim == 0 else out


def amplitude_gain(gain_db):
    """10^(g/20): the IQ amplitude factor of a power gain of g dB (a loss L is amplitude_gain(-L))."""
    out = 10.0 ** (np.asarray(gain_db, float) / 20.0)
    return out[()] if out.ndim == 0 else out


def transmitted_samples(numerology: Numerology = NUMEROLOGY_20MHZ) -> int:
    """Samples of a sidelink subframe before the guard symbol 13 (TS 36.211 §9.2.5): 28 528 at 20 MHz."""
    if not isinstance(numerology, Numerology):
        raise ValueError(f"numerology must be a radio.numerology.Numerology, got {type(numerology).__name__}")
    return numerology.symbol_start(GUARD_SYMBOL)


def _active(x, numerology: Numerology | None) -> tuple[np.ndarray, int]:
    arr = _as_iq(x)
    if numerology is None:
        return arr, arr.size
    n = transmitted_samples(numerology)
    if arr.size != numerology.samples_per_subframe:
        raise ValueError(
            f"x must be one subframe of {numerology.samples_per_subframe} samples for this numerology, "
            f"got {arr.size} (pass numerology=None to use every sample)"
        )
    return arr, n


@njit(cache=True, fastmath=True, nogil=True)
def _sum_squares(v):
    # sum v[q]^2 of float32 values, accumulated in float64.
    total = 0.0
    for q in range(v.size):
        total += np.float64(v[q]) * v[q]
    return total


def mean_and_peak_mw(x, numerology: Numerology | None = NUMEROLOGY_20MHZ) -> tuple[float, float]:
    """(mean |x|^2 over the transmitted part before the guard symbol, a bound on max |x|^2 over every
    sample, at most 3 dB above it), in mW.

    The emulator's check of what a transmitter puts on air (`PEAK_MARGIN_DB`); the sum in float64.
    """
    arr, n = _active(x, numerology)
    if arr.size == 0 or n == 0:
        raise ValueError("x has no samples")
    v = arr.view(np.float32)
    # The peak from the largest I or Q component: |x|^2 <= 2 max(|I|, |Q|)^2, an upper bound within
    # 3 dB, from numpy's SIMD max and min (cheaper than a squared-magnitude pass).
    top = max(float(v.max()), -float(v.min()))
    return _sum_squares(v[:2 * n]) / n, 2.0 * top * top


def mean_power_dbm(x, numerology: Numerology | None = NUMEROLOGY_20MHZ) -> float:
    """Mean |x|^2 in dBm over the transmitted part of a subframe (before the guard symbol; all if numerology=None)."""
    arr, n = _active(x, numerology)
    if n == 0:
        raise ValueError("x has no samples")
    p = _sum_squares(arr[:n].view(np.float32)) / n
    if p <= 0:
        raise ValueError("x is all zeros: its power is -inf dBm")
    return 10.0 * math.log10(p)


def power_scale(x, power_dbm: float, numerology: Numerology | None = NUMEROLOGY_20MHZ) -> float:
    """The amplitude factor that brings x's mean power over the transmitted part (before the guard symbol) to power_dbm."""
    p = real(power_dbm, "power_dbm")
    return 10.0 ** ((p - mean_power_dbm(x, numerology)) / 20.0)


def scale_to_power(x, power_dbm: float, numerology: Numerology | None = NUMEROLOGY_20MHZ) -> np.ndarray:
    """x (complex64) scaled so its mean power over the transmitted part (before the guard symbol) is power_dbm."""
    arr = _as_iq(x)
    return arr * np.float32(power_scale(arr, power_dbm, numerology))
