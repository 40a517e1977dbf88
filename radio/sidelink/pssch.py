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
from numba import njit

from radio import crc, modulation, scrambling
from radio.coding import channel_interleaver, ratematch, segmentation, turbo
from radio.coding._turbo_kernels import encode_kernel
from radio.crc import _remainder
from radio.numerology import RATE_MATCH_SYMBOLS, SUBCARRIERS_PER_RB
from radio.ofdm import unitary_fft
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


@dataclass(frozen=True)
class _CodingPlan:
    """Everything PSSCH encoding and decoding need that depends on the format and redundancy version only."""

    seg: segmentation.Segmentation
    slot: np.ndarray  # per sent coded bit (channel-interleaved order): flat index into the blocks' streams
    offsets: tuple[int, ...]  # where code block r's (3, K_r + 4) streams start in the streams buffer
    size: int
    block_crc: str
    pi_plus: np.ndarray  # QPP interleaver of K+
    source: np.ndarray | None  # the inverse of slot when no coded bit is repeated (modulation.inverse_slot_map)


@lru_cache(maxsize=64)
def _coding_plan(fmt: PsschFormat, rv: int) -> _CodingPlan:
    """Rate matching, code block concatenation and channel interleaving are fixed permutations for a
    format and RV: composed, they map each sent coded bit to its place in one buffer holding every code
    block's (3, K + 4) turbo streams. The transmitter gathers through the map, the receiver scatter-adds
    its LLRs through it (deinterleaving and rate recovery). Scrambling, which depends on n_ID^X, is
    applied on the way."""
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
    slot = coded_slot[perm[:sent_bits]].astype(np.int32)  # int32 halves the cached maps, at the same speed
    slot.setflags(write=False)
    return _CodingPlan(seg, slot, tuple(offsets), offset, "24B" if seg.c > 1 else "24A", turbo.interleaver(seg.k_plus),
                       modulation.inverse_slot_map(slot, offset))


def encode(tb_bits: np.ndarray, fmt: PsschFormat, n_id_x: int, n_ssf: int, retransmission: int = 0) -> np.ndarray:
    """Transform-precoded PSSCH symbols, 9 sent symbols x 12 N_PRB.

    CRC24A, segmentation with CRC24B and turbo encoding of every block run in one compiled call into
    the blocks' (3, K + 4) streams; rate matching, concatenation and channel interleaving are then one
    fixed gather (the plan's slot map, restricted to the sent symbols), fused with scrambling and the
    modulation mapper."""
    tb = np.asarray(tb_bits)
    if tb.shape != (fmt.tbs,):
        raise ValueError(f"the transport block must hold TBS = {fmt.tbs} bits, got {tb.shape}")
    tb = np.ascontiguousarray(tb, dtype=np.uint8)
    if tb.size and tb.max() > 1:
        raise ValueError("the transport block must hold only 0 and 1")
    plan = _coding_plan(fmt, _redundancy_version(retransmission))
    seg = plan.seg
    streams = np.empty(plan.size, dtype=np.uint8)
    pi_minus = turbo.interleaver(seg.k_minus) if seg.c_minus else plan.pi_plus
    _segment_encode(tb, seg.c_minus, seg.k_minus, pi_minus, seg.c_plus, seg.k_plus, plan.pi_plus, seg.filler,
                    seg.crc_len, crc._TABLES["24A"], crc._TABLES["24B"], streams)
    c = scrambling.sequence(scrambling_init(n_id_x, n_ssf), plan.slot.size)
    symbols = modulation.modulate_gather_checked(streams, plan.slot, c, fmt.scheme).reshape(SENT_SYMBOLS, fmt.n_subcarriers)
    return unitary_fft(symbols, True, in_place=True)  # transform precoding (36.211 §5.3.3)


def hard_symbols(equalised: np.ndarray, fmt: PsschFormat) -> np.ndarray:
    """The nearest constellation points of equalised, de-precoded PSSCH symbols (9 x 12 N_PRB),
    transform precoded again: the REs the transmitter would have sent for those decisions."""
    levels = modulation._LEVELS[fmt.scheme]
    y = np.asarray(equalised).reshape(SENT_SYMBOLS, fmt.n_subcarriers)

    def nearest(u):
        return levels[np.abs(u[..., None] - levels).argmin(axis=-1)]

    points = (nearest(y.real) + 1j * nearest(y.imag)).astype(np.complex64)
    return unitary_fft(points, True, in_place=True)


_CRC24A_POLY = crc._POLYNOMIALS["24A"][1]
_CRC24B_POLY = crc._POLYNOMIALS["24B"][1]


@njit(cache=True, nogil=True)
def _segment_encode(tb, c_minus, k_minus, pi_minus, c_plus, k_plus, pi_plus, filler, crc_len, table_a, table_b, out):
    """TB -> CRC24A -> code blocks (filler zeros first, CRC24B each when C > 1, 36.212 §5.1.2) -> turbo
    code (§5.1.3.2), each block's (3, K + 4) streams written one after another into out."""
    b = np.empty(tb.size + 24, dtype=np.uint8)
    b[:tb.size] = tb
    parity = _remainder(tb, table_a, 24, _CRC24A_POLY)
    for i in range(24):
        b[tb.size + i] = (parity >> (23 - i)) & 1
    s = 0
    offset = 0
    for r in range(c_minus + c_plus):
        k = k_minus if r < c_minus else k_plus
        start = filler if r == 0 else 0
        payload = k - crc_len - start
        block = np.zeros(k, dtype=np.uint8)
        block[start:start + payload] = b[s:s + payload]
        s += payload
        if crc_len:
            parity = _remainder(block[:k - crc_len], table_b, 24, _CRC24B_POLY)
            for i in range(24):
                block[k - 24 + i] = (parity >> (23 - i)) & 1
        d = encode_kernel(block, pi_minus if r < c_minus else pi_plus)
        out[offset:offset + 3 * (k + 4)] = d.ravel()
        offset += 3 * (k + 4)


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
    the LLRs (see _coding_plan); each code block is turbo decoded until its CRC passes. A code block
    that fails its CRC24B fails the transport block, so the blocks after it are not decoded."""
    return _decode(equalised, noise_var, fmt, n_id_x, n_ssf, retransmission, iterations, algorithm, False)[0]


def decode_or_guess(
    equalised: np.ndarray,
    noise_var: np.ndarray,
    fmt: PsschFormat,
    n_id_x: int,
    n_ssf: int,
    retransmission: int = 0,
    iterations: int = 8,
    algorithm: str = "maxlog",
) -> tuple[np.ndarray | None, np.ndarray]:
    """decode, and the decoder's hard decisions of the TBS bits whether or not the CRCs pass (every
    code block decoded): a failed block's best guess, for decision-directed channel re-estimation."""
    return _decode(equalised, noise_var, fmt, n_id_x, n_ssf, retransmission, iterations, algorithm, True)


def decode_turned(
    equalised: np.ndarray,
    noise_var: np.ndarray,
    fmt: PsschFormat,
    n_id_x: int,
    n_ssf: int,
    retransmission: int,
    hypotheses,
    iterations: int = 8,
    algorithm: str = "maxlog",
) -> np.ndarray | None:
    """decode of equalised with the symbols (rows) of each hypothesis (rows, turn) multiplied by turn:
    the transport block of the first whose CRC passes, or None. The LLRs of the unturned symbols are
    computed once; each hypothesis recomputes its turned rows' only (when no coded bit is repeated;
    else every LLR, as decode)."""
    base = _soft(equalised, noise_var, fmt, n_id_x, n_ssf, retransmission)
    places = {}  # per set of rows: where their LLRs land, computed once
    for rows, turn in hypotheses:
        if rows not in places:
            places[rows] = _row_places(base, fmt, rows)
        tb = _decode_blocks(_turned_soft(base, fmt, rows, turn, places[rows]), base[0], fmt, iterations, algorithm,
                            False)[0]
        if tb is not None:
            return tb
    return None


def _row_places(base, fmt, rows):
    """(slots, descrambling signs) of the LLRs of the symbols `rows`, in their order."""
    plan, sign = base[0], base[3]
    per_row = fmt.n_subcarriers * fmt.modulation_order
    bits = np.concatenate([np.arange(r * per_row, (r + 1) * per_row) for r in rows])
    return np.ascontiguousarray(plan.slot[bits]), np.ascontiguousarray(sign[bits])


def _turned_soft(base, fmt, rows, turn, places=None):
    """_soft's LLR buffer with the symbols `rows` multiplied by turn, from _soft's result `base`
    (places: _row_places of rows, if computed already)."""
    plan, y, inv_nv, sign, soft = base
    rows = list(rows)
    turned = np.ascontiguousarray(y[rows] * np.complex64(turn))
    trial = soft.copy()
    if plan.source is None:  # repetition: every LLR again
        full = y.copy()
        full[rows] = turned
        trial[:] = 0.0
        modulation.soft_scatter_checked(full, inv_nv, fmt.scheme, plan.slot, sign, trial)
    else:  # one-to-one slot map: zero the turned rows' slots, scatter their new LLRs there
        slots, signs = places if places is not None else _row_places(base, fmt, rows)
        trial[slots] = 0.0
        modulation.soft_scatter_checked(turned, np.ascontiguousarray(inv_nv[rows]), fmt.scheme, slots, signs, trial)
    _fill(trial, plan.seg)
    return trial


def _soft(equalised, noise_var, fmt, n_id_x, n_ssf, retransmission):
    """(plan, y, inv_nv, sign, LLRs of every code block's streams in the plan's buffer)."""
    plan = _coding_plan(fmt, _redundancy_version(retransmission))
    y = np.ascontiguousarray(np.asarray(equalised, dtype=np.complex64).reshape(SENT_SYMBOLS, fmt.n_subcarriers))
    inv_nv = (1.0 / np.asarray(noise_var, dtype=np.float64)).astype(np.float32).reshape(-1, 1)
    if inv_nv.shape != (SENT_SYMBOLS, 1) or not np.all(inv_nv > 0):
        raise ValueError("noise_var must hold one positive value per PSSCH symbol")
    sign = scrambling.descrambling_signs(scrambling_init(n_id_x, n_ssf), plan.slot.size)
    if plan.source is not None:
        soft = np.empty(plan.size, dtype=np.float32)
        modulation.soft_gather_checked(y, inv_nv, fmt.scheme, plan.source, sign, soft)
    else:  # repetition: sum the LLRs of each repeated coded bit
        soft = np.zeros(plan.size, dtype=np.float32)
        modulation.soft_scatter_checked(y, inv_nv, fmt.scheme, plan.slot, sign, soft)
    _fill(soft, plan.seg)
    return plan, y, inv_nv, sign, soft


def _fill(soft, seg):
    if seg.filler:
        d_len = seg.block_sizes[0] + 4
        soft[: seg.filler] = ratematch.FILLER_LLR  # d(0) and d(1) of the filler bits: known zeros
        soft[d_len: d_len + seg.filler] = ratematch.FILLER_LLR


def _decode(equalised, noise_var, fmt, n_id_x, n_ssf, retransmission, iterations, algorithm, guess):
    plan, _, _, _, soft = _soft(equalised, noise_var, fmt, n_id_x, n_ssf, retransmission)
    return _decode_blocks(soft, plan, fmt, iterations, algorithm, guess)


def _decode_blocks(soft, plan, fmt, iterations, algorithm, guess):
    seg = plan.seg
    parts = []
    failed = False
    for r, (k, offset) in enumerate(zip(seg.block_sizes, plan.offsets)):
        d_len = k + 4
        bits, _, ok = turbo.decode_crc(soft[offset: offset + 3 * d_len].reshape(3, d_len), plan.block_crc,
                                       iterations, algorithm)
        failed = failed or not ok
        if failed and seg.c > 1 and not guess:
            return None, None
        # Code block desegmentation (inverse of 36.212 §5.1.2): filler and CRC24B removed.
        parts.append(bits[(seg.filler if r == 0 else 0): k - seg.crc_len])
    bits = parts[0] if len(parts) == 1 else np.concatenate(parts)
    if (failed and seg.c > 1) or crc.remainder_checked(bits, "24A") != 0:
        return None, bits[: fmt.tbs]
    return bits[: fmt.tbs], bits[: fmt.tbs]
