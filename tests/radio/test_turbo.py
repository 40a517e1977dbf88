"""LTE turbo code (TS 36.212 §5.1.3.2): QPP interleaver, PCCC encoder with trellis termination, decoders.

Known answers come from the clause itself (a shift register written here from the text), hand-computed
impulse responses, the QPP formula with Table 5.1.3-3 parameters, and the AFF3CT error-rate reference
curve for LTE turbo K = 6144, rate 1/3, max-log-MAP with extrinsic scaling 0.75, 6 iterations, BPSK/AWGN.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from radio import crc
from radio.coding import turbo
from radio.tables import qpp_block_sizes, qpp_parameters

BLOCK_SIZES = qpp_block_sizes()


def bpsk_llr(d: np.ndarray, ebn0_db: float, rng: np.random.Generator) -> np.ndarray:
    """LLRs 2y/sigma^2 of BPSK (0 -> +1) over real AWGN at Eb/N0 for rate K/(3K + 12)."""
    k = d.shape[1] - 4
    rate = k / (3 * k + 12)
    sigma2 = 1.0 / (2.0 * rate * 10.0 ** (ebn0_db / 10.0))
    y = 1.0 - 2.0 * d + rng.normal(0.0, np.sqrt(sigma2), d.shape)
    return 2.0 * y / sigma2


# ------------------------------------------------------------------------------------------- interleaver


def test_every_qpp_interleaver_is_a_permutation():
    assert len(BLOCK_SIZES) == 188
    for k in BLOCK_SIZES:
        pi = turbo.interleaver(k)
        assert pi.dtype == np.int64 and pi.shape == (k,)
        assert np.array_equal(np.sort(pi), np.arange(k)), k


def test_interleaver_values_from_the_formula():
    # pi(i) = (f1 i + f2 i^2) mod K with Table 5.1.3-3 parameters, evaluated by hand.
    assert qpp_parameters(40) == (3, 10)
    assert turbo.interleaver(40)[:6].tolist() == [0, 13, 6, 19, 12, 25]
    assert turbo.interleaver(40)[39] == (3 * 39 + 10 * 39 * 39) % 40 == 7
    assert qpp_parameters(6144) == (263, 480)
    assert turbo.interleaver(6144)[1] == 743
    assert turbo.interleaver(6144)[6143] == (263 * 6143 + 480 * 6143**2) % 6144 == 217  # i = -1 mod K
    for k in (1056, 4032):
        f1, f2 = qpp_parameters(k)
        pi = turbo.interleaver(k)
        for i in (0, 1, 17, k // 2, k - 1):
            assert pi[i] == (f1 * i + f2 * i * i) % k


def test_interleaver_is_cached_and_read_only():
    assert turbo.interleaver(512) is turbo.interleaver(512)
    with pytest.raises(ValueError):
        turbo.interleaver(512)[0] = 1


# ---------------------------------------------------------------------------------------------- encoder


def clause_encoder(c: np.ndarray) -> np.ndarray:
    """§5.1.3.2 written out: two 8-state RSC encoders (g0 = 1 + D^2 + D^3, g1 = 1 + D + D^3) with
    registers starting at 0, the second fed c'_i = c_pi(i); termination with the switch in the lower
    position, upper encoder first, and the 12 tail bits placed as in §5.1.3.2.2."""
    k = c.size
    pi = [(qpp_parameters(k)[0] * i + qpp_parameters(k)[1] * i * i) % k for i in range(k)]

    def rsc(bits):
        reg = [0, 0, 0]  # D, D^2, D^3
        z = []
        for b in bits:
            fb = reg[1] ^ reg[2]  # feedback taps D^2 and D^3
            a = b ^ fb
            z.append(a ^ reg[0] ^ reg[2])  # output taps 1, D, D^3
            reg = [a, reg[0], reg[1]]
        tail_x, tail_z = [], []
        for _ in range(3):
            x = reg[1] ^ reg[2]  # the input is the feedback, so the register input is 0
            tail_x.append(x)
            tail_z.append(0 ^ reg[0] ^ reg[2])
            reg = [0, reg[0], reg[1]]
        assert reg == [0, 0, 0]  # terminated
        return z, tail_x, tail_z

    z, x_t, z_t = rsc([int(b) for b in c])
    z2, x2_t, z2_t = rsc([int(c[pi[i]]) for i in range(k)])
    d = np.zeros((3, k + 4), np.uint8)
    d[0, :k], d[1, :k], d[2, :k] = c, z, z2
    d[0, k:] = [x_t[0], z_t[1], x2_t[0], z2_t[1]]
    d[1, k:] = [z_t[0], x_t[2], z2_t[0], x2_t[2]]
    d[2, k:] = [x_t[1], z_t[2], x2_t[1], z2_t[2]]
    return d


def test_all_zero_input_gives_all_zero_output():
    for k in (40, 6144):
        d = turbo.encode(np.zeros(k, np.uint8))
        assert d.shape == (3, k + 4) and d.dtype == np.uint8
        assert not d.any()


def test_impulse_response_of_the_constituent_encoder():
    # p(D) = (1 + D + D^3) / (1 + D^2 + D^3) by hand: 1, then 1110010 repeating (g0 is primitive, period 7).
    k = 48
    c = np.zeros(k, np.uint8)
    c[0] = 1
    d = turbo.encode(c)
    expected = [1] + [[1, 1, 1, 0, 0, 1, 0][(n - 1) % 7] for n in range(1, k)]
    assert d[1, :k].tolist() == expected
    # pi(0) = 0, so the second encoder sees the same impulse.
    assert d[2, :k].tolist() == expected
    assert d[0, :k].tolist() == c.tolist()


@pytest.mark.parametrize("k", [40, 48, 136, 1056, 6144])
def test_encoder_matches_the_clause_shift_register(k):
    rng = np.random.default_rng(k)
    for _ in range(3):
        c = rng.integers(0, 2, k).astype(np.uint8)
        d = turbo.encode(c)
        assert np.array_equal(d[0, :k], c)  # systematic row is the input
        assert np.array_equal(d, clause_encoder(c))


@settings(max_examples=25, deadline=None)
@given(st.sampled_from([40, 64, 512, 1024]), st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1))
def test_encoder_is_linear(k, seed_a, seed_b):
    a = np.random.default_rng(seed_a).integers(0, 2, k).astype(np.uint8)
    b = np.random.default_rng(seed_b).integers(0, 2, k).astype(np.uint8)
    assert np.array_equal(turbo.encode(a ^ b), turbo.encode(a) ^ turbo.encode(b))


def test_encoder_rejects_bad_input():
    with pytest.raises(ValueError, match="K = 41"):
        turbo.encode(np.zeros(41, np.uint8))
    with pytest.raises(ValueError, match="1-D"):
        turbo.encode(np.zeros((2, 40), np.uint8))
    with pytest.raises(ValueError, match="0 and 1"):
        turbo.encode(np.full(40, 2))


# ---------------------------------------------------------------------------------------------- decoder


@pytest.mark.parametrize("k", [40, 56, 1056, 6144])
@pytest.mark.parametrize("algorithm", ["maxlog", "logmap"])
def test_decoder_corrects_noise_free_input(k, algorithm):
    c = np.random.default_rng(1).integers(0, 2, k).astype(np.uint8)
    llr = 4.0 * (1.0 - 2.0 * turbo.encode(c))
    assert np.array_equal(turbo.decode(llr, 2, algorithm=algorithm), c)
    assert np.array_equal(turbo.decode_reference(llr, 2), c)
    assert np.array_equal(turbo.decode(llr.astype(np.float32), 2), c)


@pytest.mark.parametrize("k", [40, 104, 1024, 6144])
def test_decoder_corrects_moderately_noisy_input(k):
    # At Eb/N0 = 2 dB the channel alone gets ~5% of the bits wrong; the decoder corrects them all.
    rng = np.random.default_rng(2)
    for _ in range(10):
        c = rng.integers(0, 2, k).astype(np.uint8)
        llr = bpsk_llr(turbo.encode(c), 2.0, rng)
        assert np.mean((llr[0, :k] < 0) != c) > 0.02
        assert np.array_equal(turbo.decode(llr), c)
        if k <= 1024:
            assert np.array_equal(turbo.decode(llr, algorithm="logmap"), c)


@pytest.mark.parametrize("k", [48, 1056, 6144])
def test_row_permuting_exchange_equals_the_gather(k):
    # For 16 | K the QPP interleaver is contention-free over the 16 windows, and the fast decoder
    # exchanges extrinsics by permuting whole rows; it must give exactly what the plain gather gives.
    from radio.coding import _turbo_kernels as kernels

    tab, rows, lanes, out_pos, n_win, guard = turbo._windows(k)
    assert rows.shape[1] == n_win + 2 * guard
    rng = np.random.default_rng(k)
    c = rng.integers(0, 2, k).astype(np.uint8)
    llr = bpsk_llr(turbo.encode(c), 0.5, rng)
    results = []
    for r, la in ((rows, lanes), (np.zeros((2, 0), np.int16), np.zeros((4, 0), np.int16))):
        state = kernels.init16(llr, tab, n_win, guard)
        kernels.iterate16(*state, tab, r, la, n_win, guard, 24576, 3, True)
        results.append(state)
    (ws1, ws2, ext1, ext2, nii1, nii2), gathered = results
    assert np.array_equal(ext1, gathered[2]) and np.array_equal(ext2, gathered[3])
    assert np.array_equal(nii1, gathered[4]) and np.array_equal(nii2, gathered[5])
    n_rows = n_win + 2 * guard
    for mine, theirs in ((ws1, gathered[0]), (ws2, gathered[1])):  # a-priori, systematic, parity cells
        cells = np.s_[:n_rows, kernels.P_OFF: kernels.Q_OFF + 16]
        assert np.array_equal(mine[: n_rows * kernels.ROW].reshape(n_rows, -1)[cells],
                              theirs[: n_rows * kernels.ROW].reshape(n_rows, -1)[cells])
    assert turbo._windows(40)[1].shape[1] == 0  # 16 does not divide 40: the gather is used


def test_decoder_is_invariant_to_llr_scale():
    # Max-log-MAP is homogeneous in its inputs; the fast decoder normalises them, so any scale decodes alike.
    rng = np.random.default_rng(3)
    k = 2048
    c = rng.integers(0, 2, k).astype(np.uint8)
    llr = bpsk_llr(turbo.encode(c), 0.8, rng)
    bits = turbo.decode(llr, 4)
    for scale in (1e-3, 0.1, 37.0, 1e4):
        assert np.mean(turbo.decode(llr * scale, 4) != bits) < 1e-3


def test_early_stop_on_crc():
    rng = np.random.default_rng(4)
    k = 6144
    payload = rng.integers(0, 2, k - 24).astype(np.uint8)
    c = crc.attach(payload, "24B")
    llr = bpsk_llr(turbo.encode(c), 1.5, rng)
    calls = []

    def stop(bits):
        calls.append(bits.copy())
        return crc.check(bits, "24B")

    bits, used = turbo.decode_with_iterations(llr, 8, early_stop=stop)
    assert np.array_equal(bits, c)
    assert 1 <= used < 8 and len(calls) == used
    assert crc.check(calls[-1], "24B") and not any(crc.check(b, "24B") for b in calls[:-1])
    # Stopping early gives the same bits as running the same number of iterations outright.
    assert np.array_equal(turbo.decode(llr, used), bits)
    _, n = turbo.decode_with_iterations(llr, 3, early_stop=lambda b: False)
    assert n == 3
    _, n = turbo.decode_with_iterations(llr, 5, algorithm="logmap", early_stop=lambda b: crc.check(b, "24B"))
    assert n < 5


@pytest.mark.parametrize("algorithm", ["maxlog", "logmap"])
def test_decode_crc_equals_early_stop_on_the_crc_check(algorithm):
    rng = np.random.default_rng(5)
    k = 2048
    c = crc.attach(rng.integers(0, 2, k - 24).astype(np.uint8), "24B")
    llr = bpsk_llr(turbo.encode(c), 1.5, rng)
    expected, used = turbo.decode_with_iterations(llr, 8, algorithm, early_stop=lambda b: crc.check(b, "24B"))
    bits, it, ok = turbo.decode_crc(llr.astype(np.float32), "24B", 8, algorithm)
    assert ok and it == used and np.array_equal(bits, expected) and np.array_equal(bits, c)
    # Hopeless input: every iteration runs, the CRC fails, the bits are those of the last iteration.
    noise = rng.normal(0.0, 1.0, llr.shape)
    bits, it, ok = turbo.decode_crc(noise, "24B", 3, algorithm)
    assert not ok and it == 3 and np.array_equal(bits, turbo.decode(noise, 3, algorithm))


def test_decoder_rejects_bad_input():
    llr = np.zeros((3, 44))
    with pytest.raises(ValueError, match="shape"):
        turbo.decode(np.zeros((2, 44)))
    with pytest.raises(ValueError, match="K = 41"):
        turbo.decode(np.zeros((3, 45)))
    with pytest.raises(ValueError, match="algorithm"):
        turbo.decode(llr, algorithm="sova")
    with pytest.raises(ValueError, match="iterations"):
        turbo.decode(llr, iterations=0)
    with pytest.raises(ValueError, match="scaling"):
        turbo.decode(llr, scaling=1.5)
    bad = llr.copy()
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        turbo.decode(bad)


# ------------------------------------------------------------------------- error rate against references

# AFF3CT error_rate_references, TURBO/AWGN/BPSK/RSC_RSC/BCJR/LTE/Turbo_N18432_K6144_BCJR_i6_p32_LTE.txt
# (aff3ct -C TURBO -K 6144 --enc-sub-std LTE -i 6 --dec-sf-type LTE_VEC (extrinsic x 0.75)
#  --dec-sub-max MAX (max-log-MAP), float32, BPSK over AWGN, R = 6144/18444; doi 10.1109/ISTC.2016.7593092):
AFF3CT_EBN0_DB = np.array([0.3, 0.4, 0.5, 0.6, 0.7, 0.8])
AFF3CT_FER = np.array([8.80e-01, 5.61e-01, 2.21e-01, 3.84e-02, 3.89e-03, 3.74e-04])


def aff3ct_fer(ebn0_db: float) -> float:
    """The reference FER interpolated linearly in log(FER) between its 0.1 dB points."""
    return float(10.0 ** np.interp(ebn0_db, AFF3CT_EBN0_DB, np.log10(AFF3CT_FER)))


def frame_errors(ebn0_db, n_frames, seed, decoders, k=6144, iterations=6):
    """Frame error flags of each decoder on the same random frames."""
    rng = np.random.default_rng(seed)
    errors = np.zeros((len(decoders), n_frames), bool)
    for f in range(n_frames):
        c = rng.integers(0, 2, k).astype(np.uint8)
        llr = bpsk_llr(turbo.encode(c), ebn0_db, rng)
        for i, dec in enumerate(decoders):
            errors[i, f] = (dec(llr, iterations) != c).any()
    return errors


@pytest.mark.parametrize("ebn0_db", [0.55, 0.6])
def test_fer_within_a_tenth_of_a_db_of_aff3ct(ebn0_db):
    # 1500 frames: at FER 0.05-0.1 that is 75-150 errors, a relative standard deviation of 8-12%,
    # while the 0.1 dB band spans a factor of 5-10 in FER either way.
    n = 1500
    fer = frame_errors(ebn0_db, n, seed=int(ebn0_db * 100), decoders=[turbo.decode])[0].mean()
    lo, hi = aff3ct_fer(ebn0_db + 0.1), aff3ct_fer(ebn0_db - 0.1)
    assert lo <= fer <= hi, (fer, lo, hi)
    # And inside with confidence: both band edges are rejected by the observed count at the 1e-3 level.
    count = round(fer * n)
    assert stats.binom.sf(count - 1, n, lo) < 1e-3 and stats.binom.cdf(count, n, hi) < 1e-3


@pytest.mark.parametrize("k, ebn0_db, n_frames", [(6144, 0.55, 400), (1056, 0.6, 1500), (40, 1.5, 6000)])
def test_fast_decoder_has_the_plain_decoders_fer(k, ebn0_db, n_frames):
    # Paired frames: McNemar's test on the frames only one of the two decoders gets wrong.
    fast, plain = frame_errors(ebn0_db, n_frames, seed=k, k=k, decoders=[turbo.decode, turbo.decode_reference])
    assert 0.02 < plain.mean() < 0.5  # a point where both decoders make errors
    only_fast = int(np.sum(fast & ~plain))
    only_plain = int(np.sum(plain & ~fast))
    n = only_fast + only_plain
    p_value = 1.0 if n == 0 else 2 * stats.binom.cdf(min(only_fast, only_plain), n, 0.5)
    assert p_value > 1e-3, (only_fast, only_plain, fast.mean(), plain.mean())
    assert abs(fast.mean() - plain.mean()) < 0.35 * plain.mean() + 0.01
