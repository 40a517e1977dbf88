"""Sidelink subframe transmitter: grants (SCI + transport block) to 30,720 IQ samples (36.211 §9.3-9.8)."""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from radio.dmrs import _pssch_dmrs
from radio.estimation import pscch_dmrs
from radio.numerology import DATA_SYMBOLS, DMRS_SYMBOLS, NUMEROLOGY_20MHZ, SUBCARRIERS_PER_RB, Numerology
from radio.ofdm import ScFdmaModulator
from radio.sidelink import pscch, pssch
from radio.sidelink.pool import PAPER_POOL, SubchannelConfig
from radio.sidelink.sci import Sci1, pack

PSCCH_AMPLITUDE = float(10 ** (pscch.PSCCH_BOOST_DB / 20))


@dataclass(frozen=True)
class SidelinkTransmission:
    """One PSCCH + PSSCH pair: the SCI, its first subchannel, and the transport block (TBS bits)."""

    sci: Sci1
    subchannel: int
    transport_block: np.ndarray
    pscch_cyclic_shift: int = 0  # n_cs of the PSCCH DMRS, drawn from {0, 3, 6, 9} (36.213 §14.2.1)


def pssch_format(pool: SubchannelConfig, sci: Sci1) -> tuple[int, pssch.PsschFormat]:
    """(L_subCH, PSSCH format) that an SCI announces in this pool."""
    return _pssch_format(pool, sci.riv, sci.mcs, sci.transmission_format)


@lru_cache(maxsize=1024)
def _pssch_format(pool: SubchannelConfig, riv: int, mcs: int, transmission_format: int) -> tuple[int, pssch.PsschFormat]:
    _, n_subchannels = pool.from_riv(riv)
    return n_subchannels, pssch.PsschFormat.from_mcs(mcs, pool.pssch_n_prb(n_subchannels), transmission_format)


@lru_cache(maxsize=1024)
def _pack(sci: Sci1, riv_bits: int) -> np.ndarray:
    """The SCI's 32 bits (cached: a semi-persistent reservation repeats its SCI), read-only."""
    bits = pack(sci, riv_bits)
    bits.setflags(write=False)
    return bits


def make_transmission(
    pool: SubchannelConfig,
    payload: bytes,
    subchannel: int = 0,
    n_subchannels: int = 1,
    mcs: int = 10,
    transmission_format: int = 0,
    priority: int = 0,
    reservation_ms: int = 0,
    pscch_cyclic_shift: int = 0,
) -> SidelinkTransmission:
    """A transmission carrying `payload`, zero-padded to the TBS; ValueError if it does not fit."""
    sci, fmt = _sci_and_format(pool, subchannel, n_subchannels, mcs, transmission_format, priority, reservation_ms)
    if 8 * len(payload) > fmt.tbs:
        raise ValueError(
            f"a {len(payload)}-byte payload does not fit the TBS of {fmt.tbs} bits "
            f"(MCS {mcs}, {n_subchannels} subchannel(s), {fmt.n_prb} PRB)"
        )
    # Every TBS of 36.213 Table 7.1.7.2.1-1 is a whole number of bytes: pad the bytes, then unpack.
    tb = np.unpackbits(np.frombuffer(payload.ljust(fmt.tbs // 8, b"\0"), dtype=np.uint8))
    return SidelinkTransmission(sci, subchannel, tb, pscch_cyclic_shift)


@lru_cache(maxsize=4096)
def _sci_and_format(pool: SubchannelConfig, subchannel: int, n_subchannels: int, mcs: int, transmission_format: int,
                    priority: int, reservation_ms: int) -> tuple[Sci1, pssch.PsschFormat]:
    """The SCI and PSSCH format of an allocation (cached: a vehicle repeats its allocation for seconds)."""
    sci = Sci1(priority=priority, reservation_ms=reservation_ms, riv=pool.riv(subchannel, n_subchannels), mcs=mcs,
               transmission_format=transmission_format)
    return sci, pssch_format(pool, sci)[1]


class SidelinkTransmitter:
    """Maps a subframe's transmissions onto the resource grid and SC-FDMA modulates it."""

    def __init__(self, numerology: Numerology = NUMEROLOGY_20MHZ, pool: SubchannelConfig = PAPER_POOL):
        if pool.n_rb != numerology.n_rb:
            raise ValueError(f"the pool spans {pool.n_rb} RB but the carrier has {numerology.n_rb}")
        self.numerology = numerology
        self.pool = pool
        self._modulator = ScFdmaModulator(numerology)

    def grid(self, transmissions: list[SidelinkTransmission], n_ssf: int) -> np.ndarray:
        """The (14, 12 N_RB) resource grid of one subframe; n_ssf = pool subframe index mod 10."""
        grid = np.zeros((14, self.numerology.n_subcarriers), dtype=np.complex64)
        for tx in transmissions:
            if tx.pscch_cyclic_shift not in pscch.PSCCH_CYCLIC_SHIFTS:
                raise ValueError(f"PSCCH cyclic shift must be one of {pscch.PSCCH_CYCLIC_SHIFTS}")
            n_subchannels, fmt = pssch_format(self.pool, tx.sci)
            control, n_id_x = pscch.encode(_pack(tx.sci, self.pool.riv_bits))
            first = self.pool.pscch_first_prb(tx.subchannel) * SUBCARRIERS_PER_RB
            sc = slice(first, first + pscch.PSCCH_SUBCARRIERS)
            grid[DATA_SYMBOLS, sc] = PSCCH_AMPLITUDE * control
            grid[DMRS_SYMBOLS, sc] = PSCCH_AMPLITUDE * pscch_dmrs(tx.pscch_cyclic_shift)
            data = pssch.encode(tx.transport_block, fmt, n_id_x, n_ssf, tx.sci.retransmission)
            first = self.pool.pssch_first_prb(tx.subchannel, n_subchannels) * SUBCARRIERS_PER_RB
            sd = slice(first, first + fmt.n_subcarriers)
            grid[DATA_SYMBOLS, sd] = data
            grid[DMRS_SYMBOLS, sd] = _pssch_dmrs(n_id_x, n_ssf, fmt.n_prb)
        return grid

    def transmit(self, transmissions: list[SidelinkTransmission], n_ssf: int) -> np.ndarray:
        """30,720 complex64 samples (at 20 MHz) of one subframe; PSSCH REs have unit energy."""
        return self._modulator.modulate(self.grid(transmissions, n_ssf))
