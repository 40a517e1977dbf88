"""Path loss models against their published formulas, written out here with their sources.

Sources:
- Friis: PL = 20 log10(4 pi d f / c).
- WINNER II D1.1.2 Table 4-4, scenario B1 (urban micro-cell), in its original form with f in GHz
  normalised to 5 GHz: LOS PL = 22.7 log10 d + 41.0 + 20 log10(f/5) up to d'_BP, then
  40 log10 d + 9.45 - 17.3 log10 h'_BS - 17.3 log10 h'_MS + 2.7 log10(f/5); NLOS
  PL(d1, d2) = PL_LOS(d1) + 20 - 12.5 n_j + 10 n_j log10 d2 + 3 log10(f/5), n_j = max(2.8 - 0.0024 d1, 1.84);
  d'_BP = 4 h'_BS h'_MS f / c, h' = h - 1.0 m. (The module implements the WINNER+ rewrite with
  27.0 / 7.56 / 17.9 and log10(f_GHz); comparing against the /5 form checks that rewrite too.)
- TR 36.885 Table A.1.4-1: WINNER+ B1 for V2V, antenna height 1.5 m, path loss at 3 m below 3 m,
  shadowing 3 dB LOS / 4 dB NLOS; freeway LOS in all cases.
- TR 37.885 Table 6.2.1-1: highway LOS 32.4 + 20 log10 d + 20 log10 f; urban LOS 38.77 + 16.7 log10 d +
  18.2 log10 f; NLOS 36.85 + 30 log10 d + 18.9 log10 f (f in GHz).
- Published values: the WiLabV2Xsim channel documentation tabulates at 5.9 GHz, 1.5 m antennas:
  "3GPP highway" (TR 37.885) 67.8 / 87.8 / 97.4 / 101.8 dB and WINNER+ B1 65.1 / 100.1 / 119.1 / 128.0 dB
  at 10 / 100 / 300 / 500 m, with the B1 breakpoint at 19.7 m.
"""
import math

import numpy as np
import pytest

from radio.channel.pathloss import (
    PATH_LOSS_MODELS,
    free_space_db,
    get_path_loss_model,
    tr37885_highway_los_db,
    tr37885_nlos_db,
    tr37885_urban_los_db,
    winner_b1_breakpoint_m,
    winner_b1_los_db,
    winner_b1_nlos_db,
)

C = 299_792_458.0
FC = 5.9e9


def friis_db(d, f):
    return 20 * math.log10(4 * math.pi * d * f / C)


def winner2_b1_los_db(d, f_hz, h1=1.5, h2=1.5):
    # WINNER II D1.1.2 Table 4-4, original /5 GHz form.
    f = f_hz / 1e9
    h1e, h2e = h1 - 1.0, h2 - 1.0
    d_bp = 4 * h1e * h2e * f_hz / C
    d = max(d, 3.0)  # TR 36.885 Table A.1.4-1 note
    if d <= d_bp:
        return 22.7 * math.log10(d) + 41.0 + 20 * math.log10(f / 5)
    return 40 * math.log10(d) + 9.45 - 17.3 * math.log10(h1e) - 17.3 * math.log10(h2e) + 2.7 * math.log10(f / 5)


def winner2_b1_nlos_db(d1, d2, f_hz):
    f = f_hz / 1e9

    def pl(dk, dl):
        nj = max(2.8 - 0.0024 * dk, 1.84)
        return winner2_b1_los_db(dk, f_hz) + 20 - 12.5 * nj + 10 * nj * math.log10(dl) + 3 * math.log10(f / 5)

    return min(pl(d1, d2), pl(d2, d1))


@pytest.mark.parametrize("d, expected", [(100.0, 87.86), (10.0, 67.86), (1000.0, 107.86)])
def test_free_space_is_friis(d, expected):
    assert free_space_db(d, FC) == pytest.approx(friis_db(d, FC), abs=1e-9)
    assert free_space_db(d, FC) == pytest.approx(expected, abs=0.01)
    # Doubling the distance or the frequency adds 6.02 dB.
    assert free_space_db(2 * d, FC) - free_space_db(d, FC) == pytest.approx(20 * math.log10(2), abs=1e-9)
    assert free_space_db(d, 2 * FC) - free_space_db(d, FC) == pytest.approx(20 * math.log10(2), abs=1e-9)


def test_breakpoint_uses_effective_heights():
    # h = 1.5 m -> h' = 0.5 m; d'_BP = 4 * 0.5 * 0.5 * 5.9e9 / c = 19.68 m (not 4 * 1.5 * 1.5 * f / c = 177 m).
    assert winner_b1_breakpoint_m(FC) == pytest.approx(4 * 0.5 * 0.5 * FC / C, rel=1e-12)
    assert winner_b1_breakpoint_m(FC) == pytest.approx(19.68, abs=0.01)
    assert winner_b1_breakpoint_m(FC, 2.0, 3.0) == pytest.approx(4 * 1.0 * 2.0 * FC / C, rel=1e-12)
    with pytest.raises(ValueError, match="environment height"):
        winner_b1_breakpoint_m(FC, 1.0, 1.5)


@pytest.mark.parametrize("f_hz", [2e9, 5.2e9, 5.9e9])
@pytest.mark.parametrize("h1, h2", [(1.5, 1.5), (1.5, 3.0), (2.5, 2.0)])
def test_winner_b1_los_matches_winner2_form(f_hz, h1, h2):
    d = np.array([0.5, 2.0, 3.0, 5.0, 10.0, 19.0, 25.0, 50.0, 100.0, 320.0, 1000.0, 4900.0])
    got = winner_b1_los_db(d, f_hz, h1, h2)
    want = np.array([winner2_b1_los_db(v, f_hz, h1, h2) for v in d])
    # The WINNER+ constants are the /5 GHz ones rounded: 41.0 - 20 log10 5 = 27.021 -> 27.0,
    # 9.45 - 2.7 log10 5 = 7.563 -> 7.56, so the two forms differ by up to 0.021 dB.
    np.testing.assert_allclose(got, want, atol=0.025)


def test_winner_b1_los_published_values():
    # WiLabV2Xsim documentation, WINNER+ B1 at 5.9 GHz, 1.5 m antennas.
    got = winner_b1_los_db(np.array([10.0, 100.0, 300.0, 500.0]), FC)
    np.testing.assert_allclose(got, [65.1, 100.1, 119.1, 128.0], atol=0.05)
    # TR 36.885: below 3 m the 3 m value.
    assert winner_b1_los_db(0.0, FC) == winner_b1_los_db(3.0, FC) == winner_b1_los_db(1.2, FC)


@pytest.mark.parametrize("f_hz", [2e9, 5.9e9])
@pytest.mark.parametrize("h1, h2", [(1.5, 1.5), (1.5, 3.0), (4.0, 2.0)])
def test_winner_b1_los_continuity_at_breakpoint(f_hz, h1, h2):
    # At d = d'_BP the two slopes differ by 17.3 log10(4e9 / c) - 19.44 = +0.027 dB for every height and
    # frequency: the design is continuous up to the rounding of the published constants.
    d_bp = winner_b1_breakpoint_m(f_hz, h1, h2)
    jump = winner_b1_los_db(d_bp * (1 + 1e-12), f_hz, h1, h2) - winner_b1_los_db(d_bp, f_hz, h1, h2)
    assert jump == pytest.approx(17.3 * math.log10(4e9 / C) - 19.44, abs=1e-6)
    assert abs(jump) < 0.03
    # Slope: 22.7 dB/decade before, 40 dB/decade after.
    d_lo = max(3.0, d_bp / 10)
    assert winner_b1_los_db(d_bp, f_hz, h1, h2) - winner_b1_los_db(d_lo, f_hz, h1, h2) == pytest.approx(
        22.7 * math.log10(d_bp / d_lo))
    assert winner_b1_los_db(d_bp * 100, f_hz, h1, h2) - winner_b1_los_db(d_bp * 10, f_hz, h1, h2) == pytest.approx(40.0)


def test_winner_b1_nlos_matches_winner2_form():
    for d1, d2 in [(10.0, 10.0), (50.0, 120.0), (120.0, 50.0), (300.0, 15.0), (433.0, 250.0), (1000.0, 900.0)]:
        # Rounding of 27.021 -> 27.0 and 20 - 3 log10 5 = 17.903 -> 17.9: up to 0.024 dB.
        assert winner_b1_nlos_db(d1, d2, FC) == pytest.approx(winner2_b1_nlos_db(d1, d2, FC), abs=0.025)
    # Symmetric in the two legs (the min over both directions), vectorised, and lossier than LOS over
    # the same distance d1 + d2 around the corner.
    d1 = np.array([30.0, 80.0, 200.0])
    d2 = np.array([60.0, 20.0, 150.0])
    np.testing.assert_array_equal(winner_b1_nlos_db(d1, d2, FC), winner_b1_nlos_db(d2, d1, FC))
    assert np.all(winner_b1_nlos_db(d1, d2, FC) > winner_b1_los_db(d1 + d2, FC))


def test_tr37885_formulas():
    d = np.array([3.0, 10.0, 100.0, 300.0, 500.0])
    f = FC / 1e9
    np.testing.assert_allclose(tr37885_highway_los_db(d, FC), 32.4 + 20 * np.log10(d) + 20 * np.log10(f), atol=1e-12)
    np.testing.assert_allclose(tr37885_urban_los_db(d, FC), 38.77 + 16.7 * np.log10(d) + 18.2 * np.log10(f), atol=1e-12)
    np.testing.assert_allclose(tr37885_nlos_db(d, FC), 36.85 + 30 * np.log10(d) + 18.9 * np.log10(f), atol=1e-12)
    # WiLabV2Xsim documentation, "3GPP highway" at 5.9 GHz.
    np.testing.assert_allclose(tr37885_highway_los_db(d[1:], FC), [67.8, 87.8, 97.4, 101.8], atol=0.05)
    # It is free space with 32.4 in place of 20 log10(4 pi 1e9 / c) = 32.44.
    assert tr37885_highway_los_db(100.0, FC) == pytest.approx(free_space_db(100.0, FC), abs=0.05)
    assert tr37885_highway_los_db(1.0, FC) == tr37885_highway_los_db(3.0, FC)


@pytest.mark.parametrize("name", [n for n, m in PATH_LOSS_MODELS.items() if not m.needs_geometry])
def test_models_monotonic_in_distance(name):
    model = get_path_loss_model(name)
    d = np.geomspace(0.5, 5000.0, 4000)
    pl = model.loss_db(d, FC)
    assert pl.shape == d.shape
    assert np.all(np.diff(pl) >= 0)
    assert np.all(np.isfinite(pl))
    assert pl[-1] > pl[0] + 40


def test_manhattan_nlos_monotonic_along_each_leg():
    model = get_path_loss_model("winner_b1_nlos")
    legs = np.geomspace(10.0, 2000.0, 500)
    for other in (15.0, 100.0, 400.0):
        ends = np.stack([legs, np.full_like(legs, other), np.zeros_like(legs)], -1)
        along = model.loss_between_db(np.zeros(3), ends, FC)
        assert np.all(np.diff(along) >= 0)


def test_registry_parameters_and_selection():
    hw = get_path_loss_model("tr36885_highway")
    assert (hw.los, hw.shadowing_std_db, hw.decorrelation_m) == (True, 3.0, 25.0)
    # TR 36.885 freeway is WINNER+ B1 LOS at 1.5 m antennas.
    assert hw.loss_db(320.0, FC) == pytest.approx(winner2_b1_los_db(320.0, FC), abs=0.025)
    los = get_path_loss_model("winner_b1_los")
    nlos = get_path_loss_model("winner_b1_nlos")
    assert (los.shadowing_std_db, los.decorrelation_m) == (3.0, 10.0)
    assert (nlos.los, nlos.shadowing_std_db, nlos.decorrelation_m) == (False, 4.0, 10.0)
    assert get_path_loss_model("free_space").shadowing_std_db == 0.0
    assert get_path_loss_model(los) is los
    with pytest.raises(ValueError, match="free_space.*tr36885_highway|tr36885_highway.*free_space"):
        get_path_loss_model("cost231")
    with pytest.raises(ValueError, match="geometry"):
        nlos.loss_db(100.0, FC)


def test_loss_between_positions():
    los = get_path_loss_model("winner_b1_los")
    a = np.array([[0.0, 0.0, 0.0], [10.0, 5.0, 0.0]])
    b = np.array([[30.0, 40.0, 0.0], [10.0, 5.0, 120.0]])
    np.testing.assert_allclose(los.loss_between_db(a, b, FC), los.loss_db(np.array([50.0, 120.0]), FC))
    nlos = get_path_loss_model("winner_b1_nlos")
    # Legs are |dx| and |dy| of an axis-aligned grid.
    got = nlos.loss_between_db([100.0, 0.0, 0.0], [0.0, 250.0, 0.0], FC)
    assert got == pytest.approx(winner2_b1_nlos_db(100.0, 250.0, FC), abs=0.025)
    # Reciprocal.
    assert nlos.loss_between_db([0.0, 250.0, 0.0], [100.0, 0.0, 0.0], FC) == got


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="d_m"):
        free_space_db(-1.0, FC)
    with pytest.raises(ValueError, match="d_m"):
        winner_b1_los_db(np.array([1.0, np.nan]), FC)
    with pytest.raises(ValueError, match="fc_hz"):
        winner_b1_los_db(10.0, 0.0)
    with pytest.raises(ValueError, match="fc_hz"):
        tr37885_nlos_db(10.0, "x")
    with pytest.raises(ValueError, match="pos_a"):
        get_path_loss_model("winner_b1_los").loss_between_db(np.zeros(4), np.zeros(3), FC)


def test_the_scenes_loss_of_checked_distances_is_the_models_loss_to_the_bit():
    d = np.concatenate([[0.0, 1.0, 2.999, 3.0], np.geomspace(3.0, 6000.0, 500)]).reshape(4, -1)
    for name, model in PATH_LOSS_MODELS.items():
        if not model.needs_geometry:
            for fc in (FC, 2.0e9):
                assert np.array_equal(model.loss_of_checked_distances(fc)(d), model.loss_db(d, fc)), name
