"""PSSCH encoding and decoding (fused index maps) against the chain of 36.212 §5.4.2 / 36.211 §9.3 built
step by step from the clause-tested blocks: CRC, segmentation, turbo code, rate matching, channel
interleaver, scrambling, modulation, transform precoding."""
import numpy as np
import pytest

from radio import crc, modulation, scrambling
from radio.coding import channel_interleaver, ratematch, segmentation, turbo
from radio.ofdm import transform_precode
from radio.sidelink import pssch

# (MCS, N_PRB, transmission format): one and several code blocks, filler bits, repetition (low rate),
# QPSK, 16QAM and 64QAM, Rel-14 (guard symbol counted and punctured) and Rel-15 rate matching.
FORMATS = [(0, 2, 0), (5, 24, 0), (12, 10, 0), (20, 48, 0), (21, 24, 1), (28, 100, 1), (0, 100, 0), (24, 8, 1)]


def reference_encode(tb, fmt, n_id_x, n_ssf, rv):
    blocks, seg = segmentation.segment(crc.attach(tb, "24A"))
    lengths = ratematch.code_block_lengths(fmt.coded_bits, seg.c, fmt.modulation_order)
    coded = np.concatenate([ratematch.turbo_rate_match(turbo.encode(b), e, rv, filler=seg.filler if r == 0 else 0)
                            for r, (b, e) in enumerate(zip(blocks, lengths))])
    interleaved = channel_interleaver.interleave(coded, fmt.modulation_order, fmt.n_symbols)
    scrambled = scrambling.scramble(interleaved, pssch.scrambling_init(n_id_x, n_ssf))
    symbols = modulation.modulate(scrambled, fmt.scheme).reshape(fmt.n_symbols, fmt.n_subcarriers)
    return transform_precode(symbols[:pssch.SENT_SYMBOLS])


def reference_soft_streams(equalised, noise_var, fmt, n_id_x, n_ssf, rv):
    sent_bits = pssch.SENT_SYMBOLS * fmt.n_subcarriers * fmt.modulation_order
    llr = np.zeros(fmt.coded_bits)
    llr[:sent_bits] = modulation.demodulate(equalised.reshape(-1), fmt.scheme, np.repeat(noise_var, fmt.n_subcarriers))
    llr = channel_interleaver.deinterleave(scrambling.descramble_llr(llr, pssch.scrambling_init(n_id_x, n_ssf)),
                                           fmt.modulation_order, fmt.n_symbols)
    seg = segmentation.plan(fmt.tbs + 24)
    lengths = ratematch.code_block_lengths(fmt.coded_bits, seg.c, fmt.modulation_order)
    streams, start = [], 0
    for r, (k, e) in enumerate(zip(seg.block_sizes, lengths)):
        streams.append(ratematch.turbo_rate_recover(llr[start:start + e], k + 4, rv, filler=seg.filler if r == 0 else 0))
        start += e
    return np.concatenate([s.ravel() for s in streams])


@pytest.mark.parametrize("mcs,n_prb,tf", FORMATS)
@pytest.mark.parametrize("retransmission", [0, 1])
def test_encode_equals_the_step_by_step_chain(mcs, n_prb, tf, retransmission):
    fmt = pssch.PsschFormat.from_mcs(mcs, n_prb, tf)
    rng = np.random.default_rng(mcs * 1000 + n_prb)
    tb = rng.integers(0, 2, fmt.tbs).astype(np.uint8)
    rv = 2 if retransmission else 0
    got = pssch.encode(tb, fmt, 40000 + mcs, 7, retransmission)
    np.testing.assert_allclose(got, reference_encode(tb, fmt, 40000 + mcs, 7, rv), atol=1e-6)


@pytest.mark.parametrize("mcs,n_prb,tf", FORMATS)
def test_decoder_soft_streams_equal_the_step_by_step_chain(mcs, n_prb, tf):
    """The fused scatter-add gives the turbo decoder the LLRs descrambling, deinterleaving and rate
    recovery (repetitions summed, filler pinned) would."""
    fmt = pssch.PsschFormat.from_mcs(mcs, n_prb, tf)
    rng = np.random.default_rng(mcs + n_prb)
    y = (0.8 * (rng.standard_normal((9, fmt.n_subcarriers)) + 1j * rng.standard_normal((9, fmt.n_subcarriers))))
    nv = rng.uniform(0.1, 1.0, 9)
    plan = pssch._coding_plan(fmt, 0)
    soft = np.zeros(plan.size, dtype=np.float32)
    sign = scrambling.descrambling_signs(pssch.scrambling_init(321, 4), plan.slot.size)
    modulation.demodulate_scatter(y, fmt.scheme, nv, plan.slot, sign, soft)
    expected = reference_soft_streams(y, nv, fmt, 321, 4, 0)
    filler = expected == ratematch.FILLER_LLR
    np.testing.assert_allclose(soft[~filler], expected[~filler], rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("mcs,n_prb,tf", FORMATS)
@pytest.mark.parametrize("retransmission", [0, 1])
def test_noise_free_round_trip(mcs, n_prb, tf, retransmission):
    fmt = pssch.PsschFormat.from_mcs(mcs, n_prb, tf)
    sent_bits = pssch.SENT_SYMBOLS * fmt.n_subcarriers * fmt.modulation_order
    if (fmt.tbs + 24) / sent_bits > (0.85 if retransmission == 0 else 0.6):
        pytest.skip("not decodable on its own: rate near 1 after the guard's puncturing, or RV 2 alone")
    tb = np.random.default_rng(n_prb).integers(0, 2, fmt.tbs).astype(np.uint8)
    x = np.fft.ifft(pssch.encode(tb, fmt, 999, 2, retransmission), axis=-1, norm="ortho")
    np.testing.assert_array_equal(pssch.decode(x, np.full(9, 0.01), fmt, 999, 2, retransmission), tb)
    assert pssch.decode(x, np.full(9, 0.01), fmt, 998, 2, retransmission) is None  # another n_ID^X's scrambling
