"""Rate matching (36.212 §5.1.4) against a literal transcription of the clause and hand-worked cases."""
import math

import numpy as np
import pytest

from radio.coding import ratematch as rm
from radio.coding import tbcc

NULL = None

# Table 5.1.4-1 (turbo) and Table 5.1.4-2 (convolutional), as printed in the spec.
TABLE_5_1_4_1 = [0, 16, 8, 24, 4, 20, 12, 28, 2, 18, 10, 26, 6, 22, 14, 30,
                 1, 17, 9, 25, 5, 21, 13, 29, 3, 19, 11, 27, 7, 23, 15, 31]
TABLE_5_1_4_2 = [1, 17, 9, 25, 5, 21, 13, 29, 3, 19, 11, 27, 7, 23, 15, 31,
                 0, 16, 8, 24, 4, 20, 12, 28, 2, 18, 10, 26, 6, 22, 14, 30]


# ---- literal transcription of the clause, straightforward loops, entries are labels (i, k) ----

def literal_subblock(stream, perm, d2_rule=False):
    """§5.1.4.1.1 / §5.1.4.2.1 for one stream of labels (None = <NULL>)."""
    D = len(stream)
    C = 32
    R = 0
    while D > R * C:  # the minimum integer R with D <= R C
        R += 1
    K_pi = R * C
    N_D = K_pi - D
    y = [NULL] * N_D + list(stream)
    if d2_rule:
        return [y[(perm[k // R] + C * (k % R) + 1) % K_pi] for k in range(K_pi)]
    matrix = [[y[r * C + col] for col in range(C)] for r in range(R)]  # written row by row
    permuted = [[matrix[r][perm[j]] for j in range(C)] for r in range(R)]
    v = []
    for j in range(C):  # read column by column
        for r in range(R):
            v.append(permuted[r][j])
    return v


def literal_turbo_w(D, F):
    streams = [[(i, k) for k in range(D)] for i in range(3)]
    for i in (0, 1):
        for k in range(F):
            streams[i][k] = NULL
    v0 = literal_subblock(streams[0], TABLE_5_1_4_1)
    v1 = literal_subblock(streams[1], TABLE_5_1_4_1)
    v2 = literal_subblock(streams[2], TABLE_5_1_4_1, d2_rule=True)
    K_pi = len(v0)
    w = [NULL] * (3 * K_pi)
    for k in range(K_pi):
        w[k] = v0[k]
        w[K_pi + 2 * k] = v1[k]
        w[K_pi + 2 * k + 1] = v2[k]
    return w


def literal_turbo_select(D, E, rv, F=0, N_cb=None):
    w = literal_turbo_w(D, F)
    R = len(w) // 96
    if N_cb is None:
        N_cb = len(w)
    k0 = R * (2 * math.ceil(N_cb / (8 * R)) * rv + 2)
    e, k, j = [], 0, 0
    while k < E:
        if w[(k0 + j) % N_cb] is not NULL:
            e.append(w[(k0 + j) % N_cb])
            k += 1
        j += 1
    return e


def literal_conv_select(D, E):
    v = [literal_subblock([(i, k) for k in range(D)], TABLE_5_1_4_2) for i in range(3)]
    w = v[0] + v[1] + v[2]
    K_w = len(w)
    e, k, j = [], 0, 0
    while k < E:
        if w[j % K_w] is not NULL:
            e.append(w[j % K_w])
            k += 1
        j += 1
    return e


def labels_to_bits(labels, d):
    return np.array([d[i, k] for i, k in labels], dtype=np.uint8)


# ---- turbo ----

def test_turbo_permutation_table():
    assert list(rm.TURBO_COLUMN_PERMUTATION) == TABLE_5_1_4_1
    assert TABLE_5_1_4_1[:8] == [0, 16, 8, 24, 4, 20, 12, 28]


@pytest.mark.parametrize("D, F", [(44, 0), (44, 7), (52, 0), (708, 0), (3140, 15), (6148, 0), (100, 31)])
def test_turbo_circular_buffer_matches_clause(D, F):
    expected = [NULL if x is NULL else x[0] * D + x[1] for x in literal_turbo_w(D, F)]
    got = rm.turbo_circular_buffer(D, F)
    np.testing.assert_array_equal(got, [-1 if x is NULL else x for x in expected])


def test_turbo_dummy_count_and_filler():
    for K in (40, 48, 704, 6144):
        D = K + 4
        R = -(-D // 32)
        n_dummy = 32 * R - D
        w = rm.turbo_circular_buffer(D)
        assert w.size == 96 * R
        assert np.count_nonzero(w < 0) == 3 * n_dummy
    # Filler: d(0)_k and d(1)_k are <NULL> for k < F, d(2)_k is not.
    D, F = 52, 7
    w = rm.turbo_circular_buffer(D, F)
    valid = set(w[w >= 0].tolist())
    for k in range(D):
        assert (k in valid) == (k >= F)
        assert (D + k in valid) == (k >= F)
        assert 2 * D + k in valid


def test_turbo_k0_per_rv():
    # K = 40: D = 44, R = 2, K_w = N_cb = 192, ceil(192 / 16) = 12.
    assert [rm.turbo_k0(44, rv) for rv in range(4)] == [4, 52, 100, 148]
    # K = 704 (MCS 5, 8 PRB): D = 708, R = 23, K_w = 2208, ceil(2208 / 184) = 12.
    assert [rm.turbo_k0(708, rv) for rv in range(4)] == [46, 598, 1150, 1702]
    # With a soft-buffer limit N_cb = 1000: ceil(1000 / 184) = 6.
    assert [rm.turbo_k0(708, rv, 1000) for rv in range(4)] == [46, 322, 598, 874]


def test_turbo_known_answer_k40_by_hand():
    # D = 44, R = 2, N_D = 20 dummy bits ahead of each stream. v^(0)_k = y_{P(floor(k/2)) + 32 (k mod 2)}:
    # v_0 = y_0 (dummy), v_1 = y_32 = d_12, v_2 = y_16 (dummy), v_3 = y_48 = d_28, v_4 = y_8 (dummy),
    # v_5 = y_40 = d_20, v_6 = y_24 = d_4, v_7 = y_56 = d_36.
    # d(2): v_0 = y_1 (dummy), v_1 = y_33 = d_13; w interlaces v(1), v(2) from w_64 on.
    w = rm.turbo_circular_buffer(44)
    np.testing.assert_array_equal(w[:8], [-1, 12, -1, 28, -1, 20, 4, 36])
    np.testing.assert_array_equal(w[64:68], [-1, -1, 44 + 12, 88 + 13])
    # rv 0 starts at k0 = 4 (a dummy, skipped): e = d0_20, d0_4, d0_36, ...
    rng = np.random.default_rng(1)
    d = rng.integers(0, 2, (3, 44)).astype(np.uint8)
    e = rm.turbo_rate_match(d, 3, 0)
    np.testing.assert_array_equal(e, [d[0, 20], d[0, 4], d[0, 36]])


@pytest.mark.parametrize(
    "D, E, rv, F, n_cb",
    [(44, 132, 0, 0, None), (44, 100, 0, 0, None), (44, 480, 2, 0, None), (52, 200, 1, 7, None),
     (52, 150, 3, 7, None), (708, 1920, 0, 0, None), (708, 1920, 2, 0, None), (708, 3000, 3, 0, None),
     (708, 900, 1, 0, 1000), (3140, 6000, 2, 15, None)],
)
def test_turbo_rate_match_matches_clause(D, E, rv, F, n_cb):
    rng = np.random.default_rng(D + E + rv)
    d = rng.integers(0, 2, (3, D)).astype(np.uint8)
    d[:2, :F] = 0
    expected = labels_to_bits(literal_turbo_select(D, E, rv, F, n_cb), d)
    got = rm.turbo_rate_match(d, E, rv, filler=F, n_cb=n_cb)
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, expected)


def test_turbo_full_buffer_round_trip_recovers_everything():
    rng = np.random.default_rng(2)
    for K, F in ((40, 0), (48, 5), (704, 0), (1024, 13)):
        D = K + 4
        d = rng.integers(0, 2, (3, D)).astype(np.uint8)
        d[:2, :F] = 0
        n_valid = 3 * D - 2 * F
        for rv in range(4):
            e = rm.turbo_rate_match(d, n_valid, rv, filler=F)
            llr = rm.turbo_rate_recover(1.0 - 2.0 * e, D, rv, filler=F)
            assert llr.shape == (3, D)
            np.testing.assert_array_equal((llr < 0).astype(np.uint8), d)
            # Each transmitted position was seen exactly once; filler positions are known zeros.
            mag = np.abs(llr)
            assert np.all(mag[2] == 1.0) and np.all(mag[:2, F:] == 1.0)
            assert np.all(llr[:2, :F] == rm.FILLER_LLR)


def test_turbo_repetition_sums_llrs():
    D, rv = 44, 2
    n_valid = 132
    E = 2 * n_valid + 50
    llr = rm.turbo_rate_recover(np.ones(E), D, rv)
    assert llr.sum() == E
    assert set(np.unique(llr).tolist()) == {2.0, 3.0}
    # The 50 positions repeated a third time are the first 50 of the selection order.
    order = [x[0] * D + x[1] for x in literal_turbo_select(D, 50, rv)]
    flat = llr.reshape(-1)
    assert np.all(flat[order] == 3.0) and np.count_nonzero(flat == 3.0) == 50
    # Soft values add, they do not overwrite.
    rng = np.random.default_rng(3)
    soft = rng.normal(size=E)
    got = rm.turbo_rate_recover(soft, D, rv).reshape(-1)
    expected = np.zeros(3 * D)
    for value, (i, k) in zip(soft, literal_turbo_select(D, E, rv)):
        expected[i * D + k] += value
    np.testing.assert_allclose(got, expected)


def test_turbo_puncturing_and_harq_combining():
    D, E = 708, 1000
    rng = np.random.default_rng(4)
    soft0 = rng.normal(size=E)
    soft2 = rng.normal(size=E)
    llr0 = rm.turbo_rate_recover(soft0, D, 0)
    assert np.count_nonzero(llr0) == E  # punctured positions stay at 0
    combined = rm.turbo_rate_recover(soft0, D, 0)
    out = rm.turbo_rate_recover(soft2, D, 2, out=combined)
    assert out is combined
    np.testing.assert_allclose(combined, llr0 + rm.turbo_rate_recover(soft2, D, 2))
    # Filler positions are pinned, not accumulated, by combining.
    out = rm.turbo_rate_recover(soft0, 52, 0, filler=7)
    rm.turbo_rate_recover(soft0[:100], 52, 1, filler=7, out=out)
    assert np.all(out[:2, :7] == rm.FILLER_LLR)


def test_turbo_bad_input():
    d = np.zeros((3, 44), np.uint8)
    with pytest.raises(ValueError):
        rm.turbo_rate_match(d, 100, 4)
    with pytest.raises(ValueError):
        rm.turbo_rate_match(d[:2], 100, 0)
    with pytest.raises(ValueError):
        rm.turbo_rate_match(d, -1, 0)
    with pytest.raises(ValueError):
        rm.turbo_rate_match(d, 100, 0, filler=44)
    with pytest.raises(ValueError):
        rm.turbo_rate_match(d, 100, 0, n_cb=193)
    with pytest.raises(ValueError):
        rm.turbo_rate_recover(np.zeros(10), 44, 0, out=np.zeros((3, 40)))


# ---- convolutional ----

def test_conv_permutation_table():
    assert list(rm.CONV_COLUMN_PERMUTATION) == TABLE_5_1_4_2


@pytest.mark.parametrize("D, E", [(48, 480), (48, 144), (48, 100), (40, 480), (57, 200), (30, 90)])
def test_conv_rate_match_matches_clause(D, E):
    rng = np.random.default_rng(D * E)
    d = rng.integers(0, 2, (3, D)).astype(np.uint8)
    np.testing.assert_array_equal(rm.conv_rate_match(d, E), labels_to_bits(literal_conv_select(D, E), d))
    buffer = rm.conv_circular_buffer(D)
    v = [literal_subblock([(i, k) for k in range(D)], TABLE_5_1_4_2) for i in range(3)]
    np.testing.assert_array_equal(buffer, [-1 if x is NULL else x[0] * D + x[1] for x in v[0] + v[1] + v[2]])


def test_conv_pscch_known_answer_by_hand():
    # PSCCH: 48 bits (SCI 32 + CRC 16) -> D = 48, R = 2, K_Pi = 64, 16 dummy bits per stream,
    # K_w = 192 with 144 valid, E = 480 = 3 x 144 + 48.
    # v^(0): y_{P(0)} = y_1 (dummy), y_33 = d_17, y_17 = d_1, y_49 = d_33, y_9 (dummy), y_41 = d_25.
    d = np.random.default_rng(5).integers(0, 2, (3, 48)).astype(np.uint8)
    e = rm.conv_rate_match(d, 480)
    assert e.size == 480
    np.testing.assert_array_equal(e[:4], [d[0, 17], d[0, 1], d[0, 33], d[0, 25]])
    # Streams follow one another: after the 48 valid bits of v(0) come those of v(1).
    np.testing.assert_array_equal(e[48:50], [d[1, 17], d[1, 1]])
    np.testing.assert_array_equal(e[144:148], e[:4])
    counts = rm.conv_rate_recover(np.ones(480), 48)
    assert counts.sum() == 480 and set(np.unique(counts).tolist()) == {3.0, 4.0}
    assert np.all(counts[0] == 4.0) and np.all(counts[1:] == 3.0)


def test_conv_pscch_chain_round_trip():
    rng = np.random.default_rng(6)
    c = rng.integers(0, 2, 48).astype(np.uint8)
    e = rm.conv_rate_match(tbcc.encode(c), 480)
    llr = rm.conv_rate_recover(1.0 - 2.0 * e, 48)
    np.testing.assert_array_equal(tbcc.decode(llr), c)


# ---- code block lengths ----

def test_code_block_lengths():
    # PSSCH MCS 5, 8 PRB: G = 1920, one block, QPSK.
    assert rm.code_block_lengths(1920, 1, 2) == [1920]
    # G = 12008, C = 3, Q_m = 4: G' = 3002, gamma = 2, so block 0 gets 4 x 1000, blocks 1, 2 get 4 x 1001.
    assert rm.code_block_lengths(12008, 3, 4) == [4000, 4004, 4004]
    # Two layers: G' = 12000 / 8 = 1500, C = 4, gamma = 0.
    assert rm.code_block_lengths(12000, 4, 4, n_layers=2) == [3000] * 4
    # Block 1 not transmitted: C' = 2 share G' = 3002, gamma = 0.
    assert rm.code_block_lengths(12008, 3, 4, r_skip=[1]) == [6004, 0, 6004]
    for g, c, q in ((28800, 5, 4), (1200, 3, 2), (960, 7, 2)):
        lengths = rm.code_block_lengths(g, c, q)
        assert sum(lengths) == g and max(lengths) - min(lengths) <= q
    with pytest.raises(ValueError):
        rm.code_block_lengths(1921, 1, 2)
    with pytest.raises(ValueError):
        rm.code_block_lengths(1920, 0, 2)


@pytest.mark.parametrize("D,E,rv,F", [(44, 100, 0, 0), (44, 300, 2, 4), (6148, 7000, 1, 0), (1060, 5000, 3, 12)])
def test_turbo_rate_map_is_what_rate_recovery_sums_into(D, E, rv, F):
    rng = np.random.default_rng(D + E)
    llr = rng.standard_normal(E)
    idx = rm.turbo_rate_map(D, E, rv, F)
    expected = np.bincount(idx, weights=llr, minlength=3 * D).reshape(3, D)
    expected[:2, :F] = rm.FILLER_LLR
    np.testing.assert_allclose(rm.turbo_rate_recover(llr, D, rv, F), expected)
    d = rng.integers(0, 2, (3, D)).astype(np.uint8)
    np.testing.assert_array_equal(rm.turbo_rate_match(d, E, rv, F), d.reshape(-1)[idx])
