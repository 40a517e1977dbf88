"""Modulation of 36.211 §7.1 against its tables, and uncoded BER against the exact Gray-QAM formula."""
import numpy as np
import pytest
from scipy.special import erfc

from radio.modulation import (
    BITS_PER_SYMBOL,
    demodulate,
    demodulate_scatter,
    inverse_slot_map,
    modulate,
    modulate_gather,
    soft_gather_checked,
    soft_scatter_checked,
)
from radio.theory import gray_qam_ber


def test_table_entries():
    # 36.211 Table 7.1.2-1 (QPSK), 7.1.3-1 (16QAM), 7.1.4-1 (64QAM): a few rows each.
    assert np.allclose(modulate([0, 1], "QPSK") * np.sqrt(2), 1 - 1j)
    assert np.allclose(modulate([1, 0], "QPSK") * np.sqrt(2), -1 + 1j)
    assert np.allclose(modulate([0, 0, 0, 1], "16QAM") * np.sqrt(10), 1 + 3j)
    assert np.allclose(modulate([1, 0, 1, 0], "16QAM") * np.sqrt(10), -3 + 1j)
    assert np.allclose(modulate([0, 0, 0, 0, 0, 0], "64QAM") * np.sqrt(42), 3 + 3j)
    assert np.allclose(modulate([0, 0, 1, 0, 0, 0], "64QAM") * np.sqrt(42), 5 + 3j)
    assert np.allclose(modulate([0, 0, 1, 0, 1, 0], "64QAM") * np.sqrt(42), 7 + 3j)
    assert np.allclose(modulate([0, 1, 0, 1, 0, 1], "64QAM") * np.sqrt(42), 3 - 7j)
    assert np.allclose(modulate([0, 0, 0, 1, 0, 1], "64QAM") * np.sqrt(42), 3 + 7j)
    assert np.allclose(modulate([1, 1, 1, 1, 1, 1], "64QAM") * np.sqrt(42), -7 - 7j)


@pytest.mark.parametrize("scheme", BITS_PER_SYMBOL)
def test_unit_energy_and_gray_neighbours(scheme):
    q = BITS_PER_SYMBOL[scheme]
    patterns = ((np.arange(2**q)[:, None] >> np.arange(q - 1, -1, -1)) & 1).astype(np.uint8)
    points = modulate(patterns.reshape(-1), scheme)
    assert np.isclose(np.mean(np.abs(points) ** 2), 1.0)
    # Gray: nearest neighbours differ in exactly one bit.
    d = np.abs(points[:, None] - points[None, :])
    np.fill_diagonal(d, np.inf)
    dmin = d.min()
    for i, j in zip(*np.nonzero(np.isclose(d, dmin))):
        assert np.sum(patterns[i] != patterns[j]) == 1


def test_gray_formula_reduces_to_the_textbook_cases():
    # QPSK: Q(sqrt(2 Eb/N0)) = erfc(sqrt(Eb/N0))/2; 16QAM: the two-term exact form of Proakis.
    g = 10 ** (6.0 / 10)
    assert np.isclose(gray_qam_ber(6.0, "QPSK"), 0.5 * erfc(np.sqrt(g)))
    arg = np.sqrt(4 * g / 10)
    exact_16 = (3 / 8) * erfc(arg) + (1 / 4) * erfc(3 * arg) - (1 / 8) * erfc(5 * arg)
    assert np.isclose(gray_qam_ber(6.0, "16QAM"), exact_16)


@pytest.mark.parametrize("scheme,ebn0_db", [("QPSK", 4.3), ("16QAM", 7.9), ("64QAM", 12.0)])
def test_uncoded_ber_matches_theory_near_1e_2(scheme, ebn0_db):
    q = BITS_PER_SYMBOL[scheme]
    rng = np.random.default_rng(42)
    n_bits = 1_200_000 // q * q
    bits = rng.integers(0, 2, n_bits).astype(np.uint8)
    x = modulate(bits, scheme)
    noise_var = 1.0 / (q * 10 ** (ebn0_db / 10))  # Es = 1, Es/N0 = q Eb/N0
    noise = np.sqrt(noise_var / 2) * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))
    llr = demodulate(x + noise, scheme, noise_var)
    ber = np.mean((llr < 0) != bits)
    theory = gray_qam_ber(ebn0_db, scheme)
    assert 0.005 < theory < 0.02
    assert abs(ber - theory) / theory < 0.05, (ber, theory)


def test_llr_values_are_max_log():
    # QPSK max-log LLR is exactly 2 sqrt(2) y / N0 per dimension.
    y = np.array([0.3 - 0.2j])
    llr = demodulate(y, "QPSK", 0.5)
    assert np.allclose(llr, [2 * np.sqrt(2) * 0.3 / 0.5, 2 * np.sqrt(2) * -0.2 / 0.5])


def test_bad_input():
    with pytest.raises(ValueError, match="scheme"):
        modulate([0, 1], "8PSK")
    with pytest.raises(ValueError, match="multiple of 4"):
        modulate([0, 1], "16QAM")
    with pytest.raises(ValueError, match="noise_var"):
        demodulate(np.ones(2), "QPSK", 0.0)


@pytest.mark.parametrize("scheme", BITS_PER_SYMBOL)
def test_llrs_equal_the_max_log_definition(scheme):
    """min over the constellation points with bit 1 minus min over those with bit 0, over N0."""
    q = BITS_PER_SYMBOL[scheme]
    rng = np.random.default_rng(3)
    y = 1.3 * (rng.standard_normal(4000) + 1j * rng.standard_normal(4000))
    patterns = ((np.arange(2**q)[:, None] >> np.arange(q - 1, -1, -1)) & 1).astype(np.uint8)
    points = modulate(patterns.reshape(-1), scheme).astype(complex)
    d = np.abs(y[:, None] - points[None, :]) ** 2
    expected = np.stack(
        [np.min(np.where(patterns[:, b] == 1, d, np.inf), 1) - np.min(np.where(patterns[:, b] == 0, d, np.inf), 1)
         for b in range(q)], axis=1).reshape(-1) / 0.3
    np.testing.assert_allclose(demodulate(y, scheme, 0.3), expected, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("scheme", BITS_PER_SYMBOL)
@pytest.mark.parametrize("out_dtype", [np.float32, np.float64])
def test_demodulate_scatter_is_demodulate_then_sign_and_scatter_add(scheme, out_dtype):
    q = BITS_PER_SYMBOL[scheme]
    rng = np.random.default_rng(4)
    y = (1.2 * (rng.standard_normal((9, 36)) + 1j * rng.standard_normal((9, 36)))).astype(np.complex64)
    nv = rng.uniform(0.05, 2.0, 9)
    n = y.size * q
    slot = rng.integers(0, n // 2, n)  # repeated slots: their LLRs are summed
    sign = rng.choice([-1.0, 1.0], n).astype(np.float32)
    out = np.full(n // 2, 0.25, dtype=out_dtype)
    demodulate_scatter(y, scheme, nv, slot, sign, out)
    llr = demodulate(y.reshape(-1), scheme, np.repeat(nv, 36)) * sign
    expected = np.full(n // 2, 0.25) + np.bincount(slot, weights=llr.astype(np.float64), minlength=n // 2)
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError):
        demodulate_scatter(y, scheme, nv[:8], slot, sign, out)
    with pytest.raises(ValueError):
        demodulate_scatter(y, scheme, -nv, slot, sign, out)


@pytest.mark.parametrize("scheme", BITS_PER_SYMBOL)
def test_llrs_are_max_log_on_a_fine_grid_through_every_kink(scheme):
    """The closed-form LLRs against the definition along both axes, across and beyond the constellation."""
    q = BITS_PER_SYMBOL[scheme]
    u = np.linspace(-1.6, 1.6, 3201)
    y = np.concatenate([u + 0.1j, 0.1 - 1j * u])
    patterns = ((np.arange(2**q)[:, None] >> np.arange(q - 1, -1, -1)) & 1).astype(np.uint8)
    points = modulate(patterns.reshape(-1), scheme).astype(complex)
    d = np.abs(y[:, None] - points[None, :]) ** 2
    expected = np.stack(
        [np.min(np.where(patterns[:, b] == 1, d, np.inf), 1) - np.min(np.where(patterns[:, b] == 0, d, np.inf), 1)
         for b in range(q)], axis=1).reshape(-1) / 0.7
    np.testing.assert_allclose(demodulate(y, scheme, 0.7), expected, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("scheme", BITS_PER_SYMBOL)
def test_modulate_gather_is_modulate_of_the_gathered_scrambled_bits(scheme):
    q = BITS_PER_SYMBOL[scheme]
    rng = np.random.default_rng(5)
    src = rng.integers(0, 2, 500).astype(np.uint8)
    slot = rng.integers(0, 500, 120 * q)
    scramble = rng.integers(0, 2, slot.size).astype(np.uint8)
    np.testing.assert_array_equal(modulate_gather(src, slot, scramble, scheme), modulate(src[slot] ^ scramble, scheme))
    with pytest.raises(ValueError):
        modulate_gather(src, slot + 500, scramble, scheme)
    with pytest.raises(ValueError):
        modulate_gather(src, slot[:-1], scramble[:-1], scheme)


@pytest.mark.parametrize("scheme", BITS_PER_SYMBOL)
def test_soft_gather_equals_the_scatter_for_a_one_to_one_map(scheme):
    q = BITS_PER_SYMBOL[scheme]
    rng = np.random.default_rng(6)
    y = (rng.standard_normal((9, 24)) + 1j * rng.standard_normal((9, 24))).astype(np.complex64)
    inv_nv = rng.uniform(0.5, 4.0, (9, 1)).astype(np.float32)
    n = y.size * q
    slot = rng.permutation(2 * n)[:n]
    sign = rng.choice([-1.0, 1.0], n).astype(np.float32)
    scattered = np.zeros(2 * n, dtype=np.float32)
    soft_scatter_checked(y, inv_nv, scheme, slot, sign, scattered)
    gathered = np.full(2 * n, np.nan, dtype=np.float32)
    soft_gather_checked(y, inv_nv, scheme, inverse_slot_map(slot, 2 * n), sign, gathered)
    np.testing.assert_array_equal(gathered, scattered)
    assert inverse_slot_map(np.array([0, 3, 3]), 5) is None
