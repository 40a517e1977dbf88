"""Time-varying multipath fading: a sum-of-sinusoids tapped delay line (TS 36.101 Annex B.2; Zheng & Xiao 2003).

Model. Each tap l of a TapProfile (TS 36.101 Annex B.2.1) gets an independent gain

    g_l(t) = sqrt(P_l / M) * sum_{n=1..M} exp(j (2 pi f_d cos(alpha_ln) t + phi_ln)),
    alpha_ln = (2 pi n - pi + theta_l) / (2 M),

with theta_l and phi_ln independent and uniform on [-pi, pi). This is the stratified random-angle
sum of sinusoids of Zheng & Xiao (IEEE Trans. Commun. 51(6), 2003, eqs. 5-7), written with complex
exponentials over the half circle [0, pi) instead of their in-phase/quadrature quarter-circle form: the
angle of arrival of sinusoid n is uniform on its own stratum [(n-1) pi/M, n pi/M), so averaged over
theta the set covers [0, pi) uniformly and, for any M,

    E[g_l(t + tau) g_l(t)*] = P_l (1/pi) int_0^pi exp(j 2 pi f_d tau cos a) da = P_l J0(2 pi f_d tau),
    E[g_l(t + tau) g_l(t)] = 0,

i.e. Clarke's isotropic-scattering (Jakes) Doppler spectrum, exactly, over the ensemble of seeds. The M
Doppler frequencies of a tap are distinct and span [-f_d, f_d]. The first-order distribution is that of
a sum of M equal-amplitude random phasors: Rayleigh as M grows, with a deep-fade density low by about
1/(2M) (1.6 % at the default M = 32; 3 % at M = 16), which is why the default is 32 sinusoids.
Each realisation has time-averaged power exactly P_l (the amplitudes are deterministic), so no link
is persistently weaker than another for the same profile.

Rician. With `k_factor_db` set, the first tap becomes sqrt(K/(K+1)) P_0^(1/2) exp(j(2 pi f_d cos(theta0) t
+ phi0)) plus the diffuse sum above scaled by sqrt(1/(K+1)), phi0 uniform (Xiao, Zheng & Beaulieu, IEEE
Trans. Wireless Commun. 5(12), 2006, LOS term); theta0 (`los_aoa_rad`) defaults to 0, a LOS Doppler of +f_d.

Simplifications (stated, not hidden):
- Tap delays are rounded to the nearest sample at the channel's sample rate (at 30.72 Msps an error of at
  most 16.3 ns, a third of the 50 ns resolution of a 20 MHz signal); taps that round to the same sample
  are summed, which keeps their total power. No fractional-delay (sinc) interpolation.
- The fading is evaluated exactly on a grid of absolute sample indices m * U and linearly interpolated
  in between; U (`update_interval_samples`) defaults to the largest interval whose worst-case linear
  interpolation error of a sinusoid at f_d, (2 pi f_d U / fs)^2 / 8, stays below 1e-3 of the tap
  amplitude (-60 dB), capped at 4096 samples: 874 samples (28 us) at 500 Hz and 218 samples (7.1 us) at
  2 kHz for 30.72 Msps, i.e. many updates per SC-FDMA symbol.
- Doppler spectrum: Clarke's (one end moving among isotropic scatterers) by default, with f_d from the
  relative speed. `doppler_spectrum="v2v"` gives the mobile-to-mobile (both ends moving) spectrum of
  Akki & Haber (IEEE Trans. Veh. Technol. 35(1), 1986), autocorrelation J0(2 pi f1 tau) J0(2 pi f2 tau)
  with f1 + f2 = f_d (the maximum Doppler of the relative speed) and f2 / f1 = `v2v_speed_ratio`
  (1: equal speeds, e.g. two cars meeting head on): sinusoid n gets the frequency
  f1 cos(alpha_ln) + f2 cos(beta_ln), alpha_ln stratified as above and beta_ln independent and uniform
  on [-pi, pi) (the sum-of-sinusoids form of Patel, Stueber & Pratt, IEEE Trans. Commun. 53(6), 2005,
  with random angles), so that over the ensemble E[g(t + tau) g(t)*] = P_l J0(2 pi f1 tau) J0(2 pi f2 tau)
  exactly for any M. The Rician LOS term keeps its single Doppler f_d cos(theta0).

Time is the absolute sample index (subframe k starts at k * 30720 at 30.72 Msps), so the fading process
is a pure function of time and the seed: consecutive calls see one continuous process.
"""
from __future__ import annotations

import math
import numbers

import numpy as np
from numba import njit

from radio.channel._checks import real
from radio.channel.noise import _as_rng
from radio.channel.profiles import PROFILES, TapProfile, get_profile

__all__ = ["SPEED_OF_LIGHT_MPS", "PROFILES", "DOPPLER_SPECTRA", "FADING_MODELS", "TapProfile", "FadingChannel",
           "doppler_hz", "default_update_interval", "fading_channel"]

SPEED_OF_LIGHT_MPS = 299_792_458.0
# Clarke/Jakes (one end moving) and Akki & Haber's mobile-to-mobile spectrum (both ends moving).
DOPPLER_SPECTRA = ("clarke", "v2v")

# Grid points per block of the phasor factorisation exp(j w m) = exp(j w B b) * exp(j w r), m = b B + r:
# one complex exponential per sinusoid per B grid points, and the value at m depends only on m.
_BLOCK = 64
_INTERP_ERROR = 1e-3
_MAX_UPDATE_SAMPLES = 4096
# Samples per kernel call inside apply(): bounds the grid-gain buffer when U is small.
_CHUNK_SAMPLES = 1 << 16


def doppler_hz(relative_speed_mps: float, carrier_hz: float = 5.9e9) -> float:
    """Maximum Doppler shift f_d = v f_c / c in Hz of a relative speed v (m/s) at carrier f_c (Clarke model)."""
    v = real(relative_speed_mps, "relative_speed_mps", at_least=0)
    fc = real(carrier_hz, "carrier_hz", above=0)
    return v * fc / SPEED_OF_LIGHT_MPS


def default_update_interval(doppler_hz: float, sample_rate_hz: float) -> int:
    """Largest fading-grid interval (samples) with linear-interpolation error (w U)^2/8 <= 1e-3, w = 2 pi f_d / fs."""
    if doppler_hz <= 0:
        return _MAX_UPDATE_SAMPLES
    step = math.floor(math.sqrt(8.0 * _INTERP_ERROR) * sample_rate_hz / (2.0 * math.pi * doppler_hz))
    return int(min(max(step, 1), _MAX_UPDATE_SAMPLES))


@njit(cache=True)
def _grid_gains(grid_idx, lo, cycles_per_block, out):
    # out[l, p] = sum_s hi[l, s, b] * lo[l, s, r] for grid index m = b * B + r; hi is recomputed only when
    # the block changes, so a contiguous range costs one exponential per sinusoid per B grid points.
    n_taps, n_sin, block = lo.shape
    hi = np.empty((n_taps, n_sin), np.complex128)
    last_b = -1
    two_pi = 2.0 * np.pi
    for p in range(grid_idx.size):
        m = grid_idx[p]
        b = m // block
        r = m - b * block
        if p == 0 or b != last_b:
            for l in range(n_taps):
                for s in range(n_sin):
                    c = (cycles_per_block[l, s] * b) % 1.0
                    hi[l, s] = complex(math.cos(two_pi * c), math.sin(two_pi * c))
            last_b = b
        for l in range(n_taps):
            acc = 0j
            for s in range(n_sin):
                acc += hi[l, s] * lo[l, s, r]
            out[l, p] = acc


@njit(cache=True)
def _tdl_kernel(xr, xi, hist, delays, gains, m0, step, start, outv):
    # y[i] = sum_d g_d(start + i) x[i - delays[d]], g_d linear between grid points (m0 + j) * step.
    # xr/xi hold `hist` samples of history before x; outv is the interleaved float32 view of the output.
    # The gain at a sample is float32(g_a) + float32(slope) * float32(offset in interval): it depends on
    # the absolute sample only, so splitting a stream into calls gives bit-identical output.
    # Slices and a precomputed ramp keep the inner loop free of index arithmetic, so LLVM vectorises it.
    n = outv.size // 2
    n_delay = delays.size
    acc_r = np.empty(step, np.float32)
    acc_i = np.empty(step, np.float32)
    ramp = np.empty(step, np.float32)
    i = 0
    while i < n:
        t = start + i
        m = t // step
        j = m - m0
        off = t - m * step
        cnt = min(step - off, n - i)
        yr = acc_r[:cnt]
        yi = acc_i[:cnt]
        u = ramp[:cnt]
        for q in range(cnt):
            yr[q] = 0.0
            yi[q] = 0.0
            u[q] = np.float32(off + q)
        for d in range(n_delay):
            ga = gains[d, j]
            slope = (gains[d, j + 1] - ga) / step
            ar = np.float32(ga.real)
            ai = np.float32(ga.imag)
            br = np.float32(slope.real)
            bi = np.float32(slope.imag)
            b0 = hist + i - delays[d]
            x_r = xr[b0:b0 + cnt]
            x_i = xi[b0:b0 + cnt]
            for q in range(cnt):
                fr = ar + br * u[q]
                fi = ai + bi * u[q]
                yr[q] += fr * x_r[q] - fi * x_i[q]
                yi[q] += fr * x_i[q] + fi * x_r[q]
        for q in range(cnt):
            outv[2 * (i + q)] = yr[q]
            outv[2 * (i + q) + 1] = yi[q]
        i += cnt


def _as_sample_index(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{what} must be an integer sample index, got {value!r}")
    if int(value) < 0:
        raise ValueError(f"{what} must be >= 0, got {value}")
    return int(value)


def _as_sample_indices(values, what: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{what} must hold integer sample indices, got dtype {arr.dtype}")
    if arr.size and arr.min() < 0:
        raise ValueError(f"{what} must be >= 0")
    return arr.astype(np.int64)


class FadingChannel:
    """Time-varying Rayleigh/Rician tapped-delay-line channel on complex64 IQ (TS 36.101 B.2; Zheng & Xiao 2003).

    Parameters
    ----------
    profile : TapProfile or name in PROFILES ("flat", "EPA", "EVA", "ETU"; case-insensitive).
    doppler_hz : maximum Doppler shift f_d in Hz (>= 0; 0 gives a static random channel).
    sample_rate_hz : sample rate of the IQ passed to `apply` (30.72e6 for 20 MHz LTE).
    rng : numpy Generator, SeedSequence or integer seed; the realisation is a pure function of it.
    k_factor_db : None for Rayleigh; else the Rician K factor (dB) of the first tap.
    los_aoa_rad : angle theta0 of the LOS path to the direction of motion; LOS Doppler f_d cos(theta0).
    n_sinusoids : sinusoids per tap, M (see the module docstring for the accuracy this buys).
    doppler_spectrum : "clarke" (default) or "v2v" (both ends moving, Akki & Haber 1986; f1 + f2 = f_d).
    v2v_speed_ratio : f2 / f1 of the v2v spectrum, in [0, 1] (the slower end's speed over the faster's;
        0 is Clarke's spectrum again).
    update_interval_samples : fading grid interval U; None picks `default_update_interval`.

    `apply(x, start_sample)` convolves x (samples start_sample, start_sample+1, ...) with the channel.
    The delay line keeps the last max_delay_samples inputs: a call that continues the previous one
    (start_sample == previous start + previous length) uses them, any other call assumes silence before
    x. Output has the length of x; the tail of the last burst that would spill past it is carried into
    the next contiguous call, and lost if the next call is not contiguous (at most 154 samples for ETU).
    """

    def __init__(
        self,
        profile: TapProfile | str,
        doppler_hz: float,
        sample_rate_hz: float,
        rng,
        k_factor_db: float | None = None,
        los_aoa_rad: float = 0.0,
        n_sinusoids: int = 32,
        update_interval_samples: int | None = None,
        doppler_spectrum: str = "clarke",
        v2v_speed_ratio: float = 1.0,
    ) -> None:
        self.profile = get_profile(profile)
        fd = real(doppler_hz, "doppler_hz", at_least=0)
        fs = real(sample_rate_hz, "sample_rate_hz", above=0)
        if isinstance(n_sinusoids, bool) or not isinstance(n_sinusoids, numbers.Integral) or n_sinusoids < 1:
            raise ValueError(f"n_sinusoids must be an integer >= 1, got {n_sinusoids!r}")
        if k_factor_db is not None and not math.isfinite(float(k_factor_db)):
            raise ValueError(f"k_factor_db must be finite or None, got {k_factor_db!r}")
        if not math.isfinite(float(los_aoa_rad)):
            raise ValueError(f"los_aoa_rad must be finite, got {los_aoa_rad!r}")
        if doppler_spectrum not in DOPPLER_SPECTRA:
            raise ValueError(f"doppler_spectrum must be one of {DOPPLER_SPECTRA}, got {doppler_spectrum!r}")
        ratio = real(v2v_speed_ratio, "v2v_speed_ratio", at_least=0)
        if ratio > 1:
            raise ValueError(f"v2v_speed_ratio must be in [0, 1] (slower over faster end), got {v2v_speed_ratio!r}")
        if update_interval_samples is None:
            step = default_update_interval(fd, fs)
        else:
            if (
                isinstance(update_interval_samples, bool)
                or not isinstance(update_interval_samples, numbers.Integral)
                or update_interval_samples < 1
            ):
                raise ValueError(f"update_interval_samples must be an integer >= 1, got {update_interval_samples!r}")
            step = int(update_interval_samples)
        gen = _as_rng(rng)

        self.doppler_hz = fd
        self.sample_rate_hz = fs
        self.k_factor_db = None if k_factor_db is None else float(k_factor_db)
        self.los_aoa_rad = float(los_aoa_rad)
        self.n_sinusoids = int(n_sinusoids)
        self.update_interval_samples = step
        self.doppler_spectrum = doppler_spectrum
        self.v2v_speed_ratio = ratio

        n_taps = self.profile.n_taps
        m = self.n_sinusoids
        powers = self.profile.powers
        # Draw order is part of the reproducibility contract: theta (per tap), phi (per tap and sinusoid),
        # then the LOS phase.
        theta = gen.uniform(-np.pi, np.pi, n_taps)
        phi = gen.uniform(-np.pi, np.pi, (n_taps, m))
        los_phase = gen.uniform(-np.pi, np.pi)

        n = np.arange(1, m + 1)
        alpha = (2.0 * np.pi * n[None, :] - np.pi + theta[:, None]) / (2.0 * m)
        diffuse_amp = np.sqrt(powers / m)
        n_sin = m + (1 if self.k_factor_db is not None else 0)
        freq = np.zeros((n_taps, n_sin))
        coef = np.zeros((n_taps, n_sin), np.complex128)
        if doppler_spectrum == "v2v":
            # Drawn after the LOS phase so that Clarke realisations keep their seeds.
            beta = gen.uniform(-np.pi, np.pi, (n_taps, m))
            f1 = fd / (1.0 + ratio)
            freq[:, :m] = f1 * np.cos(alpha) + ratio * f1 * np.cos(beta)
        else:
            freq[:, :m] = fd * np.cos(alpha)
        coef[:, :m] = diffuse_amp[:, None] * np.exp(1j * phi)
        if self.k_factor_db is not None:
            k = 10.0 ** (self.k_factor_db / 10.0)
            coef[0, :m] *= np.sqrt(1.0 / (k + 1.0))
            freq[0, m] = fd * math.cos(self.los_aoa_rad)
            coef[0, m] = math.sqrt(powers[0] * k / (k + 1.0)) * np.exp(1j * los_phase)
        self._freq_hz = freq
        self._coef = coef

        # Phase advance per grid point is 2 pi f U / fs; lo holds the within-block phasors times the coefficient.
        cycles_per_grid = freq * step / fs
        r = np.arange(_BLOCK)
        self._lo = coef[:, :, None] * np.exp(2j * np.pi * cycles_per_grid[:, :, None] * r[None, None, :])
        self._cycles_per_block = cycles_per_grid * _BLOCK

        delays = np.rint(np.asarray(self.profile.delays_s) * fs).astype(np.int64)
        self.tap_delays_samples = delays
        unique = np.unique(delays)
        self.delays_samples = unique
        # Taps rounding to the same sample add up: merge[d, l] = 1 if tap l sits at delays_samples[d].
        self._merge = (unique[:, None] == delays[None, :]).astype(np.float64)
        self.max_delay_samples = int(unique[-1])
        self.reset()

    def __repr__(self) -> str:
        k = "Rayleigh" if self.k_factor_db is None else f"K={self.k_factor_db:g} dB"
        return (
            f"FadingChannel({self.profile.name}, f_d={self.doppler_hz:g} Hz ({self.doppler_spectrum}), "
            f"fs={self.sample_rate_hz:g} Hz, {k}, "
            f"M={self.n_sinusoids}, U={self.update_interval_samples})"
        )

    def reset(self) -> None:
        """Forget the delay-line history, so the next `apply` starts from silence."""
        self._history = np.zeros(self.max_delay_samples, np.complex64)
        self._next_sample: int | None = None

    def _grid(self, grid_idx: np.ndarray) -> np.ndarray:
        out = np.empty((self.profile.n_taps, grid_idx.size), np.complex128)
        _grid_gains(np.ascontiguousarray(grid_idx, dtype=np.int64), self._lo, self._cycles_per_block, out)
        return out

    def tap_gains(self, sample_index, exact: bool = False) -> np.ndarray:
        """Complex gain of each profile tap at absolute sample indices, shape (n_taps, len) (TS 36.101 B.2.1).

        By default the grid-interpolated gains that `apply` uses (in float64 here, float32 there);
        `exact=True` evaluates every sinusoid at every sample instead (the slow reference).
        """
        t = _as_sample_indices(sample_index, "sample_index")
        scalar = t.ndim == 0
        t = t.reshape(-1)
        if exact:
            out = np.empty((self.profile.n_taps, t.size), np.complex128)
            time_s = t / self.sample_rate_hz
            for l in range(self.profile.n_taps):
                phase = 2.0 * np.pi * ((self._freq_hz[l][:, None] * time_s[None, :]) % 1.0)
                out[l] = self._coef[l] @ np.exp(1j * phase)
        else:
            step = self.update_interval_samples
            m = t // step
            grid = np.unique(np.concatenate([m, m + 1]))
            g = self._grid(grid)
            pos = np.searchsorted(grid, m)
            u = (t - m * step) / step
            out = g[:, pos] + (g[:, pos + 1] - g[:, pos]) * u[None, :]
        return out[:, 0] if scalar else out

    def impulse_response(self, sample_index) -> np.ndarray:
        """Sample-spaced impulse response h[d] (rounded delays, merged taps) at absolute sample index(es).

        Shape (max_delay_samples + 1,) for a scalar index, (len, max_delay_samples + 1) for an array.
        """
        g = self.tap_gains(sample_index)
        scalar = g.ndim == 1
        g = g.reshape(self.profile.n_taps, -1)
        h = np.zeros((g.shape[1], self.max_delay_samples + 1), np.complex128)
        h[:, self.delays_samples] = (self._merge @ g).T
        return h[0] if scalar else h

    def frequency_response(self, sample_index, n_fft: int) -> np.ndarray:
        """Frequency response H[k] = sum_d h[d] exp(-j 2 pi k d / n_fft), FFT bin order, at sample index(es).

        Shape (n_fft,) for a scalar index, (len, n_fft) for an array: the genie channel of an OFDM symbol
        whose FFT window starts near that sample (the gains are frozen at that one sample).
        """
        if isinstance(n_fft, bool) or not isinstance(n_fft, numbers.Integral) or n_fft < 1:
            raise ValueError(f"n_fft must be an integer >= 1, got {n_fft!r}")
        if n_fft <= self.max_delay_samples:
            raise ValueError(
                f"n_fft ({n_fft}) must exceed the maximum tap delay ({self.max_delay_samples} samples)"
            )
        h = self.impulse_response(sample_index)
        return np.fft.fft(h, n=int(n_fft), axis=-1)

    def apply(self, x, start_sample: int = 0) -> np.ndarray:
        """Pass complex IQ x, whose first sample is absolute sample start_sample, through the channel (complex64)."""
        arr = np.asarray(x)
        if arr.ndim != 1:
            raise ValueError(f"x must be a 1-D array of IQ samples, got shape {arr.shape}")
        if not (np.issubdtype(arr.dtype, np.complexfloating) or np.issubdtype(arr.dtype, np.floating)
                or np.issubdtype(arr.dtype, np.integer)):
            raise ValueError(f"x must hold numbers, got dtype {arr.dtype}")
        start = _as_sample_index(start_sample, "start_sample")
        n = arr.size
        if n == 0:
            return np.zeros(0, np.complex64)
        hist_len = self.max_delay_samples
        history = self._history if self._next_sample == start else np.zeros(hist_len, np.complex64)
        buf = np.empty(hist_len + n, np.complex64)
        buf[:hist_len] = history
        buf[hist_len:] = arr
        xr = np.ascontiguousarray(buf.real)
        xi = np.ascontiguousarray(buf.imag)
        out = np.empty(n, np.complex64)
        outv = out.view(np.float32)
        step = self.update_interval_samples
        for c0 in range(0, n, _CHUNK_SAMPLES):
            c1 = min(n, c0 + _CHUNK_SAMPLES)
            t0 = start + c0
            m0 = t0 // step
            m1 = (start + c1 - 1) // step + 1
            gains = self._merge @ self._grid(np.arange(m0, m1 + 1, dtype=np.int64))
            _tdl_kernel(xr[c0:], xi[c0:], hist_len, self.delays_samples, gains, m0, step, t0, outv[2 * c0:2 * c1])
        self._history = buf[n:].copy()
        self._next_sample = start + n
        return out


# The small-scale fading a scenario or a link experiment names: flat Rayleigh, flat Rician (LOS term with
# its K factor) and the TS 36.101 Annex B.2 tapped delay lines, each on FadingChannel.
FADING_MODELS = ("rayleigh", "rician", "epa", "eva", "etu")


def fading_channel(name: str, doppler_hz: float, sample_rate_hz: float, rng, k_factor_db: float = 10.0,
                   **spectrum) -> FadingChannel:
    """The FadingChannel of a FADING_MODELS name (k_factor_db applies to "rician" only); `spectrum` passes
    doppler_spectrum / v2v_speed_ratio through. One mapping for the emulator, the system level and
    `hil link`."""
    if name not in FADING_MODELS:
        raise ValueError(f"fading must be one of {FADING_MODELS}, got {name!r}")
    if name in ("rayleigh", "rician"):
        return FadingChannel("flat", doppler_hz, sample_rate_hz, rng,
                             k_factor_db=k_factor_db if name == "rician" else None, **spectrum)
    return FadingChannel(name.upper(), doppler_hz, sample_rate_hz, rng, **spectrum)
