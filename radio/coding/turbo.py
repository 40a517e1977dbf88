"""LTE turbo code of TS 36.212 §5.1.3.2: PCCC of two 8-state constituent encoders and the QPP
interleaver, with iterative max-log-MAP / log-MAP decoding.

Shapes: `encode` maps K bits to a (3, K + 4) uint8 array, rows d(0), d(1), d(2) of §5.1.3.2 (systematic,
parity 1, parity 2, then the 12 tail bits in the clause's places). `decode` takes a (3, K + 4) float
array of LLRs in the same places (LLR = ln P(b=0)/P(b=1)) and returns K uint8 bits.

Decoders:
- `decode(..., algorithm="maxlog")`: the fast decoder. Max-log-MAP with the extrinsic scaled by
  `scaling`, on int16 fixed point (the LLRs are first rescaled to a mean magnitude of 32 units, which
  max-log-MAP does not see), the block cut into 16 windows decoded side by side as SIMD lanes; each
  window starts from a training guard (16 steps for K >= 3072, up to 48 for short blocks) over its
  neighbours' data, initialised with the neighbours' state metrics of the previous iteration.
  Simplification against an exact decoder: windowing and fixed point; the frame error rate equals
  `decode_reference`'s within statistics (checked in the tests and printed by
  benchmarks/bench_turbo.py). About 45 Mbit/s for K = 6144 and 8 iterations on one core of the
  development machine.
- `decode(..., algorithm="logmap")`: exact log-MAP (Jacobian logarithm), float64, unwindowed, no
  extrinsic scaling (`scaling` is ignored). Slow; for reference curves.
- `decode_reference`: the plain, unwindowed float64 max-log-MAP decoder the fast one is checked against.

`decode_with_iterations` returns (bits, iterations run) for use with `early_stop`.
"""
from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np

from radio import crc as _crc
from radio.coding import _turbo_kernels as _k
from radio.tables import qpp_block_sizes, qpp_parameters

ALGORITHMS = ("maxlog", "logmap")


@cache
def _interleaver(k: int) -> np.ndarray:
    f1, f2 = qpp_parameters(k)
    i = np.arange(k, dtype=np.int64)
    # f1*i + f2*i^2 reaches ~6e10 for K = 6144: exact in int64.
    pi = (f1 * i + f2 * i * i) % k
    pi.flags.writeable = False
    return pi


def interleaver(k: int) -> np.ndarray:
    """QPP turbo internal interleaver pi(i) = (f1 i + f2 i^2) mod K (36.212 §5.1.3.2.3), int64, read-only."""
    return _interleaver(int(k))


def _trellis() -> tuple[np.ndarray, np.ndarray]:
    """next_state[s, u] and parity[s, u] of the constituent encoder, s = 4 s1 + 2 s2 + s3 (§5.1.3.2.1)."""
    next_state = np.zeros((8, 2), np.int64)
    parity = np.zeros((8, 2), np.int64)
    for s in range(8):
        s1, s2, s3 = (s >> 2) & 1, (s >> 1) & 1, s & 1
        for u in range(2):
            a = u ^ s2 ^ s3  # feedback g0 = 1 + D^2 + D^3
            parity[s, u] = a ^ s1 ^ s3  # forward g1 = 1 + D + D^3
            next_state[s, u] = 4 * a + 2 * s1 + s2
    return next_state, parity


_NEXT_STATE, _PARITY = _trellis()


def _check_k(k: int) -> None:
    if k not in _block_sizes():
        raise ValueError(f"K = {k} is not a turbo block size of 36.212 Table 5.1.3-3")


@cache
def _block_sizes() -> frozenset[int]:
    return frozenset(qpp_block_sizes())


def encode(c) -> np.ndarray:
    """Turbo-encode K bits into d(0), d(1), d(2) of length K + 4 with trellis termination (36.212 §5.1.3.2)."""
    bits = np.asarray(c)
    if bits.ndim != 1:
        raise ValueError(f"c must be a 1-D bit array, got shape {bits.shape}")
    _check_k(bits.size)
    if bits.size and (bits.min() < 0 or bits.max() > 1):
        raise ValueError("c must hold only 0 and 1")
    return _k.encode_kernel(np.ascontiguousarray(bits, dtype=np.uint8), _interleaver(bits.size))


def _check_llr(llr) -> tuple[np.ndarray, int]:
    arr = np.asarray(llr)
    if arr.ndim != 2 or arr.shape[0] != 3:
        raise ValueError(f"llr must have shape (3, K + 4), got {arr.shape}")
    k = arr.shape[1] - 4
    _check_k(k)
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    return np.ascontiguousarray(arr), k


def _check_iterations(iterations: int) -> int:
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"iterations must be a positive integer, got {iterations}")
    return int(iterations)


# ------------------------------------------------------------------------------------------ fast decoder


@cache
def _windows(k: int):
    """Window layout tables of the fast decoder for block size K (see _turbo_kernels)."""
    lanes = _k.LANES
    pad = (-k) % lanes
    n_win = (k + pad) // lanes
    guard = _k.guard_steps(n_win)
    n_rows = n_win + 2 * guard
    pi = _interleaver(k)
    pi_inv = np.empty(k, np.int64)
    pi_inv[pi] = np.arange(k)
    row = np.arange(n_rows)[:, None]
    lane = np.arange(lanes)[None, :]
    j = (lane * n_win + row - guard - pad).ravel()  # trellis step held by (row, lane)
    real = (j >= 0) & (j < k)
    jr = np.where(real, j, 0)
    tail = j - k  # 0..2 in the termination steps
    n = k + 4
    forced = 3 * n  # index of the FORCE entry after the flattened quantised LLRs

    def source(real_index, tail_index):
        idx = np.full(j.shape, forced, np.int64)
        idx[real] = real_index[real]
        for i in range(3):
            idx[tail == i] = tail_index[i]
        return idx

    # Tail places of §5.1.3.2.2: x_K, x_K+1, x_K+2 | z_K.. (encoder 1); x'_K.. | z'_K.. (encoder 2).
    sys1 = source(jr, (0 * n + k, 2 * n + k, 1 * n + k + 1))
    par1 = source(n + jr, (1 * n + k, 0 * n + k + 1, 2 * n + k + 1))
    sys2 = source(pi[jr], (0 * n + k + 2, 2 * n + k + 2, 1 * n + k + 3))
    par2 = source(2 * n + jr, (1 * n + k + 2, 0 * n + k + 3, 2 * n + k + 3))

    def place(step):  # index of trellis step `step` in a (W, 16) extrinsic array
        m = step + pad
        return (m % n_win) * lanes + m // n_win

    zero = n_win * lanes  # the extrinsic arrays' last entry: never written, stays 0
    g12 = np.where(real, place(pi[jr]), zero)  # a-priori of decoder 2 at j: Lext1 at pi(j)
    g21 = np.where(real, place(pi_inv[jr]), zero)  # a-priori of decoder 1 at k: Lext2 at pi^-1(k)
    tab = np.stack([sys1, par1, sys2, par2, g12, g21]).astype(np.uint32)  # unsigned: no wrap-around code
    out_pos = place(pi_inv).astype(np.uint32)  # decoder 2's place of natural bit k
    rows, lanes = _row_permutations(np.stack([g12, g21]), n_rows, zero)
    return tab, rows, lanes, out_pos, n_win, guard


def _row_permutations(gathers: np.ndarray, n_rows: int, zero: int) -> tuple[np.ndarray, np.ndarray]:
    """The exchanges as (source row, lane permutation, lane mask) per destination row, when every row
    draws from a single source row. QPP interleavers are contention-free for windows of W = K/16
    (pi(x + W) = pi(x) mod W), so this holds whenever 16 divides K; otherwise empty tables (gathers)."""
    lanes = _k.LANES
    g = gathers.reshape(2, n_rows, lanes)
    used = g != zero
    src_row = np.where(used, g // lanes, -1)
    first = src_row.max(axis=2)
    if not np.all(np.where(used, src_row == first[:, :, None], True)):
        return np.zeros((2, 0), np.int16), np.zeros((4, 0), np.int16)
    rows = np.maximum(first, 0).astype(np.int16)
    perm = np.where(used, g % lanes, 0).reshape(2, -1).astype(np.int16)
    mask = np.where(used, -1, 0).reshape(2, -1).astype(np.int16)
    return rows, np.stack([perm[0], mask[0], perm[1], mask[1]])


def _scaling_num(scaling: float) -> int:
    if not 0.0 < scaling <= 1.0:
        raise ValueError(f"scaling must be in (0, 1], got {scaling}")
    return min(int(round(scaling * (1 << 15))), (1 << 15) - 1)  # int16; a-priori = 2 Lext * snum / 2^16


def decode_with_iterations(
    llr,
    iterations: int = 8,
    algorithm: str = "maxlog",
    scaling: float = 0.75,
    early_stop: Callable[[np.ndarray], bool] | None = None,
) -> tuple[np.ndarray, int]:
    """Iterative turbo decoding (36.212 §5.1.3.2 code); returns (K bits, iterations run).

    `early_stop(bits)` is called after each iteration with that iteration's hard decisions; decoding
    stops as soon as it returns True.
    """
    arr, k = _check_llr(llr)
    iterations = _check_iterations(iterations)
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    if algorithm == "logmap":
        return _decode_plain(arr, k, iterations, 1.0, True, early_stop)
    snum = _scaling_num(scaling)
    tab, rows, lanes, out_pos, n_win, guard = _windows(k)
    if early_stop is None:
        return _k.decode16(arr, tab, rows, lanes, out_pos, n_win, guard, snum, iterations), iterations
    ws1, ws2, ext1, ext2, nii1, nii2 = _k.init16(arr, tab, n_win, guard)
    for it in range(1, iterations + 1):
        _k.iterate16(ws1, ws2, ext1, ext2, nii1, nii2, tab, rows, lanes, n_win, guard, snum, 1, True)
        bits = _k.decide16(ws2, ext2, out_pos, n_win, guard)
        if it == iterations or early_stop(bits):
            return bits, it
    raise AssertionError("unreachable")


def decode_crc(
    llr,
    kind: str,
    iterations: int = 8,
    algorithm: str = "maxlog",
    scaling: float = 0.75,
) -> tuple[np.ndarray, int, bool]:
    """decode_with_iterations with early_stop = the CRC check of the hard decisions (radio.crc kind,
    e.g. "24B" for a code block): (K bits, iterations run, CRC passed). The max-log decoder runs the
    whole loop, CRC included, in one compiled call."""
    arr, k = _check_llr(llr)
    iterations = _check_iterations(iterations)
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    length, poly = _crc._spec(kind)
    if algorithm == "logmap":
        bits, it = _decode_plain(arr, k, iterations, 1.0, True, lambda b: _crc.remainder_checked(b, kind) == 0)
        return bits, it, _crc.remainder_checked(bits, kind) == 0
    tab, rows, lanes, out_pos, n_win, guard = _windows(k)
    bits, it, ok = _k.decode16_crc(arr, tab, rows, lanes, out_pos, n_win, guard, _scaling_num(scaling), iterations,
                                   _crc._TABLES[kind], length, poly)
    return bits, int(it), bool(ok)


def decode(
    llr,
    iterations: int = 8,
    algorithm: str = "maxlog",
    scaling: float = 0.75,
    early_stop: Callable[[np.ndarray], bool] | None = None,
) -> np.ndarray:
    """Iterative turbo decoding of (3, K + 4) LLRs into K bits (36.212 §5.1.3.2 code); see module docstring."""
    return decode_with_iterations(llr, iterations, algorithm, scaling, early_stop)[0]


# ------------------------------------------------------------------------------------- plain decoder


def _decode_plain(arr, k, iterations, scaling, logmap, early_stop):
    llr = arr.astype(np.float64, copy=False)
    pi = _interleaver(k)
    ts, tp = _k.tail_llrs(llr)
    ls1, lp1, lp2 = llr[0, :k], llr[1, :k], llr[2, :k]
    ls2 = ls1[pi]
    la1 = np.zeros(k)
    for it in range(1, iterations + 1):
        le1 = _k.bcjr_reference(ls1, lp1, la1, ts[0], tp[0], _NEXT_STATE, _PARITY, logmap)
        la2 = scaling * le1[pi]
        le2 = _k.bcjr_reference(ls2, lp2, la2, ts[1], tp[1], _NEXT_STATE, _PARITY, logmap)
        la1 = np.empty(k)
        la1[pi] = scaling * le2
        posterior = np.empty(k)
        posterior[pi] = ls2 + la2 + le2
        bits = (posterior < 0).astype(np.uint8)
        if early_stop is not None and early_stop(bits):
            return bits, it
    return bits, iterations


def decode_reference(llr, iterations: int = 8, scaling: float = 0.75) -> np.ndarray:
    """Plain unwindowed float64 max-log-MAP turbo decoder with scaled extrinsic (36.212 §5.1.3.2 code)."""
    arr, k = _check_llr(llr)
    iterations = _check_iterations(iterations)
    if not 0.0 < scaling <= 1.0:
        raise ValueError(f"scaling must be in (0, 1], got {scaling}")
    return _decode_plain(arr, k, iterations, scaling, False, None)[0]
