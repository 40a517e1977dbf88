"""Cyclic redundancy checks of TS 36.212 §5.1.1: gCRC24A, gCRC24B, gCRC16, gCRC8.

Parity bits are the remainder of b(D)·D^L divided by g(D), register initialised to zero, appended MSB first.
"""
from __future__ import annotations

import numpy as np
from numba import njit

# Generator polynomials without the leading D^L term (36.212 §5.1.1).
_POLYNOMIALS = {
    "24A": (24, 0x864CFB),  # D^24+D^23+D^18+D^17+D^14+D^11+D^10+D^7+D^6+D^5+D^4+D^3+D+1
    "24B": (24, 0x800063),  # D^24+D^23+D^6+D^5+D+1
    "16": (16, 0x1021),  # D^16+D^12+D^5+1
    "8": (8, 0x9B),  # D^8+D^7+D^4+D^3+D+1
}


def _byte_table(length: int, poly: int) -> np.ndarray:
    """Remainder of each byte value shifted to the top of an L-bit register (table-driven CRC)."""
    table = np.zeros(256, dtype=np.uint32)
    top = 1 << (length - 1)
    mask = (1 << length) - 1
    for byte in range(256):
        reg = byte << (length - 8)
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & mask if reg & top else (reg << 1) & mask
        table[byte] = reg
    return table


_TABLES = {kind: _byte_table(*spec) for kind, spec in _POLYNOMIALS.items()}


def _spec(kind: str) -> tuple[int, int]:
    try:
        return _POLYNOMIALS[kind]
    except KeyError:
        raise ValueError(f"CRC kind must be one of {sorted(_POLYNOMIALS)}, got {kind!r}") from None


def _as_bits(bits) -> np.ndarray:
    arr = np.asarray(bits)
    if arr.ndim != 1:
        raise ValueError(f"bits must be a 1-D array, got shape {arr.shape}")
    if arr.size and (arr.min() < 0 or arr.max() > 1):
        raise ValueError("bits must hold only 0 and 1")
    return np.ascontiguousarray(arr, dtype=np.uint8)


@njit(cache=True)
def _remainder(bits: np.ndarray, table: np.ndarray, length: int, poly: int) -> int:
    mask = (1 << length) - 1
    top = 1 << (length - 1)
    head = bits.size % 8
    reg = 0
    # Leading bits that do not fill a byte go bit by bit, so the rest can go a byte at a time.
    for i in range(head):
        reg ^= int(bits[i]) << (length - 1)
        reg = ((reg << 1) ^ poly) & mask if reg & top else (reg << 1) & mask
    for i in range(head, bits.size, 8):
        byte = 0
        for j in range(8):
            byte = (byte << 1) | int(bits[i + j])
        reg = ((reg << 8) & mask) ^ int(table[((reg >> (length - 8)) ^ byte) & 0xFF])
    return reg


def crc(bits, kind: str) -> int:
    """The L parity bits of `bits` as an integer, p_0 as the most significant bit (36.212 §5.1.1)."""
    length, poly = _spec(kind)
    return int(_remainder(_as_bits(bits), _TABLES[kind], length, poly))


def parity_bits(bits, kind: str) -> np.ndarray:
    """The parity bits p_0..p_{L-1} as a uint8 array."""
    length, _ = _spec(kind)
    value = crc(bits, kind)
    return ((value >> np.arange(length - 1, -1, -1)) & 1).astype(np.uint8)


def attach(bits, kind: str) -> np.ndarray:
    """`bits` followed by their parity bits (36.212 §5.1.1, c_k = b_k then p)."""
    return np.concatenate([_as_bits(bits), parity_bits(bits, kind)])


def check(bits, kind: str) -> bool:
    """True when a block with its parity bits appended has zero remainder."""
    length, _ = _spec(kind)
    b = _as_bits(bits)
    if b.size < length:
        raise ValueError(f"a CRC{kind} block needs at least {length} bits, got {b.size}")
    return crc(b, kind) == 0


def remainder_checked(bits: np.ndarray, kind: str) -> int:
    """The remainder crc() computes, for a contiguous uint8 0/1 array the caller vouches for (no checks)."""
    length, poly = _POLYNOMIALS[kind]
    return int(_remainder(bits, _TABLES[kind], length, poly))


def bits_value(bits: np.ndarray) -> int:
    """The integer whose binary digits, most significant first, are the 0/1 array `bits` (up to 63)."""
    return int(_bits_value(np.ascontiguousarray(bits, dtype=np.uint8)))


@njit(cache=True)
def _bits_value(bits: np.ndarray) -> int:
    value = 0
    for b in bits:
        value = (value << 1) | int(b)
    return value
