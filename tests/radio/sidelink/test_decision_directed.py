"""The pieces of the PSSCH receiver's decision-directed re-estimation: the decoder's guess of a failed
transport block, the hard decisions re-precoded, and the receiver's switch."""
import numpy as np
import pytest

from radio.channel.noise import awgn
from radio.ofdm import transform_deprecode
from radio.sidelink import pssch
from radio.sidelink.pool import PAPER_POOL
from radio.sidelink.receiver import SidelinkReceiver, _phase_hypotheses
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission


@pytest.mark.parametrize("mcs,n_prb", [(9, 10), (14, 24)])  # one code block, and C = 2 (16QAM, TBS 6200)
def test_decode_or_guess(mcs, n_prb):
    rng = np.random.default_rng(3)
    fmt = pssch.PsschFormat.from_mcs(mcs, n_prb)
    tb = rng.integers(0, 2, fmt.tbs).astype(np.uint8)
    x = transform_deprecode(pssch.encode(tb, fmt, 77, 3))
    nv = np.full(9, 0.01)
    decoded, guess = pssch.decode_or_guess(x, nv, fmt, 77, 3)
    np.testing.assert_array_equal(decoded, tb)
    np.testing.assert_array_equal(guess, tb)
    # A few symbols turned by 90 degrees (a wrong channel estimate) fail the CRC, but the guess is mostly right.
    bad = x.copy()
    bad[0] *= 1j
    bad[8] *= 1j
    decoded, guess = pssch.decode_or_guess(bad, nv, fmt, 77, 3)
    assert decoded is None and pssch.decode(bad, nv, fmt, 77, 3) is None
    assert guess.shape == (fmt.tbs,) and 0 < np.mean(guess != tb) < 0.3


@pytest.mark.parametrize("mcs", [9, 15, 21])  # QPSK, 16QAM, 64QAM (format 1)
def test_hard_symbols_rebuild_the_sent_res(mcs):
    tf = 1 if mcs == 21 else 0
    fmt = pssch.PsschFormat.from_mcs(mcs, 10, tf)
    rng = np.random.default_rng(mcs)
    sent = pssch.encode(rng.integers(0, 2, fmt.tbs).astype(np.uint8), fmt, 5, 1)
    noisy = transform_deprecode(sent) + 0.02 * (rng.standard_normal(sent.shape) + 1j * rng.standard_normal(sent.shape))
    np.testing.assert_allclose(pssch.hard_symbols(noisy, fmt), sent, atol=1e-5)


def test_receiver_re_estimates_only_after_a_failed_crc_on_a_changing_channel(monkeypatch):
    tx = make_transmission(PAPER_POOL, bytes(300), 1, mcs=21, transmission_format=1)
    clean = SidelinkTransmitter(pool=PAPER_POOL).transmit([tx], 0)
    # Two paths Doppler-shifted +1.2 and -0.9 kHz: the channel changes within the subframe.
    t = np.arange(clean.size) / 30.72e6
    spread = (clean * (np.exp(2j * np.pi * 1200 * t) + np.exp(-2j * np.pi * 900 * t + 0.3j)) / np.sqrt(2))
    rng = np.random.default_rng(0)
    calls = []
    original = pssch.encode
    monkeypatch.setattr(pssch, "encode", lambda *a, **k: calls.append(1) or original(*a, **k))
    for iterations in (0, 2, 4):
        rx = SidelinkReceiver(pool=PAPER_POOL, decision_directed_iterations=iterations)
        calls.clear()
        (good,) = rx.receive(awgn(clean, 10 ** -2.5, rng), 0).decoded
        assert good.transport_block is not None and not calls
        # 64QAM at 8 dB: the SCI decodes, the TB not. On a static channel the DMRS estimate's error is
        # far below the noise, so re-estimating cannot help and is skipped ...
        (static,) = rx.receive(awgn(clean, 10 ** -0.8, rng), 0).decoded
        assert static.transport_block is None and not calls
        # ... on a changing one it runs: every second re-estimation re-encodes the decoder's guess.
        (changing,) = rx.receive(awgn(spread.astype(np.complex64), 10 ** -0.8, rng), 0).decoded
        assert changing.transport_block is None
        assert len(calls) == iterations // 2
    for wrong in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="decision_directed_iterations"):
            SidelinkReceiver(decision_directed_iterations=wrong)


@pytest.mark.parametrize("rows,turn", [((0, 1), 1j), ((0,), -1.0), ((1,), -1j)])
def test_phase_hypotheses_undo_a_turned_edge_symbol(rows, turn):
    # An extrapolated symbol whose channel estimate is 90 degrees or more off decides to a turned
    # constellation: 2 of 9 symbols turned fail the CRC, and re-estimating from those decisions cannot
    # see it. The receiver's phase hypotheses of symbols 0-1, 0 and 1 find the turn by the CRC.
    rng = np.random.default_rng(8)
    fmt = pssch.PsschFormat.from_mcs(9, 10)
    tb = rng.integers(0, 2, fmt.tbs).astype(np.uint8)
    x = transform_deprecode(pssch.encode(tb, fmt, 77, 3))
    x = x + 0.05 * (rng.standard_normal(x.shape) + 1j * rng.standard_normal(x.shape))
    nv = np.full(9, 0.005)
    bad = x.copy()
    bad[list(rows)] *= turn
    assert pssch.decode(bad, nv, fmt, 77, 3, 0, 16) is None
    np.testing.assert_array_equal(_phase_hypotheses([(bad, nv)], fmt, 77, 3, 0, "maxlog"), tb)
    # Turned middle symbols or symbol 12 are no hypothesis (estimates interpolated between DMRS, or
    # one symbol from DMRS 11), and a wrong n_ID^X passes no CRC under any turn.
    for other in ([3, 4], [7, 8]):
        turned = x.copy()
        turned[other] *= 1j
        assert _phase_hypotheses([(turned, nv)], fmt, 77, 3, 0, "maxlog") is None
    assert _phase_hypotheses([(bad, nv)], fmt, 78, 3, 0, "maxlog") is None


@pytest.mark.parametrize("mcs,n_prb,tf", [(9, 10, 0), (21, 24, 1), (0, 50, 0)])  # 64QAM C = 2; MCS 0 repeats bits
def test_turned_llrs_equal_a_full_demapping(mcs, n_prb, tf):
    # decode_turned recomputes only the turned symbols' LLRs: the buffer must be the full one's.
    fmt = pssch.PsschFormat.from_mcs(mcs, n_prb, tf)
    rng = np.random.default_rng(mcs)
    x = transform_deprecode(pssch.encode(rng.integers(0, 2, fmt.tbs).astype(np.uint8), fmt, 9, 2))
    x = (x + 0.3 * (rng.standard_normal(x.shape) + 1j * rng.standard_normal(x.shape))).astype(np.complex64)
    nv = rng.uniform(0.05, 0.5, 9)
    base = pssch._soft(x, nv, fmt, 9, 2, 0)
    assert (base[0].source is None) == (mcs == 0)
    for rows, turn in (((0, 1), 1j), ((8,), -1.0), ((3,), -1j)):
        turned = x.copy()
        turned[list(rows)] *= turn
        np.testing.assert_array_equal(pssch._turned_soft(base, fmt, rows, turn), pssch._soft(turned, nv, fmt, 9, 2, 0)[4])
