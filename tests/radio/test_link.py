"""Per-link delay, CFO, power and noise levels against their definitions.

- Delay: the ideal delay of a band-limited signal by D samples is the phase ramp exp(-j 2 pi f D) on its
  spectrum; the test builds a periodic signal occupying +/-9 MHz of 30.72 Msps (a 20 MHz LTE carrier's
  occupied band) and delays it exactly with the FFT.
- CFO: y[n] = x[n] exp(j 2 pi f_cfo n / fs) with n the absolute sample index, computed here with exact
  rational arithmetic where the start index is hours into a run.
- Power: with the unitary IFFT of the SC-FDMA modulator, Parseval gives a mean sample power of
  K / N_FFT for K unit-energy resource elements per symbol.
- Noise: kTB with the SI Boltzmann constant at 290 K, -173.98 dBm/Hz, over 30.72 MHz plus a 9 dB noise
  figure: -173.98 + 74.87 + 9 = -90.10 dBm.
"""
import math
from fractions import Fraction

import numpy as np
import pytest

from radio.channel.link import (
    FRACTIONAL_DELAY_TAPS,
    DelayLine,
    LinkPath,
    amplitude_gain,
    apply_cfo,
    cfo_hz,
    dbm_to_mw,
    fractional_delay,
    fractional_delay_taps,
    mean_power_dbm,
    mw_to_dbm,
    noise_power_dbm,
    power_scale,
    propagation_delay_samples,
    received_power_dbm,
    scale_to_power,
    transmitted_samples,
)
from radio.channel.noise import awgn
from radio.numerology import NUMEROLOGY_10MHZ, NUMEROLOGY_20MHZ
from radio.ofdm import ScFdmaModulator

FS = 30.72e6
N = 30720
C = 299_792_458.0


def _random_iq(n, seed):
    rng = np.random.default_rng(seed)
    return ((rng.standard_normal(n) + 1j * rng.standard_normal(n)) / math.sqrt(2)).astype(np.complex64)


def _bandlimited(n_periods=3, seed=0, edge_hz=9e6):
    """A periodic complex signal whose spectrum is random within |f| <= edge_hz and zero outside."""
    m = n_periods * N
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(m, 1 / FS)
    spec = np.zeros(m, complex)
    band = np.abs(f) <= edge_hz
    spec[band] = rng.standard_normal(band.sum()) + 1j * rng.standard_normal(band.sum())
    return spec, f


def _ideal_delay(spec, f, delay):
    return np.fft.ifft(spec * np.exp(-2j * np.pi * f / FS * delay))


def test_propagation_delay_samples():
    # 100 m: 333.56 ns, 10.247 samples at 30.72 Msps.
    assert propagation_delay_samples(100.0, FS) == pytest.approx(100.0 / C * FS, rel=1e-15)
    assert propagation_delay_samples(100.0, FS) == pytest.approx(10.247, abs=1e-3)
    np.testing.assert_allclose(propagation_delay_samples(np.array([0.0, C / FS]), FS), [0.0, 1.0])
    with pytest.raises(ValueError, match="d_m"):
        propagation_delay_samples(-1.0, FS)


@pytest.mark.parametrize("delay", [0, 1, 7, 51, 300])
def test_integer_delays_are_exact(delay):
    x = _random_iq(N, 1)
    hist = _random_iq(400, 2)
    y = fractional_delay(x, float(delay))
    np.testing.assert_array_equal(y, np.concatenate([np.zeros(delay, np.complex64), x[:N - delay]]))
    y = fractional_delay(x, delay, history=hist)
    np.testing.assert_array_equal(y, np.concatenate([hist[hist.size - delay:], x[:N - delay]]))


@pytest.mark.parametrize("delay", [0.25, 0.5, 0.77, 3.01, 12.3, 51.77, 300.5])
def test_fractional_delay_of_bandlimited_signal_matches_ideal(delay):
    spec, f = _bandlimited(seed=3)
    sig = np.fft.ifft(spec)
    x = sig[N:2 * N].astype(np.complex64)
    hist = sig[:N].astype(np.complex64)
    ideal = _ideal_delay(spec, f, delay)[N:2 * N]
    y = fractional_delay(x, delay, history=hist).astype(np.complex128)
    # The last 16 outputs would need samples after x (the next subframe): excluded, as documented.
    keep = N - FRACTIONAL_DELAY_TAPS // 2
    err_db = 10 * math.log10(np.sum(np.abs(y[:keep] - ideal[:keep]) ** 2) / np.sum(np.abs(ideal[:keep]) ** 2))
    # The interpolator's worst-case response error over |f| <= 0.3 fs is -99 dB.
    assert err_db < -90.0


def test_interpolator_response():
    # Unit DC gain, linear phase: symmetric taps at mu = 0.5, and |H(f) - exp(-j 2 pi f (15 + mu))| below
    # -95 dB over |f| <= 9 MHz / 30.72 MHz for every mu.
    f = np.linspace(-9e6 / FS, 9e6 / FS, 1201)
    k = np.arange(FRACTIONAL_DELAY_TAPS)
    worst = 0.0
    for mu in np.linspace(0.0, 1.0, 41)[:-1]:
        h = fractional_delay_taps(mu)
        assert h.sum() == pytest.approx(1.0, abs=1e-14)
        response = np.exp(-2j * np.pi * f[:, None] * k[None, :]) @ h
        worst = max(worst, float(np.max(np.abs(response - np.exp(-2j * np.pi * f * (15 + mu))))))
    assert 20 * math.log10(worst) < -95.0
    h = fractional_delay_taps(0.5)
    np.testing.assert_allclose(h, h[::-1], atol=1e-15)
    # mu = 0 is the unit impulse at tap 15 (sinc zeros at the other integers).
    np.testing.assert_allclose(fractional_delay_taps(0.0), np.eye(FRACTIONAL_DELAY_TAPS)[15], atol=1e-15)


def test_delay_line_is_continuous_across_subframes():
    spec, f = _bandlimited(n_periods=2, seed=4)
    sig = np.fft.ifft(spec).astype(np.complex64)
    delay = 37.4
    whole = fractional_delay(sig, delay)
    line = DelayLine(max_delay_samples=100)
    first = line.apply(sig[:N], delay, start_sample=5 * N)
    second = line.apply(sig[N:], delay, start_sample=6 * N)
    np.testing.assert_allclose(second, whole[N:], atol=1e-6)
    keep = N - FRACTIONAL_DELAY_TAPS // 2
    np.testing.assert_allclose(first[:keep], whole[:keep], atol=1e-6)
    # A burst at the end of one subframe arrives, delayed, at the start of the next.
    burst = np.zeros(N, np.complex64)
    burst[-10:] = 1.0
    line = DelayLine(max_delay_samples=100)
    a = line.apply(burst, 100.0, 0)
    b = line.apply(np.zeros(N, np.complex64), 100.0, N)
    assert np.all(a == 0)
    np.testing.assert_array_equal(np.flatnonzero(b), np.arange(90, 100))
    # A call that does not continue the previous one starts from silence.
    c = line.apply(np.zeros(N, np.complex64), 100.0, 5 * N)
    assert np.all(c == 0)
    with pytest.raises(ValueError, match="max_delay_samples"):
        line.apply(burst, 100.5, 6 * N)


def test_cfo_of_ppm_offsets():
    # TX +0.1 ppm, RX -0.1 ppm at 5.9 GHz: the receiver sees +1180 Hz.
    assert cfo_hz(0.1, -0.1, 5.9e9) == pytest.approx(1180.0, rel=1e-12)
    assert cfo_hz(-0.1, 0.1, 5.9e9) == pytest.approx(-1180.0, rel=1e-12)
    assert cfo_hz(3.0, 3.0, 5.9e9) == 0.0


def test_apply_cfo_matches_definition_and_is_continuous():
    f_cfo = 1180.0
    x = _random_iq(2 * N, 5)
    start = 5 * N
    exact = x.astype(np.complex128) * np.exp(2j * np.pi * f_cfo * (start + np.arange(2 * N)) / FS)
    whole = apply_cfo(x, f_cfo, FS, start)
    assert whole.dtype == np.complex64
    np.testing.assert_allclose(whole, exact, atol=2e-6)
    split = np.concatenate([apply_cfo(x[:N], f_cfo, FS, start), apply_cfo(x[N:], f_cfo, FS, start + N)])
    np.testing.assert_allclose(split, whole, atol=2e-6)
    # Phase of the joint between the two calls: the same as inside one call.
    ones = np.ones(N, np.complex64)
    a = apply_cfo(ones, f_cfo, FS, start)
    b = apply_cfo(ones, f_cfo, FS, start + N)
    step = np.angle(b[0] / a[-1])
    assert step == pytest.approx(2 * np.pi * f_cfo / FS, abs=1e-6)


def test_apply_cfo_phase_stays_exact_after_hours():
    # Subframe 36 000 000 = 10 hours into a run, 1234.5 Hz (both exact binary numbers, as is fs).
    f_cfo = 1234.5
    start = 36_000_000 * N
    cycles = [(Fraction(f_cfo) * (start + int(k)) / Fraction(int(FS))) % 1 for k in (0, N // 2, N - 1)]
    got = apply_cfo(np.ones(N, np.complex64), f_cfo, FS, start)
    for k, c in zip((0, N // 2, N - 1), cycles):
        assert got[k] == pytest.approx(np.exp(2j * np.pi * float(c)), abs=2e-6)
    assert np.all(np.abs(np.abs(got) - 1) < 1e-6)


def test_power_scaling_against_parseval():
    num = NUMEROLOGY_20MHZ
    rng = np.random.default_rng(6)
    grid = np.zeros((14, num.n_subcarriers), np.complex64)
    qpsk = (rng.choice([-1.0, 1.0], (13, num.n_subcarriers)) + 1j * rng.choice([-1.0, 1.0], (13, num.n_subcarriers)))
    grid[:13] = qpsk / math.sqrt(2)
    x = ScFdmaModulator(num).modulate(grid)
    n_tx = transmitted_samples(num)
    assert n_tx == 30720 - (2048 + 144)
    # Unitary IFFT (Parseval): 1200 unit-energy REs per symbol give each symbol body a mean power of
    # exactly 1200 / 2048 per sample; the cyclic prefixes copy random stretches of the bodies, so over
    # the whole transmitted part that holds on average (per-CP power fluctuates by ~1/sqrt(144)).
    bodies = np.concatenate([x[num.symbol_start(l) + num.cp_length(l):][:num.n_fft] for l in range(13)])
    assert np.mean(np.abs(bodies.astype(np.complex128)) ** 2) == pytest.approx(1200 / 2048, rel=1e-5)
    assert mean_power_dbm(x) == pytest.approx(10 * math.log10(1200 / 2048), abs=0.02)
    y = scale_to_power(x, 23.0)
    assert mean_power_dbm(y) == pytest.approx(23.0, abs=1e-4)
    assert np.mean(np.abs(y[:n_tx].astype(np.complex128)) ** 2) == pytest.approx(10 ** 2.3, rel=1e-4)
    assert np.all(y[n_tx:] == 0)
    # A 10-RB allocation: 120 / 2048, and scaling gives the same total power however many RBs.
    small = np.zeros_like(grid)
    small[:13, :120] = grid[:13, :120]
    xs = ScFdmaModulator(num).modulate(small)
    assert mean_power_dbm(xs) == pytest.approx(10 * math.log10(120 / 2048), abs=0.05)
    assert mean_power_dbm(scale_to_power(xs, 10.0)) == pytest.approx(10.0, abs=1e-4)
    # 10 MHz numerology: 600 / 1024.
    g10 = np.zeros((14, NUMEROLOGY_10MHZ.n_subcarriers), np.complex64)
    g10[:13] = grid[:13, :600]
    x10 = ScFdmaModulator(NUMEROLOGY_10MHZ).modulate(g10)
    assert mean_power_dbm(x10, NUMEROLOGY_10MHZ) == pytest.approx(10 * math.log10(600 / 1024), abs=0.05)
    y10 = scale_to_power(x10, -7.0, NUMEROLOGY_10MHZ)
    assert mean_power_dbm(y10, NUMEROLOGY_10MHZ) == pytest.approx(-7.0, abs=1e-4)
    # Without a numerology every sample counts.
    assert mean_power_dbm(np.full(100, 2.0, np.complex64), None) == pytest.approx(10 * math.log10(4.0))
    with pytest.raises(ValueError, match="one subframe"):
        scale_to_power(x[:1000], 0.0)
    with pytest.raises(ValueError, match="all zeros"):
        scale_to_power(np.zeros(N, np.complex64), 0.0)


def test_noise_power_is_ktb_plus_nf():
    ktb = 10 * math.log10(1.380649e-23 * 290 * 30.72e6 / 1e-3)
    assert noise_power_dbm(30.72e6, 9.0) == pytest.approx(ktb + 9.0, abs=1e-12)
    assert noise_power_dbm() == pytest.approx(-173.98 + 74.87 + 9.0, abs=0.01)
    assert noise_power_dbm() == pytest.approx(-90.10, abs=0.01)
    assert noise_power_dbm(15.36e6, 0.0) == pytest.approx(ktb - 10 * math.log10(2), abs=1e-12)


def test_link_budget_in_the_sqrt_mw_convention():
    assert dbm_to_mw(0.0) == 1.0 and dbm_to_mw(30.0) == pytest.approx(1000.0)
    assert mw_to_dbm(1.0) == 0.0 and mw_to_dbm(0.001) == pytest.approx(-30.0)
    assert amplitude_gain(-20.0) == pytest.approx(0.1)
    assert received_power_dbm(23.0, 100.0, 2.5, 6.0) == pytest.approx(23 + 6 - 100 - 2.5)
    np.testing.assert_allclose(received_power_dbm(23.0, np.array([90.0, 110.0]), np.array([-3.0, 3.0])),
                               [-64.0, -90.0])
    # A 23 dBm subframe through 100 dB of loss arrives at -77 dBm; receiver noise added with variance
    # dbm_to_mw(noise_power_dbm()) measures -90.1 dBm on a silent subframe.
    num = NUMEROLOGY_20MHZ
    grid = np.zeros((14, num.n_subcarriers), np.complex64)
    grid[:13] = np.exp(2j * np.pi * np.random.default_rng(8).random((13, num.n_subcarriers)))
    tx = scale_to_power(ScFdmaModulator(num).modulate(grid), 23.0)
    rx = tx * np.float32(amplitude_gain(-100.0))
    assert mean_power_dbm(rx) == pytest.approx(received_power_dbm(23.0, 100.0), abs=1e-3)
    noise = awgn(np.zeros(N, np.complex64), dbm_to_mw(noise_power_dbm()), np.random.default_rng(7))
    # Mean of N exponential samples: relative std 1/sqrt(N) = 0.57 %, 5 sigma = 0.12 dB.
    assert mean_power_dbm(noise, None) == pytest.approx(-90.10, abs=0.13)
    with pytest.raises(ValueError, match="p_mw"):
        mw_to_dbm(0.0)


def test_bad_inputs_raise():
    x = _random_iq(100, 0)
    with pytest.raises(ValueError, match="delay_samples"):
        fractional_delay(x, -0.5)
    with pytest.raises(ValueError, match="delay_samples"):
        fractional_delay(x, float("nan"))
    with pytest.raises(ValueError, match="1-D"):
        fractional_delay(np.zeros((2, 5), np.complex64), 1.0)
    with pytest.raises(ValueError, match="mu"):
        fractional_delay_taps(1.0)
    with pytest.raises(ValueError, match="start_sample"):
        apply_cfo(x, 100.0, FS, -1)
    with pytest.raises(ValueError, match="start_sample"):
        apply_cfo(x, 100.0, FS, 1.5)
    with pytest.raises(ValueError, match="sample_rate_hz"):
        apply_cfo(x, 100.0, 0.0, 0)
    with pytest.raises(ValueError, match="fc_hz"):
        cfo_hz(0.1, 0.0, -1.0)
    with pytest.raises(ValueError, match="max_delay_samples"):
        DelayLine(-1)


@pytest.mark.parametrize("f_cfo,delays", [
    (1180.0, [37.4, 37.4, 37.41]),   # fractional delay with CFO, slowly moving
    (0.0, [0.0, 5.0, 5.5]),          # no CFO; zero, integer and fractional delay
    (-590.0, [2.3, 2.3, 150.7]),     # a delay that outgrows the kept history
])
def test_link_path_adds_the_delayed_rotated_signal_in_one_pass(f_cfo, delays):
    # LinkPath.add_to must equal gain * apply_cfo(DelayLine.apply(x)) (each checked against its
    # definition above), subframe after subframe, added to what acc already holds.
    path = LinkPath(f_cfo, FS)
    line = DelayLine(max_delay_samples=1024)
    for k, delay in enumerate(delays):
        x = _random_iq(N, 10 + k)
        start = (1000 + k) * N
        acc = _random_iq(N, 20 + k)
        expected = acc + np.float32(0.3) * apply_cfo(line.apply(x, delay, start), f_cfo, FS, start)
        path.add_to(acc, x, delay, start, 0.3)
        # At 2.3 samples the path kept 64 samples of history; the first ~100 outputs of a jump to 150.7
        # need older ones, already dropped (the documented growth), so those are left out.
        first = 192 if delay > 100 else 0
        np.testing.assert_allclose(acc[first:], expected[first:], atol=2e-6)
    with pytest.raises(ValueError, match="acc"):
        path.add_to(np.zeros(N, np.complex128), x, 1.0, 0, 1.0)
    with pytest.raises(ValueError, match="delay_samples"):
        path.add_to(np.zeros(N, np.complex64), x, -1.0, 0, 1.0)


def test_power_scale_brings_the_transmitted_part_to_the_power():
    x = _random_iq(N, 3)
    g = power_scale(x, 23.0)
    assert mean_power_dbm(x * np.float32(g)) == pytest.approx(23.0, abs=1e-6)
    np.testing.assert_allclose(scale_to_power(x, 23.0), x * np.float32(g), rtol=1e-6)
