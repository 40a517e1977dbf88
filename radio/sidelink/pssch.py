"""PSSCH: a transport block to SC-FDMA symbols and back (36.212 §5.4.2, 36.211 §9.3).

TB -> CRC24A -> code block segmentation (CRC24B) -> turbo code -> rate matching per block -> block
concatenation -> UL-SCH channel interleaver (C_mux = 10) -> scrambling, c_init = n_ID^X 2^14 +
n_ssf 2^9 + 510 -> QPSK/16QAM/64QAM -> symbols x 12 N_PRB -> transform precoding.

Rel-14 (transmission format 0): as for the PSCCH, rate matching counts 10 symbols, the guard symbol 13
among them, and the guard's bits are punctured (36.211 §9.3.6). Rel-15 format 1 rate-matches to the 9
sent symbols instead; its C_mux = 9 is our reading (the number of symbols mapped), not a quoted clause.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from radio import crc, modulation, scrambling
from radio.coding import channel_interleaver, ratematch, segmentation, turbo
from radio.numerology import RATE_MATCH_SYMBOLS, SUBCARRIERS_PER_RB
from radio.ofdm import transform_precode
from radio.tables import pssch_mcs, pssch_tbs

_SCHEMES = {2: "QPSK", 4: "16QAM", 6: "64QAM"}
SENT_SYMBOLS = RATE_MATCH_SYMBOLS - 1


@dataclass(frozen=True)
class PsschFormat:
    """What the SCI tells a receiver about a PSSCH: PRB count, modulation order, TBS (36.213 §14.1.1)."""

    n_prb: int
    modulation_order: int
    tbs: int
    transmission_format: int = 0

    @classmethod
    def from_mcs(cls, i_mcs: int, n_prb: int, transmission_format: int = 0) -> "PsschFormat":
        mcs = pssch_mcs(i_mcs, transmission_format)
        return cls(n_prb, mcs.modulation_order, pssch_tbs(mcs, n_prb, transmission_format), transmission_format)

    @property
    def scheme(self) -> str:
        return _SCHEMES[self.modulation_order]

    @property
    def n_subcarriers(self) -> int:
        return self.n_prb * SUBCARRIERS_PER_RB

    @property
    def n_symbols(self) -> int:
        """Symbols rate matching counts (C_mux): 10 with the guard for format 0, the 9 sent for format 1."""
        return RATE_MATCH_SYMBOLS if self.transmission_format == 0 else SENT_SYMBOLS

    @property
    def coded_bits(self) -> int:
        """G = 12 N_RB x n_symbols x Q_m (facts §4)."""
        return self.n_subcarriers * self.n_symbols * self.modulation_order

    @property
    def code_rate(self) -> float:
        return (self.tbs + 24) / self.coded_bits


def scrambling_init(n_id_x: int, n_ssf: int) -> int:
    """c_init = n_ID^X 2^14 + n_ssf^PSSCH 2^9 + 510 (36.211 §9.3.1)."""
    return n_id_x * (1 << 14) + n_ssf * (1 << 9) + 510


def _redundancy_version(retransmission: int) -> int:
    # The initial transmission uses RV 0 and the blind retransmission RV 2 (facts §2).
    return 2 if retransmission else 0


def encode(tb_bits: np.ndarray, fmt: PsschFormat, n_id_x: int, n_ssf: int, retransmission: int = 0) -> np.ndarray:
    """Transform-precoded PSSCH symbols, 9 sent symbols x 12 N_PRB."""
    tb = np.asarray(tb_bits, dtype=np.uint8)
    if tb.shape != (fmt.tbs,):
        raise ValueError(f"the transport block must hold TBS = {fmt.tbs} bits, got {tb.shape}")
    blocks, seg = segmentation.segment(crc.attach(tb, "24A"))
    lengths = ratematch.code_block_lengths(fmt.coded_bits, seg.c, fmt.modulation_order)
    rv = _redundancy_version(retransmission)
    coded = np.concatenate(
        [
            ratematch.turbo_rate_match(turbo.encode(block), e, rv, filler=seg.filler if r == 0 else 0)
            for r, (block, e) in enumerate(zip(blocks, lengths))
        ]
    )
    interleaved = channel_interleaver.interleave(coded, fmt.modulation_order, fmt.n_symbols)
    scrambled = scrambling.scramble(interleaved, scrambling_init(n_id_x, n_ssf))
    symbols = modulation.modulate(scrambled, fmt.scheme).reshape(fmt.n_symbols, fmt.n_subcarriers)
    return transform_precode(symbols[:SENT_SYMBOLS])


@dataclass(frozen=True)
class _DecodePlan:
    """Everything a PSSCH decoding needs that depends on the format and redundancy version only."""

    seg: segmentation.Segmentation
    slot: np.ndarray  # per sent LLR (channel-interleaved order): flat index into the blocks' soft streams
    offsets: tuple[int, ...]  # where code block r's (3, K_r + 4) streams start in the soft buffer
    size: int
    block_crc: str


@lru_cache(maxsize=64)
def _decode_plan(fmt: PsschFormat, rv: int) -> _DecodePlan:
    """Channel deinterleaving, code block deconcatenation and turbo rate recovery are fixed permutations
    for a format and RV: composed, they send each demodulated LLR to its place in one buffer holding
    every code block's (3, K + 4) turbo streams. Descrambling, which depends on n_ID^X, is a sign."""
    seg = segmentation.plan(fmt.tbs + 24)
    lengths = ratematch.code_block_lengths(fmt.coded_bits, seg.c, fmt.modulation_order)
    coded_slot = np.empty(fmt.coded_bits, dtype=np.int64)
    offsets, start, offset = [], 0, 0
    for r, (k, e) in enumerate(zip(seg.block_sizes, lengths)):
        d_len = k + 4
        coded_slot[start:start + e] = offset + ratematch.turbo_rate_map(d_len, e, rv, seg.filler if r == 0 else 0)
        offsets.append(offset)
        start += e
        offset += 3 * d_len
    sent_bits = SENT_SYMBOLS * fmt.n_subcarriers * fmt.modulation_order  # format 0: the guard's bits are punctured
    perm = channel_interleaver.permutation(fmt.coded_bits, fmt.modulation_order, fmt.n_symbols)
    slot = np.ascontiguousarray(coded_slot[perm[:sent_bits]])
    slot.setflags(write=False)
    return _DecodePlan(seg, slot, tuple(offsets), offset, "24B" if seg.c > 1 else "24A")


def decode(
    equalised: np.ndarray,
    noise_var: np.ndarray,
    fmt: PsschFormat,
    n_id_x: int,
    n_ssf: int,
    retransmission: int = 0,
    iterations: int = 8,
    algorithm: str = "maxlog",
) -> np.ndarray | None:
    """The transport block (None when CRC24A fails) from equalised, de-precoded PSSCH symbols
    (9 x 12 N_PRB) and their per-symbol noise variance.

    Demodulation, descrambling, channel deinterleaving and rate recovery run as one scatter-add of
    the LLRs (see _decode_plan); each code block is turbo decoded until its CRC passes. A code block
    that fails its CRC24B fails the transport block, so the blocks after it are not decoded."""
    plan = _decode_plan(fmt, _redundancy_version(retransmission))
    seg = plan.seg
    y = np.ascontiguousarray(np.asarray(equalised, dtype=np.complex64).reshape(SENT_SYMBOLS, fmt.n_subcarriers))
    inv_nv = (1.0 / np.asarray(noise_var, dtype=np.float64)).astype(np.float32).reshape(-1, 1)
    if inv_nv.shape != (SENT_SYMBOLS, 1) or not np.all(inv_nv > 0):
        raise ValueError("noise_var must hold one positive value per PSSCH symbol")
    sign = scrambling.descrambling_signs(scrambling_init(n_id_x, n_ssf), plan.slot.size)
    soft = np.zeros(plan.size, dtype=np.float32)
    modulation.soft_scatter_checked(y, inv_nv, fmt.scheme, plan.slot, sign, soft)
    if seg.filler:
        d_len = seg.block_sizes[0] + 4
        soft[: seg.filler] = ratematch.FILLER_LLR  # d(0) and d(1) of the filler bits: known zeros
        soft[d_len: d_len + seg.filler] = ratematch.FILLER_LLR
    decoded = []
    for k, offset in zip(seg.block_sizes, plan.offsets):
        d_len = k + 4
        bits, _, ok = turbo.decode_crc(soft[offset: offset + 3 * d_len].reshape(3, d_len), plan.block_crc,
                                       iterations, algorithm)
        if not ok and seg.c > 1:
            return None
        decoded.append(bits)
    bits, blocks_ok = segmentation.desegment(decoded, seg)
    if not (blocks_ok and crc.check(bits, "24A")):
        return None
    return bits[: fmt.tbs]
