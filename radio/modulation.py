"""Modulation mappers of TS 36.211 §7.1 (QPSK, 16QAM, 64QAM) and max-log soft demodulation.

Every scheme is Gray-coded per dimension: even-indexed bits set the in-phase PAM, odd-indexed bits the
quadrature PAM. The demapper therefore works on two independent PAM alphabets and is exact max-log.
"""
from __future__ import annotations

import numpy as np
from numba import njit

BITS_PER_SYMBOL = {"QPSK": 2, "16QAM": 4, "64QAM": 6}
_NORMALISATION = {"QPSK": np.sqrt(2.0), "16QAM": np.sqrt(10.0), "64QAM": np.sqrt(42.0)}


def _pam_levels(bits_per_dim: int) -> np.ndarray:
    """Amplitude of every per-dimension bit pattern (b0, b2, b4 of 36.211 Tables 7.1.2-1..7.1.4-1)."""
    patterns = (np.arange(1 << bits_per_dim)[:, None] >> np.arange(bits_per_dim - 1, -1, -1)) & 1
    sign = 1 - 2 * patterns[:, 0]
    if bits_per_dim == 1:
        return sign.astype(np.float64)
    if bits_per_dim == 2:
        return sign * (1 + 2 * patterns[:, 1]).astype(np.float64)
    # 64QAM magnitudes 3, 1, 5, 7 for (b2, b4) = 00, 01, 10, 11.
    magnitude = 4 - (1 - 2 * patterns[:, 1]) * (2 - (1 - 2 * patterns[:, 2]))
    return (sign * magnitude).astype(np.float64)


def _check_scheme(scheme: str) -> int:
    try:
        return BITS_PER_SYMBOL[scheme]
    except KeyError:
        raise ValueError(f"scheme must be one of {sorted(BITS_PER_SYMBOL)}, got {scheme!r}") from None


_LEVELS = {s: _pam_levels(q // 2) / _NORMALISATION[s] for s, q in BITS_PER_SYMBOL.items()}
_LEVELS32 = {s: levels.astype(np.float32) for s, levels in _LEVELS.items()}


def modulate(bits, scheme: str) -> np.ndarray:
    """Complex symbols of unit average energy for `bits` (length a multiple of Q_m), 36.211 §7.1."""
    q = _check_scheme(scheme)
    b = np.asarray(bits, dtype=np.uint8)
    if b.ndim != 1 or b.size % q:
        raise ValueError(f"{scheme} needs a 1-D bit array whose length is a multiple of {q}, got {b.shape}")
    return _map(np.ascontiguousarray(b), q // 2, _LEVELS32[scheme])


@njit(cache=True)
def _map(bits: np.ndarray, half: int, levels: np.ndarray) -> np.ndarray:
    n = bits.size // (2 * half)
    out = np.empty(n, dtype=np.complex64)
    for i in range(n):
        base = i * 2 * half
        i_index = 0
        q_index = 0
        for j in range(half):
            i_index = (i_index << 1) | bits[base + 2 * j]
            q_index = (q_index << 1) | bits[base + 2 * j + 1]
        out[i] = complex(levels[i_index], levels[q_index])
    return out


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")
def _map_rows(bits, half, levels, out):
    q = 2 * half
    for i in range(out.size):
        b = bits[q * i: q * i + q]
        i_index = b[0]
        q_index = b[1]
        if half > 1:
            i_index = (i_index << 1) | b[2]
            q_index = (q_index << 1) | b[3]
        if half > 2:
            i_index = (i_index << 1) | b[4]
            q_index = (q_index << 1) | b[5]
        out[i] = complex(levels[i_index], levels[q_index])


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _map_gather(src, slot, scramble, half, levels):
    """_map of the bits src[slot[j]] ^ scramble[j]: gathered first, then mapped (faster than one loop)."""
    bits = np.empty(slot.size, dtype=np.uint8)
    for j in range(slot.size):
        bits[j] = src[slot[j]] ^ scramble[j]
    out = np.empty(slot.size // (2 * half), dtype=np.complex64)
    # Each branch inlines the mapping with a constant `half`.
    if half == 1:
        _map_rows(bits, 1, levels, out)
    elif half == 2:
        _map_rows(bits, 2, levels, out)
    else:
        _map_rows(bits, 3, levels, out)
    return out


def modulate_gather(src: np.ndarray, slot: np.ndarray, scramble: np.ndarray, scheme: str) -> np.ndarray:
    """modulate(src[slot] ^ scramble, scheme) in one pass: the transmit side of demodulate_scatter, for
    bits that reach the mapper through fixed permutations (rate matching, channel interleaving) and
    scrambling. src, scramble: uint8 0/1; slot: indices into src, a multiple of Q_m of them."""
    q = _check_scheme(scheme)
    if slot.ndim != 1 or slot.size % q or scramble.shape != slot.shape:
        raise ValueError(f"slot and scramble must be 1-D of the same length, a multiple of {q}")
    if src.dtype != np.uint8 or scramble.dtype != np.uint8:
        raise ValueError("src and scramble must be uint8 bit arrays")
    if slot.size and (slot.min() < 0 or slot.max() >= src.size):
        raise ValueError("slot indices must lie inside src")
    return _map_gather(src, slot, scramble, q // 2, _LEVELS32[scheme])


_LLR_KERNEL = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy", fastmath=True)


@njit(**_LLR_KERNEL, inline="always")
def _pam_llrs(u, half):
    """Max-log (d1^2 - d0^2) / step^2 of the `half` bits of one dimension at u = y / step, for the Gray
    PAM whose levels sit at the odd multiples of step (_pam_levels): d0 and d1 are the distances to the
    nearest level with the bit 0 and with it 1. Piecewise linear, with kinks at even multiples of step
    where a nearest level changes:
    - sign bit (0: positive): 4|u| plus 4 (|u| - t) past each threshold t = 2, 4, .. 2^half - 2, signed as u;
    - 16QAM magnitude bit (0: |x| = 1): 8 - 4|u|;
    - 64QAM first magnitude bit (0: |x| in 1, 3): 16 - 4|u| + 4 max(2 - |u|, 0) - 4 max(|u| - 6, 0);
    - 64QAM second magnitude bit (0: |x| in 3, 5): 8 - 4 ||u| - 4|.
    Returns three values; those past `half` are unused."""
    v = abs(u)
    if half == 1:
        return 4.0 * u, 0.0, 0.0
    if half == 2:
        g = 4.0 * v + 4.0 * max(v - 2.0, 0.0)
        return (g if u >= 0 else -g), 8.0 - 4.0 * v, 0.0
    g = 4.0 * v + 4.0 * max(v - 2.0, 0.0) + 4.0 * max(v - 4.0, 0.0) + 4.0 * max(v - 6.0, 0.0)
    return ((g if u >= 0 else -g), 16.0 - 4.0 * v + 4.0 * max(2.0 - v, 0.0) - 4.0 * max(v - 6.0, 0.0),
            8.0 - 4.0 * abs(v - 4.0))


@njit(**_LLR_KERNEL, inline="always")
def _llr_rows(y, inv_nv, inv_step, step2, half, out):
    # inv_nv is (n_rows, 1): one inverse noise variance per row, or (n_rows, M): one per symbol.
    n_rows, m = y.shape
    q = 2 * half
    wide = inv_nv.shape[1] > 1
    for r in range(n_rows):
        row = y[r]
        nv_row = inv_nv[r]
        o = out[r * m * q: (r + 1) * m * q]
        for i in range(m):
            w = (nv_row[i] if wide else nv_row[0]) * step2
            a0, a1, a2 = _pam_llrs(row[i].real * inv_step, half)
            b0, b1, b2 = _pam_llrs(row[i].imag * inv_step, half)
            o[q * i] = np.float32(a0 * w)
            o[q * i + 1] = np.float32(b0 * w)
            if half > 1:
                o[q * i + 2] = np.float32(a1 * w)
                o[q * i + 3] = np.float32(b1 * w)
            if half > 2:
                o[q * i + 4] = np.float32(a2 * w)
                o[q * i + 5] = np.float32(b2 * w)


@njit(**_LLR_KERNEL)
def _scatter_add(llr, slot, sign, out):
    for j in range(llr.size):
        out[slot[j]] += llr[j] * sign[j]


@njit(**_LLR_KERNEL)
def _max_log_rows(y, inv_nv, inv_step, step2, half, out):
    # Each branch inlines the loop with a constant `half`: no per-bit branching left in it.
    if half == 1:
        _llr_rows(y, inv_nv, inv_step, step2, 1, out)
    elif half == 2:
        _llr_rows(y, inv_nv, inv_step, step2, 2, out)
    else:
        _llr_rows(y, inv_nv, inv_step, step2, 3, out)


@njit(**_LLR_KERNEL)
def _max_log_scatter(y, inv_nv, inv_step, step2, half, slot, sign, out):
    """_max_log of the rows of y (n_rows, M), row r with inverse noise variance inv_nv[r], LLR j (in
    the order demodulate returns them) multiplied by sign[j] and added into out[slot[j]]. Two passes
    (contiguous LLRs, then the scatter) run faster than one that interleaves them."""
    llr = np.empty(y.size * 2 * half, dtype=np.float32)
    _max_log_rows(y, inv_nv, inv_step, step2, half, llr)
    _scatter_add(llr, slot, sign, out)


@njit(**_LLR_KERNEL)
def _max_log_gather(y, inv_nv, inv_step, step2, half, source, sign, out):
    """out[p] = sign[j] LLR_j for j = source[p], or 0 where source[p] is the number of LLRs: the
    scatter of _max_log_scatter as a gather, for a slot map that hits no slot twice (cheaper, and out
    needs no zeroing)."""
    n = y.size * 2 * half
    llr = np.empty(n + 1, dtype=np.float32)
    _max_log_rows(y, inv_nv, inv_step, step2, half, llr[:n])
    for j in range(n):
        llr[j] *= sign[j]
    llr[n] = 0.0
    for p in range(source.size):
        out[p] = llr[source[p]]


def _max_log(y, inv_nv, inv_step, step2, half):
    """LLRs of the symbols y (1-D) with inverse noise variance inv_nv (float32): one, or one per symbol."""
    out = np.empty(y.size * 2 * half, dtype=np.float32)
    _max_log_rows(y.reshape(1, -1), inv_nv.reshape(1, -1), inv_step, step2, half, out)
    return out


def _step(scheme: str) -> tuple[float, float, int]:
    """1 / step, step^2 and bits per dimension: the PAM levels are the odd multiples of step."""
    step = float(np.min(np.abs(_LEVELS[scheme])))
    return 1.0 / step, step * step, BITS_PER_SYMBOL[scheme] // 2


_STEP = {s: _step(s) for s in BITS_PER_SYMBOL}


def demodulate(symbols, scheme: str, noise_var) -> np.ndarray:
    """Max-log LLRs ln P(b=0)/P(b=1), Q_m per symbol, for complex noise variance `noise_var`
    (a scalar or one value per symbol)."""
    _check_scheme(scheme)
    y = np.ascontiguousarray(np.asarray(symbols, dtype=np.complex64).reshape(-1))
    nv = np.asarray(noise_var, dtype=np.float64)
    if np.any(nv <= 0):
        raise ValueError("noise_var must be positive")
    inv_nv = (1.0 / nv).astype(np.float32)
    inv_nv = inv_nv.reshape(1, 1) if inv_nv.size == 1 else np.ascontiguousarray(np.broadcast_to(inv_nv, y.shape))
    return _max_log(y, inv_nv, *_STEP[scheme])


def demodulate_scatter(symbols: np.ndarray, scheme: str, noise_var: np.ndarray, slot: np.ndarray,
                       sign: np.ndarray, out: np.ndarray) -> None:
    """Soft demapping fused with the fixed permutations after it: the max-log LLRs of `demodulate` for
    symbols (n_rows, M) with one noise variance per row, LLR j multiplied by sign[j] (descrambling)
    and added into out[slot[j]] (deinterleaving, rate recovery, soft combining of repetitions).
    Exactly demodulate's float32 LLRs; slot and sign hold one entry per LLR, out is float32 or float64."""
    _check_scheme(scheme)
    y = np.asarray(symbols)
    nv = np.asarray(noise_var, dtype=np.float64)
    if y.ndim != 2 or nv.shape != (y.shape[0],):
        raise ValueError(f"symbols must be (n_rows, M) with one noise variance per row, got {y.shape} and {nv.shape}")
    if np.any(nv <= 0):
        raise ValueError("noise_var must be positive")
    n_llr = y.size * BITS_PER_SYMBOL[scheme]
    if slot.shape != (n_llr,) or sign.shape != (n_llr,) or out.dtype not in (np.float32, np.float64):
        raise ValueError(f"slot and sign need {n_llr} entries and out must be float32 or float64")
    _max_log_scatter(y.astype(np.complex64, copy=False), (1.0 / nv).astype(np.float32)[:, None], *_STEP[scheme],
                     slot, sign, out)


def soft_scatter_checked(y: np.ndarray, inv_nv: np.ndarray, scheme: str, slot: np.ndarray, sign: np.ndarray,
                         out: np.ndarray) -> None:
    """demodulate_scatter without the checks, for callers that hold arrays of the right shapes and
    dtypes: y (n_rows, M) complex64, inv_nv (n_rows, 1) float32 inverse noise variances, out float."""
    _max_log_scatter(y, inv_nv, *_STEP[scheme], slot, sign, out)


def modulate_gather_checked(src: np.ndarray, slot: np.ndarray, scramble: np.ndarray, scheme: str) -> np.ndarray:
    """modulate_gather without the checks, for callers whose slot map indexes src by construction."""
    return _map_gather(src, slot, scramble, BITS_PER_SYMBOL[scheme] // 2, _LEVELS32[scheme])


def soft_gather_checked(y: np.ndarray, inv_nv: np.ndarray, scheme: str, source: np.ndarray, sign: np.ndarray,
                        out: np.ndarray) -> None:
    """soft_scatter_checked into a zeroed out, for a slot map that is one-to-one, given as its inverse
    `source` (see inverse_slot_map): out[p] is set from the one LLR that lands there, or to 0."""
    _max_log_gather(y, inv_nv, *_STEP[scheme], source, sign, out)


def inverse_slot_map(slot: np.ndarray, size: int) -> np.ndarray | None:
    """For a slot map of n LLRs into `size` slots hitting no slot twice: per slot, the LLR that lands
    there, or n for none (read-only); None when some slot takes several LLRs (repetition)."""
    source = np.full(size, slot.size, dtype=np.int32 if slot.size < 2**31 else np.int64)
    source[slot] = np.arange(slot.size)
    if np.count_nonzero(source < slot.size) != slot.size:
        return None
    source.setflags(write=False)
    return source
