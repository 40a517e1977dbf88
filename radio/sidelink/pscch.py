"""PSCCH: SCI format 1 to SC-FDMA symbols and back (36.212 §5.4.3, 36.211 §9.4).

32 SCI bits -> CRC16 -> tail-biting convolutional code -> rate matching to E = 480 -> UL-SCH channel
interleaver (C_mux = 10) -> scrambling with c_init = 510 -> QPSK -> 10 symbols x 24 subcarriers ->
transform precoding. The tenth symbol is the guard (symbol 13): counted by rate matching, never sent.
"""
from __future__ import annotations

from functools import cache, lru_cache

import numpy as np

from radio import crc, modulation, scrambling
from radio.coding import channel_interleaver, ratematch, tbcc
from radio.numerology import RATE_MATCH_SYMBOLS
from radio.ofdm import transform_precode

PSCCH_CODED_BITS = 480
PSCCH_C_INIT = 510
PSCCH_SUBCARRIERS = 24
PSCCH_CYCLIC_SHIFTS = (0, 3, 6, 9)
# TM4 power split: PSCCH PSD 3 dB above PSSCH PSD (36.213 §14.2.1.3, as recalled in the facts file).
PSCCH_BOOST_DB = 3.0
_Q_M = 2
_CRC_BITS = 16


def encode(sci_bits: np.ndarray) -> tuple[np.ndarray, int]:
    """PSCCH symbols for an SCI (cached: a semi-persistent reservation repeats the same SCI)."""
    return _encode(np.asarray(sci_bits, dtype=np.uint8).tobytes())


@lru_cache(maxsize=256)
def _encode(sci_bytes: bytes) -> tuple[np.ndarray, int]:
    """Transform-precoded PSCCH symbols (9 sent symbols x 24) and n_ID^X for the PSSCH it announces.

    n_ID^X = sum of p_i 2^(15-i) over the CRC parity bits (36.211 §9.3.1): exactly `crc.crc`'s value."""
    sci_bits = np.frombuffer(sci_bytes, dtype=np.uint8)
    block = crc.attach(sci_bits, "16")
    parity = crc.crc(sci_bits, "16")
    coded = ratematch.conv_rate_match(tbcc.encode(block), PSCCH_CODED_BITS)
    interleaved = channel_interleaver.interleave(coded, _Q_M, RATE_MATCH_SYMBOLS)
    symbols = modulation.modulate(scrambling.scramble(interleaved, PSCCH_C_INIT), "QPSK")
    grid = transform_precode(symbols.reshape(RATE_MATCH_SYMBOLS, PSCCH_SUBCARRIERS))
    sent = grid[: RATE_MATCH_SYMBOLS - 1]
    sent.setflags(write=False)
    return sent, parity


@cache
def _soft_combining_map(d_len: int) -> tuple[np.ndarray, np.ndarray]:
    """For each sent coded bit (channel-interleaved order), its slot in the (3, D) TBCC streams and its
    descrambling sign: demodulated LLRs go to the decoder in one weighted scatter-add, since every
    permutation on the PSCCH is fixed (c_init 510, E 480, C_mux 10)."""
    sent = (RATE_MATCH_SYMBOLS - 1) * PSCCH_SUBCARRIERS * _Q_M  # the guard symbol's bits are punctured
    coded_bit = channel_interleaver.permutation(PSCCH_CODED_BITS, _Q_M, RATE_MATCH_SYMBOLS)
    slot = np.ascontiguousarray(ratematch.conv_rate_map(d_len, PSCCH_CODED_BITS)[coded_bit[:sent]])
    sign = 1.0 - 2.0 * scrambling.gold(PSCCH_C_INIT, sent).astype(np.float32)
    slot.setflags(write=False)
    sign.setflags(write=False)
    return slot, sign


def decode(equalised: np.ndarray, noise_var: np.ndarray, sci_len: int = 32) -> tuple[np.ndarray | None, int]:
    """SCI bits (None when CRC16 fails) and n_ID^X from equalised, de-precoded PSCCH symbols (9 x 24)
    with their per-symbol noise variance."""
    d_len = sci_len + _CRC_BITS
    slot, sign = _soft_combining_map(d_len)
    soft = np.zeros(3 * d_len)  # float64: repetitions summed in the order of the sent bits, as bincount would
    y = np.ascontiguousarray(np.asarray(equalised, dtype=np.complex64).reshape(RATE_MATCH_SYMBOLS - 1, PSCCH_SUBCARRIERS))
    inv_nv = (1.0 / np.asarray(noise_var, dtype=np.float64)).astype(np.float32).reshape(-1, 1)
    if inv_nv.shape != (RATE_MATCH_SYMBOLS - 1, 1) or not np.all(inv_nv > 0):
        raise ValueError("noise_var must hold one positive value per PSCCH symbol")
    modulation.soft_scatter_checked(y, inv_nv, "QPSK", slot, sign, soft)
    block = tbcc.decode(soft.reshape(3, d_len))
    remainder = crc.remainder_checked(block, "16")
    if remainder != 0:
        return None, crc.crc(block[:sci_len], "16")
    # A block that passes its CRC carries the parity of its first sci_len bits in its last 16.
    return block[:sci_len], crc.bits_value(block[sci_len:])
