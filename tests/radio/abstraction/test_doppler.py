"""Inter-carrier interference of a time-varying channel against the fading generator and theory."""
import math

import numpy as np
import pytest

from radio.abstraction.doppler import (doppler_noise_fraction, estimation_error_fraction, ici_power_fraction)
from radio.channel.fading import FadingChannel

FS = 30.72e6
WINDOW = 2048  # the FFT window of 1/15 kHz at 30.72 Msps


def measured_ici(doppler_hz: float, spectrum: str, realisations: int = 300) -> float:
    """1 - |window mean of g|^2 / mean |g|^2 of the generator's flat channel, over many realisations:
    the power a subcarrier loses to its neighbours."""
    kept = total = 0.0
    t = np.arange(WINDOW)
    for seed in range(realisations):
        ch = FadingChannel("flat", doppler_hz, FS, seed, doppler_spectrum=spectrum)
        g = ch.tap_gains(t + 1000 * seed, exact=True)[0]
        kept += abs(g.mean()) ** 2
        total += np.mean(np.abs(g) ** 2)
    return 1 - kept / total


@pytest.mark.parametrize("spectrum", ["clarke", "v2v"])
@pytest.mark.parametrize("doppler_hz", [765.0, 1530.0, 3000.0])
def test_ici_matches_the_fading_generator(spectrum, doppler_hz):
    expected = float(ici_power_fraction(doppler_hz, spectrum))
    assert measured_ici(doppler_hz, spectrum) == pytest.approx(expected, rel=0.15)


def test_ici_small_doppler_limit_and_bounds():
    fd = np.array([10.0, 100.0, 300.0])
    # (pi f_d T)^2 / 6 for Clarke when f_d T is small; never above Li & Cimini's (2 pi f_d T)^2 / 12.
    assert np.allclose(ici_power_fraction(fd), (math.pi * fd / 15e3) ** 2 / 6, rtol=0.01)
    fds = np.linspace(0, 5000, 50)
    assert np.all(ici_power_fraction(fds) <= (2 * math.pi * fds / 15e3) ** 2 / 12 + 1e-15)
    assert ici_power_fraction(0.0) == 0.0
    assert np.all(np.diff(ici_power_fraction(fds)) > 0)
    # A v2v spectrum with one end still is Clarke's.
    assert np.allclose(ici_power_fraction(fds, "v2v", 0.0), ici_power_fraction(fds))


def test_doppler_noise_is_ici_plus_the_estimation_error():
    fd = np.array([0.0, 765.0])
    assert np.allclose(doppler_noise_fraction(fd, coefficient=2.0),
                       ici_power_fraction(fd) + 2.0 * (fd / 15e3) ** 2)
    assert np.all(estimation_error_fraction(fd, 0.0) == 0)
    with pytest.raises(ValueError, match="doppler_hz"):
        ici_power_fraction(-1.0)
    with pytest.raises(ValueError, match="spectrum"):
        ici_power_fraction(1.0, "jakes")
