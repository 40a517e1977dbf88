"""SC-FDMA modulator/demodulator against the 36.211 §5.6 baseband formula, Parseval and the DFT."""
import numpy as np
import pytest

from radio.numerology import NUMEROLOGY_10MHZ, NUMEROLOGY_20MHZ, Numerology
from radio import ofdm
from radio.ofdm import ScFdmaDemodulator, ScFdmaModulator, all_finite, transform_deprecode, transform_precode, unitary_fft

NUMEROLOGIES = [NUMEROLOGY_20MHZ, NUMEROLOGY_10MHZ]


def random_grid(num, rng, guard_zero=True):
    g = (rng.standard_normal((14, num.n_subcarriers)) + 1j * rng.standard_normal((14, num.n_subcarriers))) / np.sqrt(2)
    if guard_zero:
        g[13] = 0
    return g.astype(np.complex64)


def formula_symbol(num, l, a_row):
    """36.211 §5.6: s_l(t) = sum_k a_k exp(j 2 pi (k + 1/2) df (t - N_CP,l Ts)), 0 <= t < (N_CP,l + N) Ts,
    k = -K/2 .. K/2 - 1, here with t = n Ts and the unitary 1/sqrt(N) scaling."""
    n_fft, k_total = num.n_fft, num.n_subcarriers
    df, ts = 15e3, 1.0 / (15e3 * n_fft)
    n_cp = (160 if l % 7 == 0 else 144) * n_fft // 2048
    t = np.arange(n_cp + n_fft) * ts
    k = np.arange(-k_total // 2, k_total // 2)
    return (np.exp(2j * np.pi * np.outer(t - n_cp * ts, (k + 0.5) * df)) @ a_row) / np.sqrt(n_fft)


@pytest.mark.parametrize("num", NUMEROLOGIES, ids=["20MHz", "10MHz"])
def test_round_trip_is_exact(num):
    rng = np.random.default_rng(1)
    grid = random_grid(num, rng)
    samples = ScFdmaModulator(num).modulate(grid)
    assert samples.dtype == np.complex64 and samples.shape == (15 * num.n_fft,)
    back = ScFdmaDemodulator(num).demodulate(samples)
    assert back.dtype == np.complex64 and back.shape == grid.shape
    np.testing.assert_allclose(back, grid, atol=3e-6)


@pytest.mark.parametrize("num", NUMEROLOGIES, ids=["20MHz", "10MHz"])
def test_modulator_matches_the_36211_formula(num):
    rng = np.random.default_rng(2)
    grid = random_grid(num, rng)
    samples = ScFdmaModulator(num).modulate(grid)
    for l in (0, 1, 6, 7, 12):
        start = sum((160 if s % 7 == 0 else 144) * num.n_fft // 2048 + num.n_fft for s in range(l))
        expected = formula_symbol(num, l, grid[l].astype(np.complex128))
        np.testing.assert_allclose(samples[start:start + expected.size], expected, atol=2e-6)


@pytest.mark.parametrize("k,l", [(0, 0), (599, 2), (600, 7), (1199, 12), (123, 5)])
def test_single_resource_element_is_a_tone_at_the_shifted_frequency(k, l):
    num = NUMEROLOGY_20MHZ
    grid = np.zeros((14, 1200), dtype=np.complex64)
    grid[l, k] = 1.0
    samples = ScFdmaModulator(num).modulate(grid)
    fs = 30.72e6
    f_hz = (k - 600 + 0.5) * 15e3
    n_cp = 160 if l % 7 == 0 else 144
    start = sum((160 if s % 7 == 0 else 144) + 2048 for s in range(l))
    n = np.arange(n_cp + 2048)
    expected = np.exp(2j * np.pi * f_hz * (n - n_cp) / fs) / np.sqrt(2048)
    np.testing.assert_allclose(samples[start:start + n.size], expected, atol=1e-6)
    # Everything else in the subframe is silent.
    rest = np.delete(samples, np.arange(start, start + n.size))
    assert np.max(np.abs(rest)) < 1e-6
    # With the half-subcarrier shift the CP is the symbol's tail times exp(j 2 pi (k+1/2) * (-N)/N) = -1.
    np.testing.assert_allclose(samples[start:start + n_cp], -samples[start + 2048:start + 2048 + n_cp], atol=1e-6)


def test_parseval_with_unitary_scaling():
    num = NUMEROLOGY_20MHZ
    rng = np.random.default_rng(3)
    grid = random_grid(num, rng)
    samples = ScFdmaModulator(num).modulate(grid).astype(np.complex128)
    for l in range(13):
        n_cp = 160 if l % 7 == 0 else 144
        start = sum((160 if s % 7 == 0 else 144) + 2048 for s in range(l)) + n_cp
        body = samples[start:start + 2048]
        assert np.sum(np.abs(body) ** 2) == pytest.approx(np.sum(np.abs(grid[l].astype(np.complex128)) ** 2), rel=1e-5)


def test_noise_variance_per_sample_equals_noise_variance_per_re():
    num = NUMEROLOGY_20MHZ
    rng = np.random.default_rng(4)
    n0 = 0.37
    noise = np.sqrt(n0 / 2) * (rng.standard_normal(30720) + 1j * rng.standard_normal(30720))
    grid = ScFdmaDemodulator(num).demodulate(noise.astype(np.complex64))
    assert np.mean(np.abs(grid[:13]) ** 2) == pytest.approx(n0, rel=0.02)


def test_guard_symbol_is_transmitted_as_zeros():
    num = NUMEROLOGY_20MHZ
    grid = random_grid(num, np.random.default_rng(5), guard_zero=False)
    samples = ScFdmaModulator(num).modulate(grid)
    guard_start = 30720 - (144 + 2048)
    assert np.all(samples[guard_start:] == 0)
    assert np.all(samples[guard_start - 2048:guard_start] != 0)


@pytest.mark.parametrize("tau", [1, 77, 154, 500, 2228, -124])
def test_timing_offset_recovers_a_delayed_subframe(tau):
    num = NUMEROLOGY_20MHZ
    grid = random_grid(num, np.random.default_rng(6))
    samples = ScFdmaModulator(num).modulate(grid)
    shifted = np.zeros_like(samples)
    if tau >= 0:
        shifted[tau:] = samples[:samples.size - tau]
    else:
        shifted[:tau] = samples[-tau:]
    back = ScFdmaDemodulator(num).demodulate(shifted, timing_offset=tau)
    np.testing.assert_allclose(back[:13], grid[:13], atol=3e-6)


def multipath(samples, delays, gains):
    out = np.zeros(samples.size, dtype=np.complex128)
    for d, g in zip(delays, gains):
        if d >= 0:
            out[d:] += g * samples[:samples.size - d]
        else:
            out[:d] += g * samples[-d:]
    return out.astype(np.complex64)


def test_paths_inside_the_window_margin_are_free_of_intersymbol_interference():
    """A channel with paths at -36..+108 samples acts as one complex gain per subcarrier."""
    num = NUMEROLOGY_20MHZ
    grid = random_grid(num, np.random.default_rng(7))
    samples = ScFdmaModulator(num).modulate(grid)
    delays, gains = [-36, 0, 17, 60, 108], [0.3, 1.0, 0.5j, -0.4, 0.2 + 0.2j]
    rx = ScFdmaDemodulator(num).demodulate(multipath(samples, delays, gains))
    k = np.arange(1200) - 600 + 0.5
    h = sum(g * np.exp(-2j * np.pi * k * d / 2048) for d, g in zip(delays, gains))
    np.testing.assert_allclose(rx[:13], grid[:13] * h, atol=2e-5)
    # One sample beyond the margin on either side and interference appears.
    for bad in (109, -37):
        rx = ScFdmaDemodulator(num).demodulate(multipath(samples, [0, bad], [1.0, 0.5]))
        h = 1.0 + 0.5 * np.exp(-2j * np.pi * k * bad / 2048)
        assert np.max(np.abs(rx[:13] - grid[:13] * h)) > 1e-3


def test_transform_precoding_is_the_normalised_dft():
    rng = np.random.default_rng(8)
    for m in (12, 24, 36, 96, 300):
        x = (rng.standard_normal((3, m)) + 1j * rng.standard_normal((3, m))).astype(np.complex64)
        i = np.arange(m)
        dft = np.exp(-2j * np.pi * np.outer(i, i) / m) / np.sqrt(m)
        z = transform_precode(x)
        assert z.dtype == np.complex64
        np.testing.assert_allclose(z, x @ dft.T, atol=1e-5)
        np.testing.assert_allclose(transform_deprecode(z), x, atol=1e-5)


@pytest.mark.parametrize("m", [7, 14, 22, 0])
def test_transform_precoding_rejects_sizes_that_are_not_2a3b5c(m):
    with pytest.raises(ValueError):
        transform_precode(np.ones((2, m), dtype=np.complex64))
    with pytest.raises(ValueError):
        transform_deprecode(np.ones((2, m), dtype=np.complex64))


@pytest.mark.parametrize("bad", [
    np.zeros(30719, dtype=np.complex64),
    np.zeros(30721, dtype=np.complex64),
    np.zeros((2, 15360), dtype=np.complex64),
    np.zeros(30720, dtype=np.float32),
    np.array(["x"] * 30720),
    np.zeros(61440, dtype=np.float32),
], ids=["short", "long", "2d", "real", "strings", "interleaved"])
def test_demodulator_rejects_anything_but_one_subframe_of_complex_samples(bad):
    with pytest.raises(ValueError):
        ScFdmaDemodulator(NUMEROLOGY_20MHZ).demodulate(bad)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, complex(0, np.nan)])
def test_demodulator_rejects_non_finite_samples(value):
    samples = np.zeros(30720, dtype=np.complex64)
    samples[12345] = value
    with pytest.raises(ValueError, match="NaN or infinite"):
        ScFdmaDemodulator(NUMEROLOGY_20MHZ).demodulate(samples)


def test_demodulator_accepts_complex128_and_rejects_bad_timing_offsets():
    dem = ScFdmaDemodulator(NUMEROLOGY_20MHZ)
    assert dem.demodulate(np.zeros(30720, dtype=np.complex128)).dtype == np.complex64
    for bad in (2229, -125, 1.5, "3", True):
        with pytest.raises(ValueError):
            dem.demodulate(np.zeros(30720, dtype=np.complex64), timing_offset=bad)


def test_modulator_rejects_bad_grids():
    mod = ScFdmaModulator(NUMEROLOGY_20MHZ)
    with pytest.raises(ValueError):
        mod.modulate(np.zeros((14, 600), dtype=np.complex64))
    with pytest.raises(ValueError):
        mod.modulate(np.zeros((13, 1200), dtype=np.complex64))
    g = np.zeros((14, 1200), dtype=np.complex64)
    g[3, 4] = np.nan
    with pytest.raises(ValueError):
        mod.modulate(g)
    # A real-valued grid (e.g. BPSK-like test patterns) is a valid complex grid.
    assert mod.modulate(np.ones((14, 1200))).dtype == np.complex64


def test_unsupported_numerology_is_rejected():
    with pytest.raises(ValueError):
        ScFdmaModulator(Numerology(n_rb=100, n_fft=1024))
    with pytest.raises(ValueError):
        ScFdmaDemodulator("20 MHz")


@pytest.mark.parametrize("num", NUMEROLOGIES, ids=["20MHz", "10MHz"])
@pytest.mark.parametrize("tau", [0, 3, -20])
def test_demodulator_equals_the_advanced_window_fft(num, tau):
    """Any samples, not only a modulated grid: the FFT of each window starting N_CP/4 before the CP end,
    half-subcarrier shift undone, times the window-advance compensation exp(j 2 pi k' d / N)."""
    rng = np.random.default_rng(8)
    n, k_total = num.n_fft, num.n_subcarriers
    x = (rng.standard_normal(15 * n) + 1j * rng.standard_normal(15 * n)).astype(np.complex64)
    d = num.cp_length(1) // 4
    k = np.arange(k_total) - k_total // 2
    back = ScFdmaDemodulator(num).demodulate(x, timing_offset=tau)
    for l in range(13):
        start = num.symbol_start(l) + num.cp_length(l) - d + tau
        m = np.arange(n)
        spec = np.fft.fft(x[start:start + n].astype(np.complex128) * np.exp(-1j * np.pi * (m - d) / n), norm="ortho")
        np.testing.assert_allclose(back[l], spec[k % n] * np.exp(2j * np.pi * k * d / n), atol=2e-5)
    assert np.all(back[13] == 0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_all_finite(dtype):
    x = np.random.default_rng(9).standard_normal(1001).astype(dtype) * 1e30
    assert all_finite(x) and all_finite(x[:0])
    for value in (np.nan, np.inf, -np.inf):
        for i in (0, 500, 1000):
            y = x.copy()
            y[i] = value
            assert not all_finite(y)


@pytest.mark.parametrize("direct", [True, False], ids=["pocketfft", "scipy.fft"])
def test_unitary_fft_with_and_without_the_direct_pocketfft_call(direct, monkeypatch):
    if not direct:
        monkeypatch.setattr(ofdm, "_C2C", None)
    rng = np.random.default_rng(10)
    a = (rng.standard_normal((5, 288)) + 1j * rng.standard_normal((5, 288))).astype(np.complex64)
    expected = np.fft.fft(a.astype(np.complex128), axis=-1, norm="ortho")
    np.testing.assert_allclose(unitary_fft(a), expected, atol=2e-5)
    np.testing.assert_allclose(unitary_fft(unitary_fft(a), forward=False), a, atol=2e-5)
    b = a.copy()
    out = unitary_fft(b, in_place=True)
    np.testing.assert_allclose(out, expected, atol=2e-5)
    assert out.dtype == np.complex64 and (not direct or out is b)
