"""Channel estimation, equalisation, CFO and timing against known channels, offsets and theory."""
import numpy as np
import pytest

from radio.dmrs import pscch_dmrs, pssch_dmrs
from radio.estimation import (
    CP_CFO_RANGE_HZ,
    DMRS_CFO_RANGE_HZ,
    SYMBOL_TIME_S,
    correct_cfo,
    equalize_data,
    equalize_sc_fdma,
    estimate_cfo,
    estimate_cfo_and_std,
    estimate_data_channel,
    estimate_cfo_dmrs,
    estimate_channel,
    estimate_delay_dmrs,
    estimate_timing,
)
from radio.numerology import DATA_SYMBOLS, DMRS_SYMBOLS, NUMEROLOGY_10MHZ, NUMEROLOGY_20MHZ
from radio.ofdm import ScFdmaDemodulator, ScFdmaModulator, transform_precode

DMRS = list(DMRS_SYMBOLS)
DATA = list(DATA_SYMBOLS)


def cn(rng, shape, var):
    return np.sqrt(var / 2) * (rng.standard_normal(shape) + 1j * rng.standard_normal(shape))


def qpsk(rng, shape):
    return ((2 * rng.integers(0, 2, shape) - 1) + 1j * (2 * rng.integers(0, 2, shape) - 1)) / np.sqrt(2)


def multipath_response(m, delays, gains, n_fft=2048):
    """Frequency response over m consecutive subcarriers of taps at `delays` samples (N_FFT units)."""
    k = np.arange(m)
    return sum(g * np.exp(-2j * np.pi * k * d / n_fft) for d, g in zip(delays, gains))


def test_flat_channel_is_recovered_exactly_without_noise():
    ref = pssch_dmrs(4321, 6, 10)
    h_true = 0.7 * np.exp(0.4j)
    est = estimate_channel(h_true * ref, ref)
    assert est.h.shape == (14, 120) and est.h.dtype == np.complex64
    np.testing.assert_allclose(est.h, h_true, atol=1e-5)
    assert est.noise_var < 1e-8
    assert est.rsrp == pytest.approx(0.49, rel=1e-5)
    assert abs(est.cfo_hz) < 1e-3


@pytest.mark.parametrize("n_prb,ref_fn", [(48, None), (2, "pscch"), (1, None), (100, None)])
def test_smoothing_beats_least_squares_and_noise_variance_is_unbiased(n_prb, ref_fn):
    rng = np.random.default_rng(11)
    m = 12 * n_prb
    ref = pscch_dmrs(3) if ref_fn == "pscch" else pssch_dmrs(999, 1, n_prb)
    n0 = 0.2
    mse_ls, mse, nv = [], [], []
    for _ in range(40):
        gains = cn(rng, 3, 1.0 / 3)
        h = multipath_response(m, [-10, 15, 80], gains)
        rx = h * ref + cn(rng, (4, m), n0)
        est = estimate_channel(rx, ref)
        mse_ls.append(np.mean(np.abs(rx * ref.conj() - h) ** 2))
        mse.append(np.mean(np.abs(est.h_dmrs - h) ** 2))
        nv.append(est.noise_var)
    assert np.mean(mse_ls) == pytest.approx(n0, rel=0.05)
    # Keeping ~M * 144/2048 + 5 of M dimensions: far less noise for wide allocations, some for narrow.
    gain_db = 10 * np.log10(np.mean(mse_ls) / np.mean(mse))
    assert gain_db > (8.0 if m >= 576 else 2.0)
    dof = 40 * 4 * m  # REs the noise variance was averaged over (minus the kept dimensions)
    assert np.mean(nv) == pytest.approx(n0, rel=max(0.03, 6 / np.sqrt(dof)))


def test_noise_variance_estimate_within_a_few_percent_in_one_subframe():
    rng = np.random.default_rng(12)
    ref = pssch_dmrs(31337, 9, 100)
    h = multipath_response(1200, [0, 30, 100], [1.0, 0.5j, 0.25])
    for n0 in (1.0, 0.1, 1e-3):
        est = estimate_channel(h * ref + cn(rng, (4, 1200), n0), ref)
        # 4 x 1200 REs less ~90 kept dimensions per symbol: standard deviation ~1.5 %.
        assert est.noise_var == pytest.approx(n0, rel=0.05)
        assert est.rsrp == pytest.approx(np.mean(np.abs(h) ** 2), rel=0.05)


@pytest.mark.parametrize("doppler_hz", [0.0, 700.0, -1500.0, 2000.0])
def test_time_interpolation_follows_a_doppler_shifted_channel(doppler_hz):
    rng = np.random.default_rng(13)
    ref = pssch_dmrs(77, 2, 8)
    h0 = multipath_response(96, [5, 40], [0.8, 0.3j])
    h_t = h0[None, :] * np.exp(2j * np.pi * doppler_hz * SYMBOL_TIME_S)[:, None]
    n0 = 0.01
    est = estimate_channel(h_t[DMRS] * ref + cn(rng, (4, 96), n0), ref)
    assert est.cfo_hz == pytest.approx(doppler_hz, abs=15.0)
    # The estimate on the data symbols is as good as on the DMRS symbols (well below the RE noise).
    assert np.mean(np.abs(est.h[DATA] - h_t[DATA]) ** 2) < 0.3 * n0
    # Without the rotation, the Wiener interpolator (at the design Doppler the likelihood picks) follows
    # a 1.5 kHz rotation too, less well (plain linear interpolation left more than 10 n0 there); near
    # the DMRS sampling limit (2 kHz: 154 degrees between DMRS symbols) it needs the rotation removed.
    if abs(doppler_hz) >= 1000:
        flat = estimate_channel(h_t[DMRS] * ref + cn(rng, (4, 96), n0), ref, track_rotation=False)
        error = np.mean(np.abs(flat.h[DATA] - h_t[DATA]) ** 2)
        assert error < 3 * n0 if abs(doppler_hz) < 1800 else error > 10 * n0


def test_wrong_pscch_cyclic_shift_shows_no_signal():
    """A wrong n_cs turns the LS estimate into a channel delayed by a multiple of T_u / 4, outside the
    kept delay window, so the estimate's SNR separates the four shifts of the PSCCH blind search."""
    rng = np.random.default_rng(22)
    h = multipath_response(24, [20, 70], [0.9, 0.4j])
    for _ in range(5):
        rx = h * pscch_dmrs(6) + cn(rng, (4, 24), 0.01)
        snr = {n_cs: estimate_channel(rx, pscch_dmrs(n_cs)).snr_db for n_cs in (0, 3, 6, 9)}
        assert snr[6] > 15
        assert max(snr[0], snr[3], snr[9]) < 0


def test_dmrs_cfo_estimate_and_its_alias_range():
    h0 = multipath_response(48, [3], [1.0])
    t = SYMBOL_TIME_S[DMRS]
    for f in (-2000.0, -300.0, 0.0, 1234.0, 2300.0):
        h = h0[None, :] * np.exp(2j * np.pi * f * t)[:, None]
        assert estimate_cfo_dmrs(h) == pytest.approx(f, abs=20.0)
    # 36.211 §9.8 puts the DMRS ~214 us apart: offsets beyond +-2.33 kHz alias by 1 / 214 us.
    assert DMRS_CFO_RANGE_HZ == pytest.approx(1 / (2 * 214.19e-6), rel=1e-3)
    h = h0[None, :] * np.exp(2j * np.pi * 2600.0 * t)[:, None]
    assert estimate_cfo_dmrs(h) == pytest.approx(2600.0 - 2 * DMRS_CFO_RANGE_HZ, abs=30.0)


def test_equalizer_recovers_symbols_of_a_frequency_selective_channel():
    rng = np.random.default_rng(14)
    m = 576
    h = multipath_response(m, [0, 30, 90], [1.0, 0.7 * np.exp(1j), 0.5 * np.exp(2j)])
    x = qpsk(rng, (9, m))
    y = transform_precode(x) * h
    x_hat, nv = equalize_sc_fdma(y, np.tile(h, (9, 1)), 1e-9)
    np.testing.assert_allclose(x_hat, x, atol=1e-3)
    assert x_hat.dtype == np.complex64 and nv.dtype == np.float64 and nv.shape == (9,)


@pytest.mark.parametrize("n0", [0.5, 0.1, 0.01])
def test_effective_noise_variance_matches_the_empirical_error(n0):
    rng = np.random.default_rng(15)
    m, n_sym = 288, 120
    h = multipath_response(m, [0, 30, 90], [1.0, 0.7 * np.exp(1j), 0.5 * np.exp(2j)])
    x = qpsk(rng, (n_sym, m))
    y = transform_precode(x) * h + cn(rng, (n_sym, m), n0)
    x_hat, nv = equalize_sc_fdma(y, np.tile(h, (n_sym, 1)), n0)
    err = x_hat - x
    assert np.mean(err) == pytest.approx(0, abs=0.01)  # unbiased: E[x_hat | x] = x
    assert np.mean(np.abs(err) ** 2) == pytest.approx(nv[0], rel=0.1)
    # Theory: g = mean |h|^2 / (|h|^2 + N0), noise_var_eff = 1/g - 1.
    g = np.mean(np.abs(h) ** 2 / (np.abs(h) ** 2 + n0))
    assert nv[0] == pytest.approx(1 / g - 1, rel=1e-4)


def random_subframe(num, rng):
    grid = qpsk(rng, (14, num.n_subcarriers))
    grid[13] = 0
    return grid, ScFdmaModulator(num).modulate(grid)


def apply_cfo(samples, f_hz, fs):
    return (samples * np.exp(2j * np.pi * f_hz * np.arange(samples.size) / fs)).astype(np.complex64)


@pytest.mark.parametrize("f_hz", [1000.0, -1000.0, 5000.0, -5000.0, 7000.0])
def test_cp_cfo_estimate(f_hz):
    num = NUMEROLOGY_20MHZ
    rng = np.random.default_rng(16)
    _, samples = random_subframe(num, rng)
    rx = apply_cfo(samples, f_hz, num.sample_rate_hz)
    assert estimate_cfo(rx, num) == pytest.approx(f_hz, abs=0.5)
    # With noise at 20 dB: the phase of a sum over n CP pairs has variance (s2 + s2^2 / 2) / n.
    n0 = 0.01
    n_pairs = 2 * 160 + 11 * 144
    sigma_hz = np.sqrt((n0 + n0 ** 2 / 2) / n_pairs) * 15e3 / (2 * np.pi)
    noisy = rx + cn(rng, rx.size, n0).astype(np.complex64)
    assert estimate_cfo(noisy, num) == pytest.approx(f_hz, abs=5 * sigma_hz)
    assert CP_CFO_RANGE_HZ == 7500.0


def test_cfo_correction_restores_the_grid():
    num = NUMEROLOGY_10MHZ
    rng = np.random.default_rng(17)
    grid, samples = random_subframe(num, rng)
    rx = apply_cfo(samples, -3210.0, num.sample_rate_hz)
    fixed = correct_cfo(rx, estimate_cfo(rx, num), num.sample_rate_hz)
    assert fixed.dtype == np.complex64
    np.testing.assert_allclose(ScFdmaDemodulator(num).demodulate(fixed)[:13], grid[:13], atol=1e-4)


@pytest.mark.parametrize("tau", [0, 1, 37, 154, 500, 1500, 2228])
def test_cp_timing_estimate_is_exact_over_the_design_range(tau):
    num = NUMEROLOGY_20MHZ
    rng = np.random.default_rng(18 + tau)
    _, samples = random_subframe(num, rng)
    rx = np.zeros(samples.size, dtype=np.complex64)
    rx[tau:] = samples[:samples.size - tau]
    assert estimate_timing(rx, num) == tau
    # Still exact at 10 dB and with a 3 kHz offset (the metric uses |correlation| only).
    noisy = apply_cfo(rx, 3000.0, num.sample_rate_hz) + cn(rng, rx.size, 0.1).astype(np.complex64)
    assert estimate_timing(noisy, num) == tau


def test_cp_timing_estimate_at_10_mhz():
    num = NUMEROLOGY_10MHZ
    rng = np.random.default_rng(21)
    _, samples = random_subframe(num, rng)
    for tau in (0, 77, 1114):
        rx = np.zeros(samples.size, dtype=np.complex64)
        rx[tau:] = samples[:samples.size - tau]
        assert estimate_timing(rx + cn(rng, rx.size, 0.1).astype(np.complex64), num) == tau


def test_timing_search_range_is_validated():
    num = NUMEROLOGY_20MHZ
    x = np.zeros(30720, dtype=np.complex64)
    with pytest.raises(ValueError):
        estimate_timing(x, num, max_delay_samples=5000)
    with pytest.raises(ValueError):
        estimate_timing(x, num, min_delay_samples=10, max_delay_samples=5)
    with pytest.raises(ValueError):
        estimate_timing(x[:-1], num)


@pytest.mark.parametrize("tau", [0, 5, 50, 108, 300])
def test_dmrs_delay_estimate_from_the_phase_slope(tau):
    num = NUMEROLOGY_20MHZ
    rng = np.random.default_rng(19)
    grid = np.zeros((14, 1200), dtype=np.complex64)
    k0, n_prb = 240, 48
    ref = pssch_dmrs(555, 0, n_prb)
    grid[DMRS, k0:k0 + 12 * n_prb] = ref
    grid[DATA, k0:k0 + 12 * n_prb] = transform_precode(qpsk(rng, (9, 12 * n_prb)))
    samples = ScFdmaModulator(num).modulate(grid)
    rx = np.zeros_like(samples)
    rx[tau:] = samples[:samples.size - tau]
    got = ScFdmaDemodulator(num).demodulate(rx)[DMRS, k0:k0 + 12 * n_prb]
    # Beyond the ISI-free 108 samples the slope is perturbed but still lands on the right sample.
    assert round(estimate_delay_dmrs(got * ref.conj(), num.n_fft)) == tau


def test_full_receiver_chain_on_a_delayed_multipath_link_with_cfo():
    """PSSCH-like allocation through delay 154 + 3 taps + 2.7 kHz CFO + AWGN at 20 dB per RE."""
    num = NUMEROLOGY_20MHZ
    rng = np.random.default_rng(20)
    k0, n_prb, m = 120, 48, 576
    ref = pssch_dmrs(40000, 7, n_prb)
    x = qpsk(rng, (9, m))
    grid = np.zeros((14, 1200), dtype=np.complex64)
    grid[DMRS, k0:k0 + m] = ref
    grid[DATA, k0:k0 + m] = transform_precode(x)
    tx = ScFdmaModulator(num).modulate(grid).astype(np.complex128)
    rx = np.zeros(tx.size, dtype=np.complex128)
    for d, g in zip((154, 170, 214), (0.9, 0.5j, -0.3)):
        rx[d:] += g * tx[:tx.size - d]
    n0 = 0.01
    rx = apply_cfo(rx, 2700.0, num.sample_rate_hz) + cn(rng, rx.size, n0).astype(np.complex64)

    tau = estimate_timing(rx, num)
    assert 154 <= tau <= 214
    rx = correct_cfo(rx, estimate_cfo(rx, num, tau), num.sample_rate_hz)
    rx_grid = ScFdmaDemodulator(num).demodulate(rx, tau)
    est = estimate_channel(rx_grid[DMRS, k0:k0 + m], ref)
    assert est.noise_var == pytest.approx(n0, rel=0.15)
    assert abs(est.cfo_hz) < 100
    x_hat, nv = equalize_sc_fdma(rx_grid[DATA, k0:k0 + m], est.h[DATA], est.noise_var)
    decided = (np.sign(x_hat.real) + 1j * np.sign(x_hat.imag)) / np.sqrt(2)
    np.testing.assert_array_equal(decided, x)
    # Post-equalisation error variance close to the predicted one (estimation error adds a little).
    assert np.mean(np.abs(x_hat - x) ** 2) == pytest.approx(np.mean(nv), rel=0.25)


@pytest.mark.parametrize("call", [
    lambda: estimate_channel(np.ones((3, 24)), pscch_dmrs(0)[:3]),
    lambda: estimate_channel(np.ones((4, 24)), np.ones((4, 12))),
    lambda: estimate_channel(np.full((4, 24), np.nan), pscch_dmrs(0)),
    lambda: estimate_channel(np.ones((4, 24)), 2 * pscch_dmrs(0)),
    lambda: estimate_channel(np.ones((4, 24)), pscch_dmrs(0), delay_window=(0.1, 0.0)),
    lambda: equalize_sc_fdma(np.ones((9, 24)), np.ones((9, 12)), 0.1),
    lambda: equalize_sc_fdma(np.ones((9, 24)), np.ones((9, 24)), -1.0),
    lambda: equalize_sc_fdma(np.ones((9, 24)), np.ones((9, 24)), np.ones(3)),
    lambda: estimate_cfo(np.zeros(30720), NUMEROLOGY_20MHZ),
    lambda: estimate_cfo(np.zeros(30720, dtype=np.complex64), "20MHz"),
    lambda: correct_cfo(np.zeros(10, dtype=np.complex64), np.nan, 30.72e6),
    lambda: correct_cfo(np.zeros(10, dtype=np.complex64), 100.0, 0.0),
    lambda: estimate_cfo_dmrs(np.ones((3, 24))),
    lambda: estimate_delay_dmrs(np.ones((4, 24)), 0),
])
def test_invalid_inputs_are_rejected(call):
    with pytest.raises(ValueError):
        call()


@pytest.mark.parametrize("n_prb,first", [(2, 0), (24, 336), (10, 600)])
def test_receiver_entry_points_equal_estimate_channel_and_equalize_sc_fdma(n_prb, first):
    """estimate_data_channel and equalize_data read the allocation from the grid in place."""
    rng = np.random.default_rng(30 + n_prb)
    m = 12 * n_prb
    ref = pssch_dmrs(777, 4, n_prb) if n_prb > 2 else pscch_dmrs(6)
    grid = cn(rng, (14, 1200), 0.05).astype(np.complex64)
    h_true = multipath_response(m, [0, 20, 60], [1.0, 0.5j, 0.2])
    grid[DMRS, first:first + m] += (h_true * ref).astype(np.complex64)
    grid[DATA, first:first + m] += (h_true * transform_precode(qpsk(rng, (9, m)))).astype(np.complex64)
    # The receiver's entry point leaves the DMRS rotation out of its time model (see its docstring).
    est = estimate_channel(grid[DMRS, first:first + m], ref, track_rotation=False)
    h, noise_var, rsrp, error_var = estimate_data_channel(grid, first, ref)
    np.testing.assert_allclose(h, est.h[DATA], rtol=1e-5, atol=1e-6)
    assert noise_var == pytest.approx(est.noise_var, rel=1e-9) and rsrp == pytest.approx(est.rsrp, rel=1e-9)
    np.testing.assert_allclose(error_var, est.error_var[DATA], rtol=1e-9)
    x_ref, nv_ref = equalize_sc_fdma(grid[DATA, first:first + m], est.h[DATA], est.noise_var + est.error_var[DATA])
    x_hat, nv = equalize_data(grid, first, h, noise_var + error_var)
    np.testing.assert_allclose(x_hat, x_ref, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(nv, nv_ref, rtol=1e-6)


def test_cp_cfo_estimate_and_std_equal_the_direct_sums():
    num = NUMEROLOGY_20MHZ
    rng = np.random.default_rng(31)
    x = cn(rng, 30720, 1.0).astype(np.complex64)
    x = apply_cfo(x + np.roll(x, -2048), 800.0, num.sample_rate_hz)
    for tau in (0, 100):
        idx = np.concatenate([np.arange(num.symbol_start(l), num.symbol_start(l) + num.cp_length(l)) + tau
                              for l in range(13)])
        idx = idx[idx < 30720 - 2048]
        head, tail = x[idx].astype(np.complex128), x[idx + 2048].astype(np.complex128)
        corr = np.vdot(head, tail)
        rho = abs(corr) / (0.5 * (np.vdot(head, head).real + np.vdot(tail, tail).real))
        snr = rho / (1 - rho)
        std = np.sqrt((1 / snr + 0.5 / snr**2) / idx.size) * 15e3 / (2 * np.pi)
        f_hz, std_hz = estimate_cfo_and_std(x, num, tau)
        assert f_hz == pytest.approx(np.angle(-corr) * 15e3 / (2 * np.pi), rel=1e-9)
        assert std_hz == pytest.approx(std, rel=1e-6)
