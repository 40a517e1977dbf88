"""BICM mutual information and MIESM against theory: the BI-AWGN capacity, the Shannon limit of rate-1/2
codes, a Monte Carlo over the real 36.211 constellations, and the limits and bounds of information."""
import math

import numpy as np
import pytest
from scipy import integrate

from radio import modulation
from radio.abstraction import mutual_information as mi
from radio.abstraction.mutual_information import effective_sinr_db, inverse_mutual_information_db, mutual_information


def bi_awgn_capacity(es_n0_db: float) -> float:
    """Capacity of BPSK +-1 over real AWGN of variance sigma^2 = 1 / (2 Es/N0), by adaptive quadrature:
    C = 1 - E[log2(1 + exp(-2 y / sigma^2))], y ~ N(1, sigma^2)."""
    sigma2 = 1 / (2 * 10 ** (es_n0_db / 10))
    s = math.sqrt(sigma2)

    def integrand(z):
        y = 1 + s * z
        return math.exp(-z * z / 2) / math.sqrt(2 * math.pi) * np.logaddexp(0, -2 * y / sigma2) / math.log(2)

    return 1 - integrate.quad(integrand, -40, 40, limit=400)[0]


@pytest.mark.parametrize("snr_db", [-10.0, -3.0, 0.0, 3.0, 6.0, 10.0])
def test_qpsk_is_two_bpsk_channels_exactly(snr_db):
    # Gray QPSK at Es/N0 is two BPSK channels at Es/N0 - 3 dB (half the energy per dimension).
    assert mutual_information(10 ** (snr_db / 10), 2) == pytest.approx(
        bi_awgn_capacity(snr_db - 10 * math.log10(2)), abs=2e-6)


def test_qpsk_reaches_half_a_bit_at_the_shannon_limit_of_rate_one_half():
    # The BI-AWGN Shannon limit of rate 1/2 is Eb/N0 = 0.187 dB; QPSK at rate 1/2 has Es = Eb.
    assert mutual_information(10 ** (0.187 / 10), 2) == pytest.approx(0.5, abs=2e-4)
    assert inverse_mutual_information_db(0.5, 2) == pytest.approx(0.187, abs=0.005)


@pytest.mark.parametrize("scheme,snr_db", [("16QAM", 4.0), ("16QAM", 12.0), ("64QAM", 10.0), ("64QAM", 18.0)])
def test_matches_a_monte_carlo_over_the_real_constellation(scheme, snr_db):
    """Exact LLRs over every point of radio.modulation's 36.211 mapping: I = 1 - E[log2(1 + e^{-s L})]."""
    q = modulation.BITS_PER_SYMBOL[scheme]
    rng = np.random.default_rng(5)
    patterns = ((np.arange(1 << q)[:, None] >> np.arange(q - 1, -1, -1)) & 1).astype(np.uint8)
    points = modulation.modulate(patterns.ravel(), scheme).astype(np.complex128)
    n = 40_000
    index = rng.integers(0, 1 << q, n)
    n0 = 10 ** (-snr_db / 10)
    y = points[index] + math.sqrt(n0 / 2) * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
    ll = -np.abs(y[:, None] - points[None, :]) ** 2 / n0  # (n, 2^q)
    losses = []
    for i in range(q):
        zero = patterns[:, i] == 0
        llr = np.logaddexp.reduce(ll[:, zero], axis=1) - np.logaddexp.reduce(ll[:, ~zero], axis=1)
        sign = 1 - 2 * patterns[index, i].astype(np.float64)
        losses.append(np.logaddexp(0, -sign * llr) / math.log(2))
    per_symbol = np.mean(losses, axis=0)
    estimate, stderr = 1 - per_symbol.mean(), per_symbol.std() / math.sqrt(n)
    assert abs(mutual_information(10 ** (snr_db / 10), q) - estimate) < 4 * stderr + 1e-4


@pytest.mark.parametrize("q", [2, 4, 6])
def test_limits_monotone_and_below_shannon(q):
    snr_db, values = mi.mi_table(q)
    assert values[0] < 1e-3 and values[-1] == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.diff(values) >= 0)
    assert np.all(np.diff(values[values < 1 - 1e-9]) > 0)
    # q bits of BICM information per symbol never exceed the Gaussian-input capacity log2(1 + SNR).
    assert np.all(q * values <= np.log2(1 + 10 ** (snr_db / 10)) + 1e-9)
    # Higher orders carry less information per coded bit at the same SNR.
    if q > 2:
        assert np.all(values <= mi.mi_table(q - 2)[1] + 1e-12)


@pytest.mark.parametrize("q", [2, 4, 6])
def test_shipped_table_is_the_quadrature(q):
    grid = mi.SNR_GRID_DB[::37]
    assert np.allclose(mutual_information(10 ** (grid / 10), q), mi.bicm_mi_exact(grid, q), atol=1e-9)
    # The quadrature has converged: twice the nodes moves it by < 1e-6.
    assert np.max(np.abs(mi.bicm_mi_exact(grid, q) - mi.bicm_mi_exact(grid, q, nodes=2 * mi.GH_NODES))) < 1e-6


@pytest.mark.parametrize("q", [2, 4, 6])
def test_inverse_round_trips(q):
    snr_db = np.linspace(-20, 25 if q == 6 else 15, 50)
    assert np.allclose(inverse_mutual_information_db(mutual_information(10 ** (snr_db / 10), q), q), snr_db,
                       atol=1e-6)


def test_effective_sinr_of_a_flat_channel_is_its_sinr():
    for q in (2, 4, 6):
        for beta in (0.7, 1.0, 3.0):
            assert effective_sinr_db(np.full(24, 10 ** 0.5), q, beta=beta) == pytest.approx(5.0, abs=1e-6)


def test_effective_sinr_lies_between_the_worst_rb_and_the_mean_power():
    rng = np.random.default_rng(2)
    sinr = 10 ** (rng.normal(10, 6, (100, 24)) / 10)
    for q in (2, 4, 6):
        eff = effective_sinr_db(sinr, q)
        assert eff.shape == (100,)
        assert np.all(eff >= 10 * np.log10(sinr.min(axis=1)) - 1e-9)
        assert np.all(eff <= 10 * np.log10(sinr.mean(axis=1)) + 1e-9)  # Jensen: I is concave in SNR
        # A smaller beta penalises the spread more (as EESM's: beta -> 0 tends to the worst RB).
        assert np.all(effective_sinr_db(sinr, q, beta=0.5) <= eff + 1e-9)
    assert effective_sinr_db(sinr, 4, axis=None) == pytest.approx(
        float(inverse_mutual_information_db(mutual_information(sinr, 4).mean(), 4)))


def test_effective_sinr_rejects_bad_input():
    with pytest.raises(ValueError, match="bits_per_symbol"):
        effective_sinr_db([1.0], 3)
    with pytest.raises(ValueError, match="linear"):
        effective_sinr_db([-1.0, 2.0], 2)
    with pytest.raises(ValueError, match="at least one"):
        effective_sinr_db([], 2)
    with pytest.raises(ValueError, match="beta"):
        effective_sinr_db([1.0], 2, beta=0)


def test_sc_fdma_sinr_is_what_the_receivers_mmse_equaliser_delivers():
    """Despread symbols of radio.estimation.equalize_data over a frequency-selective channel: their
    measured error power is 1 / sc_fdma_sinr of the subcarrier SINRs (and far from the per-subcarrier
    mean that MIESM over subcarriers would assume)."""
    from radio.estimation import equalize_data
    from radio.numerology import DATA_SYMBOLS
    from radio.ofdm import transform_precode

    rng = np.random.default_rng(4)
    m, n0 = 288, 10 ** (-12 / 10)
    h = ((rng.standard_normal((9, m)) + 1j * rng.standard_normal((9, m))) / np.sqrt(2)).astype(np.complex64)
    error = np.zeros(9)
    trials = 40  # the same channel, 40 x 288 symbols each: a standard error of ~0.04 dB
    for _ in range(trials):
        bits = rng.integers(0, 2, 9 * m * 4, dtype=np.uint8)
        x = modulation.modulate(bits, "16QAM").reshape(9, m)
        grid = np.zeros((14, m), np.complex64)
        noise = np.sqrt(n0 / 2) * (rng.standard_normal((9, m)) + 1j * rng.standard_normal((9, m)))
        grid[list(DATA_SYMBOLS)] = h * transform_precode(x).reshape(9, m) + noise
        estimate, _ = equalize_data(grid, 0, h, n0)
        error += np.mean(np.abs(estimate - x) ** 2, axis=1) / trials
    measured = 1 / error
    predicted = mi.sc_fdma_sinr(np.abs(h) ** 2 / n0)
    assert np.allclose(10 * np.log10(measured), 10 * np.log10(predicted), atol=0.15)
    assert np.all(predicted < 0.5 * np.mean(np.abs(h) ** 2 / n0, axis=1))  # Rayleigh: far below the mean SINR


def test_pssch_effective_sinr_axes():
    rng = np.random.default_rng(6)
    sinr = 10 ** (rng.normal(8, 5, (7, 9, 24)) / 10)
    per_symbol = mi.pssch_effective_sinr_db(sinr, 4, per_symbol=True)
    assert per_symbol.shape == (7,)
    assert np.allclose(per_symbol, effective_sinr_db(mi.sc_fdma_sinr(sinr), 4))
    whole = mi.pssch_effective_sinr_db(sinr[:, 0, :], 4)
    assert np.allclose(whole, 10 * np.log10(mi.sc_fdma_sinr(sinr[:, 0, :])))
    # A flat allocation: the effective SINR is the SINR.
    assert mi.pssch_effective_sinr_db(np.full(24, 10.0), 2) == pytest.approx(10.0)
    assert mi.pscch_effective_sinr_db(np.full(24, 10.0)) == pytest.approx(10.0)
