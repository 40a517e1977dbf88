"""Pseudo-random sequence of TS 36.211 §7.2 (length-31 Gold sequence) and bit scrambling.

c(n) = (x1(n + Nc) + x2(n + Nc)) mod 2 with Nc = 1600, x1 initialised to 1, 0, ..., 0 and x2 to c_init.
x2 is linear in its initial state, so c(n) is x1 XOR the XOR of one precomputed sequence per set bit
of c_init: a PSSCH subframe's 72,000-bit sequence then costs a few byte-wise XORs, not an LFSR run.
"""
from __future__ import annotations

from functools import cache, lru_cache

import numpy as np
from numba import njit

_NC = 1600
_MAX_BITS = 1 << 17  # covers the largest PSSCH: 100 PRB x 12 x 10 symbols x Q_m 6 = 72,000 bits


@njit(cache=True)
def _lfsr(init: int, taps_mask: int, n: int) -> np.ndarray:
    """n bits of x(k+31) = XOR of x(k+t) over t in taps, from x(0..30) = the bits of init."""
    x = np.zeros(n + 31, dtype=np.uint8)
    for i in range(31):
        x[i] = (init >> i) & 1
    for k in range(n):
        acc = 0
        for t in range(4):
            if (taps_mask >> t) & 1:
                acc ^= x[k + t]
        x[k + 31] = acc
    return x[:n]


# x1(n+31) = x1(n+3) + x1(n); x2(n+31) = x2(n+3) + x2(n+2) + x2(n+1) + x2(n)  (mod 2)
_X1_TAPS = 0b1001
_X2_TAPS = 0b1111


@cache
def _packed_bases() -> tuple[np.ndarray, np.ndarray]:
    """x1 and the 31 single-bit x2 responses after the Nc offset, bit-packed."""
    total = _NC + _MAX_BITS
    x1 = np.packbits(_lfsr(1, _X1_TAPS, total)[_NC:])
    x2 = np.stack([np.packbits(_lfsr(1 << i, _X2_TAPS, total)[_NC:]) for i in range(31)])
    return x1, x2


def gold(c_init: int, n: int) -> np.ndarray:
    """c(0..n-1) of 36.211 §7.2 for the 31-bit initial value c_init, as uint8 0/1."""
    if not 0 <= c_init < (1 << 31):
        raise ValueError(f"c_init must be a 31-bit value, got {c_init}")
    if not 0 <= n <= _MAX_BITS:
        raise ValueError(f"n must be in 0..{_MAX_BITS}, got {n}")
    x1, x2 = _packed_bases()
    n_bytes = (n + 7) // 8
    acc = x1[:n_bytes].copy()
    for i in range(31):
        if (c_init >> i) & 1:
            acc ^= x2[i, :n_bytes]
    return np.unpackbits(acc)[:n]


@lru_cache(maxsize=128)
def _sequence(c_init: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """c(0..n-1) and its sign pattern 1 - 2c; semi-persistent transmissions reuse the same few."""
    c = gold(c_init, n)
    sign = 1.0 - 2.0 * c.astype(np.float32)
    c.setflags(write=False)
    sign.setflags(write=False)
    return c, sign


def scramble(bits: np.ndarray, c_init: int) -> np.ndarray:
    """b~(i) = (b(i) + c(i)) mod 2 (36.211 §9.3.1, §9.4.1)."""
    return np.bitwise_xor(np.asarray(bits, dtype=np.uint8), _sequence(c_init, len(bits))[0])


def descramble_llr(llr: np.ndarray, c_init: int) -> np.ndarray:
    """Undo scrambling on LLRs: a scrambling bit of 1 flips the sign."""
    return llr * _sequence(c_init, len(llr))[1]


def descrambling_signs(c_init: int, n: int) -> np.ndarray:
    """1 - 2 c(i), i < n, as read-only float32: descrambling LLRs is multiplying them by it (cached)."""
    return _sequence(c_init, n)[1]


def sequence(c_init: int, n: int) -> np.ndarray:
    """gold(c_init, n) as a read-only array, cached: a transmitter XORs its bits with it."""
    return _sequence(c_init, n)[0]
