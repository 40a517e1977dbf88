"""LTE-V2X sidelink numerology: bandwidth, FFT size, cyclic prefix and the subframe symbol map.

TS 36.211 §9.2 (sidelink slot structure, normal CP only for transmission modes 3/4) and §9.8
(V2X DMRS on symbols 2, 5, 8, 11); the last symbol (13) is the guard and never transmitted.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

SUBCARRIERS_PER_RB = 12
SYMBOLS_PER_SUBFRAME = 14
DMRS_SYMBOLS = (2, 5, 8, 11)
GUARD_SYMBOL = 13
# Symbols that carry PSCCH/PSSCH data on air (36.211 §9.3.6, §9.4.6): all but DMRS and guard.
DATA_SYMBOLS = (0, 1, 3, 4, 6, 7, 9, 10, 12)
# Rate matching counts the guard symbol too when the Rel-15 transmission format bit is 0 (§9.3.6).
RATE_MATCH_SYMBOLS = 10
SUBCARRIER_SPACING_HZ = 15_000


@dataclass(frozen=True)
class Numerology:
    """One channel bandwidth's sampling parameters (36.211 §9.9 via §5.6, Table 5.6-1)."""

    n_rb: int
    n_fft: int

    @property
    def sample_rate_hz(self) -> float:
        return float(self.n_fft * SUBCARRIER_SPACING_HZ)

    @property
    def n_subcarriers(self) -> int:
        return self.n_rb * SUBCARRIERS_PER_RB

    def cp_length(self, symbol: int) -> int:
        """Normal CP: 160 samples (at N_FFT 2048) on the first symbol of each slot, 144 otherwise."""
        first_in_slot = symbol % 7 == 0
        return (160 if first_in_slot else 144) * self.n_fft // 2048

    @property
    def samples_per_subframe(self) -> int:
        return 15 * self.n_fft

    @functools.lru_cache(maxsize=64)  # a frozen, hashable dataclass: ~5 µs of Python once, not per call
    def symbol_start(self, symbol: int) -> int:
        """Index of the first sample (CP included) of a symbol within the subframe."""
        return sum(self.cp_length(s) + self.n_fft for s in range(symbol))


NUMEROLOGY_20MHZ = Numerology(n_rb=100, n_fft=2048)
NUMEROLOGY_10MHZ = Numerology(n_rb=50, n_fft=1024)


def numerology_for_bandwidth(bandwidth_mhz: float) -> Numerology:
    """The numerology of a supported channel bandwidth (10 or 20 MHz)."""
    table = {10: NUMEROLOGY_10MHZ, 20: NUMEROLOGY_20MHZ}
    try:
        return table[int(bandwidth_mhz)]
    except KeyError:
        raise ValueError(f"bandwidth_mhz must be one of {sorted(table)}, got {bandwidth_mhz!r}") from None
