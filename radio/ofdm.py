"""SC-FDMA baseband of the LTE-V2X sidelink: transform precoding (TS 36.211 §5.3.3 via §9.3.4/§9.4.4)
and the SC-FDMA signal of 36.211 §5.6 via §9.9, normal cyclic prefix.

Conventions
- Resource grid: (14, 12 N_RB) complex, column k = 0 is the lowest subcarrier of PRB 0, row l the
  SC-FDMA symbol of the subframe. Symbol 13 is the guard period (§9.2.5) and is sent as zeros.
- Subcarrier k sits at (k - 12 N_RB / 2 + 1/2) * 15 kHz (the half-subcarrier shift of §5.6).
- The IFFT and FFT are unitary (norm="ortho"): the energy of a symbol's N_FFT time samples equals the
  energy of its resource elements, so noise of variance N0 per time sample is noise of variance N0 per
  resource element after the receiver. Link SNR is Es/N0 per resource element with unit-energy REs.
"""
from __future__ import annotations

import numpy as np
import scipy.fft as sfft
from numba import njit

from radio.numerology import SYMBOLS_PER_SUBFRAME, GUARD_SYMBOL, Numerology

__all__ = [
    "transform_precode",
    "transform_deprecode",
    "ScFdmaModulator",
    "ScFdmaDemodulator",
    "check_subframe_samples",
    "is_dft_size",
    "unitary_fft",
]


def _pocketfft_c2c():
    """scipy's pocketfft transform without the scipy.fft front end (~3 us of dispatch per call, which
    counts for the receiver's small transforms), if this scipy has it with the expected signature."""
    try:
        from scipy.fft._pocketfft.pypocketfft import c2c
        probe = np.arange(8, dtype=np.complex64).reshape(2, 4)
        if np.allclose(c2c(probe, (1,), True, 1, None, 1), sfft.fft(probe, axis=1, norm="ortho")):
            return c2c
    except (ImportError, TypeError, ValueError):
        pass
    return None


_C2C = _pocketfft_c2c()


def unitary_fft(a: np.ndarray, forward: bool = True, in_place: bool = False) -> np.ndarray:
    """Unitary (norm="ortho") FFT, or inverse FFT, along the last axis of a complex64/complex128 array;
    with in_place the result overwrites a (which must then be C-contiguous)."""
    if _C2C is not None:
        return _C2C(a, (a.ndim - 1,), forward, 1, a if in_place else None, 1)
    transform = sfft.fft if forward else sfft.ifft
    return transform(a, axis=-1, norm="ortho", overwrite_x=in_place)


def is_dft_size(m: int) -> bool:
    """True when M = 2^a 3^b 5^c, the transform precoding sizes of 36.211 §5.3.3."""
    if m < 1:
        return False
    for f in (2, 3, 5):
        while m % f == 0:
            m //= f
    return m == 1


def _check_precoding_input(x, what: str) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim < 1 or x.shape[-1] == 0:
        raise ValueError(f"{what} must have at least one dimension of M > 0 subcarriers, got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.number):
        raise ValueError(f"{what} must be numeric, got dtype {x.dtype}")
    m = x.shape[-1]
    if not is_dft_size(m):
        raise ValueError(f"{what}: M = {m} is not 2^a 3^b 5^c (36.211 §5.3.3)")
    return x.astype(np.complex64, copy=False)


def transform_precode(x) -> np.ndarray:
    """z(l M + k) = 1/sqrt(M) sum_i x(l M + i) exp(-j 2 pi i k / M) along the last axis (36.211 §5.3.3)."""
    return unitary_fft(_check_precoding_input(x, "transform_precode input"), True)


def transform_deprecode(y) -> np.ndarray:
    """Inverse of transform_precode: unitary IDFT of size M along the last axis (36.211 §5.3.3)."""
    return unitary_fft(_check_precoding_input(y, "transform_deprecode input"), False)


def check_subframe_samples(samples, numerology: Numerology, what: str = "samples") -> np.ndarray:
    """Validate one subframe of receiver input: 1-D, exactly 15 N_FFT finite complex values; as complex64."""
    n = numerology.samples_per_subframe
    a = np.asarray(samples)
    if a.ndim != 1:
        raise ValueError(f"{what} must be a 1-D array of {n} complex samples, got shape {a.shape}")
    if a.shape[0] != n:
        raise ValueError(f"{what} must hold exactly {n} complex samples (one subframe), got {a.shape[0]}")
    if not np.iscomplexobj(a):
        raise ValueError(f"{what} must be complex (I/Q), got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.complex64)
    if not all_finite(a.view(np.float32)):
        raise ValueError(f"{what} contains NaN or infinite values")
    return a


# Kernels index slices with provably non-negative indices: numba would otherwise emit a wrap-around
# select per access, and LLVM vectorises nothing (see radio/coding/_turbo_kernels.py).
_KERNEL = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy", fastmath=True)


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy", fastmath={"reassoc", "nsz", "contract"})
def all_finite(xf: np.ndarray) -> bool:
    """True when no entry of the 1-D float array is NaN or infinite: sum(x * 0) is 0 exactly then, and
    NaN otherwise (no finite-math flags, so the product is not folded to 0)."""
    zero = np.zeros(1, xf.dtype)[0]
    acc = zero
    for i in range(xf.size):
        acc += xf[i] * zero
    return acc == zero


def _check_numerology(num: Numerology) -> None:
    if not isinstance(num, Numerology):
        raise ValueError(f"numerology must be a radio.numerology.Numerology, got {type(num).__name__}")
    # 160 N/2048 and 144 N/2048 are whole samples only when N_FFT is a multiple of 128.
    if num.n_rb < 1 or num.n_subcarriers >= num.n_fft or num.n_fft % 128:
        raise ValueError(f"unsupported numerology {num}: need 12 N_RB < N_FFT and N_FFT a multiple of 128")


_SYMBOLS_PER_SLOT = SYMBOLS_PER_SUBFRAME // 2
# Symbols actually on air per slot: the second slot loses its last symbol to the guard period.
_SENT_PER_SLOT = (_SYMBOLS_PER_SLOT, GUARD_SYMBOL - _SYMBOLS_PER_SLOT)


class _SlotLayout:
    """Within a slot the symbol bodies are evenly spaced by N + N_CP; only the first CP is longer."""

    def __init__(self, num: Numerology):
        self.n = num.n_fft
        self.cp_first = num.cp_length(0)
        self.cp = num.cp_length(1)
        self.stride = self.n + self.cp
        self.slot_len = self.cp_first + self.n + (_SYMBOLS_PER_SLOT - 1) * self.stride

    def body_start(self, slot: int) -> int:
        return slot * self.slot_len + self.cp_first


@njit(**_KERNEL)
def _demod_windows(x, starts, rot, head, out):
    """out[l, m] = x[starts[l] + m] rot[m] for m < head, and x[starts[l] + m - N] rot[m] after: each FFT
    window read circularly rotated, its last N - head samples taken from the end of the cyclic prefix."""
    n = rot.size
    tail = n - head
    for l in range(starts.size):
        s = starts[l]
        o = out[l]
        xa = x[s: s + head]
        for m in range(head):
            o[m] = xa[m] * rot[m]
        xb = x[s - tail: s]
        ob = o[head:]
        rb = rot[head:]
        for m in range(tail):
            ob[m] = xb[m] * rb[m]


@njit(**_KERNEL)
def _mod_samples(time, bases, cps, ramp_body, ramp_cp, out):
    """Symbol l at out[bases[l] - cps[l] .. bases[l] + N): its CP (the body's last cps[l] samples) and
    body, times the half-subcarrier ramp; ramp_cp[i] is the ramp at m = i - len(ramp_cp) before the body."""
    n = ramp_body.size
    n_ramp = ramp_cp.size
    for l in range(bases.size):
        b = bases[l]
        cp = cps[l]
        src = time[l]
        body = out[b: b + n]
        for m in range(n):
            body[m] = src[m] * ramp_body[m]
        head = out[b - cp: b]
        tail = src[n - cp: n]
        r = ramp_cp[n_ramp - cp: n_ramp]
        for i in range(cp):
            head[i] = tail[i] * r[i]


class ScFdmaModulator:
    """Resource grid to SC-FDMA samples of one subframe (36.211 §5.6 via §9.9), normal CP, unitary IFFT.

    s_l(m) = 1/sqrt(N) sum_k a(k, l) exp(j 2 pi (k - K/2 + 1/2) m / N) for m = -N_CP,l .. N - 1 (K = 12 N_RB),
    symbols laid out back to back; the guard symbol 13 (CP included) is all zeros.
    """

    def __init__(self, numerology: Numerology):
        _check_numerology(numerology)
        self.numerology = numerology
        self._layout = _SlotLayout(numerology)
        n = numerology.n_fft
        self._half = numerology.n_subcarriers // 2
        # The half-subcarrier shift is the time-domain ramp exp(j pi m / N), m counted from the end of the
        # CP; it runs through the CP too and is not N-periodic, so the CP is minus the symbol's tail.
        self._ramp_body = np.exp(1j * np.pi * np.arange(n) / n).astype(np.complex64)
        lay = self._layout
        # exp(j pi m / N) for m = -N_CP,first .. -1; a shorter CP uses the last N_CP entries.
        self._ramp_cp = np.exp(1j * np.pi * np.arange(-lay.cp_first, 0) / n).astype(np.complex64)
        sent = [(slot, i) for slot, n_sent in enumerate(_SENT_PER_SLOT) for i in range(n_sent)]
        self._bases = np.array([lay.body_start(slot) + i * lay.stride for slot, i in sent], dtype=np.int64)
        self._cps = np.array([lay.cp_first if i == 0 else lay.cp for _, i in sent], dtype=np.int64)
        self._guard_start = int(self._bases[-1] + n)

    def modulate(self, grid) -> np.ndarray:
        """(14, 12 N_RB) resource grid -> (15 N_FFT,) complex64 samples of one subframe."""
        k_total = self.numerology.n_subcarriers
        g = np.asarray(grid)
        if g.shape != (SYMBOLS_PER_SUBFRAME, k_total):
            raise ValueError(f"grid must have shape ({SYMBOLS_PER_SUBFRAME}, {k_total}), got {g.shape}")
        if not np.issubdtype(g.dtype, np.number):
            raise ValueError(f"grid must be numeric, got dtype {g.dtype}")
        g = np.ascontiguousarray(g, dtype=np.complex64)
        if not all_finite(g.view(np.float32).reshape(-1)):
            raise ValueError("grid contains NaN or infinite values")
        half = self._half
        n = self._layout.n
        freq = np.empty((GUARD_SYMBOL, n), dtype=np.complex64)
        freq[:, :half] = g[:GUARD_SYMBOL, half:]       # k - K/2 = 0 .. K/2 - 1 -> bins 0 ..
        freq[:, half:n - half] = 0
        freq[:, n - half:] = g[:GUARD_SYMBOL, :half]   # k - K/2 = -K/2 .. -1 -> bins N - K/2 ..
        time = unitary_fft(freq, False, in_place=True)
        out = np.empty(self.numerology.samples_per_subframe, dtype=np.complex64)
        _mod_samples(time, self._bases, self._cps, self._ramp_body, self._ramp_cp, out)
        out[self._guard_start:] = 0
        return out


class ScFdmaDemodulator:
    """SC-FDMA samples of one subframe to the (14, 12 N_RB) resource grid (inverse of 36.211 §5.6).

    FFT window: each symbol's window starts `window_advance` = N_CP/4 samples (36 at N_FFT 2048, 1.17 us)
    before the end of its cyclic prefix. The resulting linear phase exp(j 2 pi k' window_advance / N) is
    compensated, so an ideal channel returns the transmitted grid exactly, while any path with delay in
    [-window_advance, N_CP - window_advance] = [-36, +108] samples at 2048 (scaled with N_FFT) relative to
    the timing reference is free of inter-symbol interference: a small early timing error and a delay
    spread up to 3.5 us (EVA's 2.5 us fits) are tolerated. `timing_offset` moves the reference for a
    transmitter known to arrive that many samples late (negative: early). The guard symbol 13 carries
    nothing (§9.2.5) and is not demodulated: row 13 of the result is zero.
    """

    def __init__(self, numerology: Numerology):
        _check_numerology(numerology)
        self.numerology = numerology
        self._layout = lay = _SlotLayout(numerology)
        n, k_total = numerology.n_fft, numerology.n_subcarriers
        self._half = k_total // 2
        self.window_advance = d = int(lay.cp // 4)
        # The window starting d samples before the CP end, with its linear phase exp(j 2 pi k' d / N)
        # compensated, is the FFT of the window from the CP end circularly rotated by d: samples
        # m < N - d from the body, the last d from the CP's end. The half-subcarrier shift is undone
        # with exp(-j pi m / N), m the sample's position relative to the CP end (negative in the CP).
        # Multiplying by exp(j 2 pi (K/2) m / N) as well shifts the spectrum by K/2 bins, so that the FFT's
        # first K bins are the grid's subcarriers k = 0 .. K - 1 (bin k - K/2 mod N before the shift).
        m = np.arange(n)
        m = np.where(m < n - d, m, m - n)
        self._derotate = np.exp(1j * np.pi * (2 * self._half - 1) * m / n).astype(np.complex64)
        self._starts = np.array([lay.body_start(slot) + i * lay.stride
                                 for slot, n_sent in enumerate(_SENT_PER_SLOT) for i in range(n_sent)], dtype=np.int64)
        total = numerology.samples_per_subframe
        last_window_end = lay.body_start(1) - d + (_SENT_PER_SLOT[1] - 1) * lay.stride + n
        # The data symbols 0..12 must lie inside the subframe's samples, so a transmitter may arrive up to
        # the guard length + window_advance late, or up to the first CP - window_advance early.
        self.max_timing_offset = int(total - last_window_end)
        self.min_timing_offset = int(-(lay.cp_first - d))

    def demodulate(self, samples, timing_offset: int = 0) -> np.ndarray:
        """(15 N_FFT,) complex samples -> (14, 12 N_RB) complex64 grid; `timing_offset` in samples (late > 0)."""
        num = self.numerology
        x = check_subframe_samples(samples, num)
        if isinstance(timing_offset, bool) or not isinstance(timing_offset, (int, np.integer)):
            raise ValueError(f"timing_offset must be an integer number of samples, got {timing_offset!r}")
        tau = int(timing_offset)
        if not self.min_timing_offset <= tau <= self.max_timing_offset:
            raise ValueError(
                f"timing_offset must be in {self.min_timing_offset}..{self.max_timing_offset} samples "
                f"(data symbols inside the subframe), got {tau}")
        return np.ascontiguousarray(self._demodulate(x, tau)[:, :num.n_subcarriers])

    def _demodulate(self, x: np.ndarray, tau: int = 0) -> np.ndarray:
        """demodulate() of samples already validated (check_subframe_samples) and an offset in range,
        as a (14, N_FFT) array whose first 12 N_RB columns are the grid (no copy out of the FFT buffer)."""
        n = self._layout.n
        buf = np.empty((SYMBOLS_PER_SUBFRAME, n), dtype=np.complex64)
        _demod_windows(x, self._starts + tau if tau else self._starts, self._derotate, n - self.window_advance, buf)
        unitary_fft(buf[:GUARD_SYMBOL], True, in_place=True)
        buf[GUARD_SYMBOL] = 0
        return buf
