"""Sidelink control information, SCI format 1 (36.212 §5.4.3.1.2; field meanings 36.213 §14.2.1)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SCI_BITS = 32
# Resource reservation field (36.213 Table 14.2.1-2): code -> reservation interval in ms (0 = none).
STANDARD_RESERVATION_CODE_TO_MS = {0: 0, **{x: 100 * x for x in range(1, 11)}, 11: 50, 12: 20}
# NOT 3GPP: the paper's 10 ms reservation (its §4 highway) in code 13, which Table 14.2.1-2 leaves
# reserved; only a MAC configured with allow_nonstandard_rri sends it (node.mac.MacConfig).
NONSTANDARD_RESERVATION_CODE_TO_MS = {13: 10}
RESERVATION_CODE_TO_MS = {**STANDARD_RESERVATION_CODE_TO_MS, **NONSTANDARD_RESERVATION_CODE_TO_MS}
RESERVATION_MS_TO_CODE = {ms: code for code, ms in RESERVATION_CODE_TO_MS.items()}


@dataclass(frozen=True)
class Sci1:
    """The fields of SCI format 1, in the order they are packed MSB first."""

    priority: int = 0  # '000' is priority 1
    reservation_ms: int = 0  # resource reservation interval, 0 = no reservation
    riv: int = 0  # frequency resource location of initial transmission and retransmission
    time_gap: int = 0  # SF_gap, 0 = single transmission
    mcs: int = 0
    retransmission: int = 0  # retransmission index
    transmission_format: int = 0  # Rel-15 bit: 1 = rate matching with TBS scaling (64QAM allowed)

    def __post_init__(self) -> None:
        for name, value, hi in (
            ("priority", self.priority, 7),
            ("time_gap", self.time_gap, 15),
            ("mcs", self.mcs, 31),
            ("retransmission", self.retransmission, 1),
            ("transmission_format", self.transmission_format, 1),
        ):
            if not 0 <= value <= hi:
                raise ValueError(f"SCI field {name} must be in 0..{hi}, got {value}")
        if self.reservation_ms not in RESERVATION_MS_TO_CODE:
            raise ValueError(
                f"SCI reservation_ms must be one of {sorted(RESERVATION_MS_TO_CODE)}, got {self.reservation_ms}"
            )
        if self.riv < 0:
            raise ValueError(f"SCI field riv must be non-negative, got {self.riv}")


def _fields(sci: Sci1, riv_bits: int) -> list[tuple[int, int]]:
    return [
        (sci.priority, 3),
        (RESERVATION_MS_TO_CODE[sci.reservation_ms], 4),
        (sci.riv, riv_bits),
        (sci.time_gap, 4),
        (sci.mcs, 5),
        (sci.retransmission, 1),
        (sci.transmission_format, 1),
    ]


def pack(sci: Sci1, riv_bits: int) -> np.ndarray:
    """The 32 SCI bits, fields MSB first and the rest zero-padded (reserved bits)."""
    bits: list[int] = []
    for value, width in _fields(sci, riv_bits):
        if value >= (1 << width):
            raise ValueError(f"SCI value {value} does not fit in {width} bits")
        bits.extend((value >> (width - 1 - i)) & 1 for i in range(width))
    if len(bits) > SCI_BITS:
        raise ValueError(f"SCI fields take {len(bits)} bits, more than {SCI_BITS}")
    return np.array(bits + [0] * (SCI_BITS - len(bits)), dtype=np.uint8)


def unpack(bits: np.ndarray, riv_bits: int) -> Sci1:
    """Parse 32 SCI bits; ValueError for a reserved reservation code (Table 14.2.1-2 '1101'-'1111')."""
    if len(bits) != SCI_BITS:
        raise ValueError(f"SCI format 1 has {SCI_BITS} bits, got {len(bits)}")
    word = int.from_bytes(np.packbits(np.asarray(bits, dtype=np.uint8)).tobytes(), "big")
    values = []
    pos = 0
    for width in (3, 4, riv_bits, 4, 5, 1, 1):
        values.append((word >> (SCI_BITS - pos - width)) & ((1 << width) - 1))
        pos += width
    priority, reservation_code, riv, time_gap, mcs, retx, tf = values
    if reservation_code not in RESERVATION_CODE_TO_MS:
        raise ValueError(f"SCI resource reservation code {reservation_code:04b} is reserved")
    return Sci1(priority, RESERVATION_CODE_TO_MS[reservation_code], riv, time_gap, mcs, retx, tf)
