"""BLER tables of the IQ chain: the file format, `hil link --table`, the interpolation in SNR and in PRB
count (checked against held-out IQ curves), vectorised lookups, and the error for a missing table."""
import numpy as np
import pytest

from radio.abstraction import MissingTableError, pscch_bler, pssch_bler
from radio.abstraction.tables import (LOG_BLER_LEVELS, TABLE_DIR, BlerTable, TableSet, bler_from_levels, default_tables,
                                      read_table, write_table)
from radio.abstraction.validation import snr_at_bler
from tests.conftest import hil

HOLDOUT_DIR = TABLE_DIR.parent / "bler_holdout"
HOLDOUT_FORMATS = [(7, 0), (14, 0), (21, 1)]


def test_shipped_tables_are_awgn_curves_of_the_real_receiver():
    tables = default_tables().tables
    assert ("pscch",) in tables and len(tables) >= 10
    for key, table in tables.items():
        assert table.meta["channel"] == "awgn" and table.meta["receiver"] == "estimated", key
        assert table.meta["complete"] == "true", key
        bler = table.bler
        if bler[-1] >= 0.9:  # never decodes: BLER 1 however high the SNR (code rate above 1)
            sent = 12 * int(table.meta["n_prb"]) * 9 * {"QPSK": 2, "16QAM": 4, "64QAM": 6}[table.meta["modulation"]]
            assert np.all(bler == 1) and table.snr_db[-1] >= 25 and (int(table.meta["tbs"]) + 24) / sent > 0.93, key
            assert pssch_bler(key[1], key[3], key[2], 60.0) == 1.0
            continue
        assert bler[0] > 0.9 and bler[-1] < 0.01, key  # the whole waterfall
        # Around 10 % BLER every point is well resolved: a relative standard error of at most 20 %
        # (40 errors), or the point ran to its frame limit.
        near = (bler > 0.03) & (bler < 0.3)
        assert np.all((table.errors[near] >= 40) | (table.frames[near] >= 1400)), key


def test_lookup_reproduces_the_measured_points():
    for key, table in default_tables().tables.items():
        bler = table.bler
        monotone = np.minimum.accumulate(bler)
        # Points on the monotone curve, each below the one before (of equal BLERs the first is kept),
        # below 0.9 (above, the curve's start is clamped to BLER 1).
        strictly = np.concatenate([[True], np.diff(monotone) < 0])
        use = (table.errors >= 10) & (bler < 0.9) & (bler == monotone) & strictly
        if key == ("pscch",):
            got = pscch_bler(table.snr_db[use])
        else:
            got = pssch_bler(key[1], key[3], key[2], table.snr_db[use])
        assert np.allclose(got, bler[use], rtol=0.03), key


def test_bler_is_one_below_and_zero_far_above_and_monotone():
    x = np.linspace(-20, 40, 2000)
    for mcs, fmt in [(7, 0), (14, 0), (21, 1)]:
        b = pssch_bler(mcs, 24, fmt, x)
        assert b[0] == 1.0 and b[-1] == 0.0
        assert np.all(np.diff(b) <= 0)
    b = pscch_bler(x)
    assert b[0] == 1.0 and b[-1] == 0.0 and np.all(np.diff(b) <= 0)


def test_lookup_is_numpy_interp_to_the_bit_on_every_shipped_curve():
    # bler_at's own binary search stands for np.interp (numba's allocates per call): numpy's result,
    # bit for bit, at random SINRs, at every level and just below each. The power of ten is taken per
    # element, as bler_at takes it (libm's pow): numpy's vectorised power may use SIMD code (AVX-512 on
    # some hosts) that differs from it in the last bit.
    tables, rng = default_tables(), np.random.default_rng(5)
    curves = [tables.pscch_levels()] + [tables.pssch_levels(m, p, f) for m, f in HOLDOUT_FORMATS + [(0, 0), (5, 0)]
                                        for p in (4, 18, 48)]
    for levels in curves:
        x = np.concatenate([rng.uniform(levels[0], levels[-1], 3000), levels[1:], np.nextafter(levels[1:], -np.inf)])
        x = x[(x > levels[0]) & (x <= levels[-1])]
        expected = np.array([10.0 ** v for v in np.interp(x, levels, LOG_BLER_LEVELS).tolist()])
        assert np.array_equal(bler_from_levels(levels, x), expected)


def test_vectorised_lookup_equals_one_call_per_reception():
    rng = np.random.default_rng(3)
    keys = [(7, 24, 0), (14, 24, 0), (21, 24, 1), (7, 50, 0), (7, 15, 0)]
    pick = rng.integers(0, len(keys), 500)
    mcs, prb, fmt = (np.array([keys[i][j] for i in pick]) for j in range(3))
    snr = rng.uniform(0, 15, 500)
    together = pssch_bler(mcs, prb, fmt, snr)
    one_by_one = [pssch_bler(int(m), int(n), int(f), float(s)) for m, n, f, s in zip(mcs, prb, fmt, snr)]
    assert together.shape == (500,) and np.array_equal(together, one_by_one)
    assert isinstance(pssch_bler(7, 24, 0, 2.0), float)


def test_a_missing_table_names_its_key_and_the_command_that_makes_it():
    with pytest.raises(MissingTableError) as error:
        pssch_bler(5, 24, 1, 10.0)
    message = str(error.value)
    assert "MCS 5, transmission format 1" in message
    assert "hil link pssch --mcs 5 --transmission-format 1" in message and "--table" in message
    with pytest.raises(MissingTableError, match="factor 2 outside"):
        pssch_bler(7, 1, 0, 10.0)
    with pytest.raises(ValueError, match="n_prb must be 1..100"):
        pssch_bler(7, 200, 0, 10.0)
    with pytest.raises(MissingTableError, match="no PSCCH BLER table"):
        TableSet(HOLDOUT_DIR).pscch_levels()


def interpolation_errors_db(method: str) -> dict:
    """The 10 %-BLER SNR of each held-out 15-PRB IQ curve minus that of the interpolation from the
    shipped tables (which have no 15-PRB table)."""
    tables = default_tables()
    out = {}
    for mcs, fmt in HOLDOUT_FORMATS:
        held = read_table(HOLDOUT_DIR / f"pssch_f{fmt}_mcs{mcs:02d}_prb15.csv")
        sizes = tables.sizes(mcs, fmt)
        assert 15 not in sizes and min(sizes) < 15 < max(sizes)
        if method == "log_prb":
            levels = tables.pssch_levels(mcs, 15, fmt)
        else:  # the nearest table in log N_PRB, for comparison
            nearest = min(sizes, key=lambda n: abs(np.log(n / 15)))
            levels = tables.pssch_levels(mcs, nearest, fmt)
        grid = np.arange(held.snr_db[0], held.snr_db[-1], 0.01)
        predicted = snr_at_bler(grid, bler_from_levels(levels, grid))
        out[(mcs, fmt)] = snr_at_bler(held.snr_db, np.minimum.accumulate(held.bler)) - predicted
    return out


def test_prb_interpolation_reproduces_held_out_iq_curves_within_half_a_db():
    # AWGN validation: 15 PRB is interpolated between the 10- and 24-PRB tables (linear in log N_PRB).
    errors = interpolation_errors_db("log_prb")
    assert all(abs(e) < 0.5 for e in errors.values()), errors


def test_table_file_round_trip_and_bad_files(tmp_path):
    meta = {"experiment": "pssch", "mcs": 3, "transmission_format": 0, "n_prb": 10, "tbs": 456, "channel": "awgn",
            "receiver": "estimated", "seed": 1, "frames": 100}
    path = tmp_path / "t.csv"
    write_table(path, meta, [{"snr_db": 1.0, "frames": 100, "errors": 90}, {"snr_db": 0.5, "frames": 100, "errors": 100},
                             {"snr_db": 1.5, "frames": 100, "errors": 3}])
    table = read_table(path)
    assert table.key == ("pssch", 3, 0, 10)
    assert np.array_equal(table.snr_db, [0.5, 1.0, 1.5]) and np.allclose(table.bler, [1.0, 0.9, 0.03])
    assert bler_from_levels(table.snr_at_levels(), 1.0) == pytest.approx(0.9, rel=0.01)
    with pytest.raises(ValueError, match="lacks"):
        write_table(path, {"experiment": "pssch"}, [])
    (tmp_path / "bad.csv").write_text("snr_db,bler\n1,0.5\n")
    with pytest.raises(ValueError, match="not a BLER table"):
        read_table(tmp_path / "bad.csv")
    with pytest.raises(ValueError, match="start near BLER 1"):
        BlerTable(meta, np.array([1.0, 2.0]), np.array([100, 100]), np.array([10, 1])).snr_at_levels()


def test_hil_link_writes_a_table_the_loader_reads(tmp_path):
    table = tmp_path / "bler" / "pssch_f0_mcs02_prb04.csv"
    result = hil("link", "pssch", "--mcs", "2", "--pool-subchannels", "1", "--subchannel-size", "6",
                 "--snr-db=-6,-4,8", "--min-errors", "5", "--max-frames", "20", "--workers", "1",
                 "--out", tmp_path / "out", "--table", table)
    assert result.returncode == 0, result.stderr
    loaded = read_table(table)
    assert loaded.key == ("pssch", 2, 0, 4) and loaded.meta["complete"] == "true"
    assert loaded.meta["conditioning"] == "sci_decoded" and loaded.meta["frames"] == "20"
    assert loaded.bler[0] == 1.0 and loaded.bler[-1] == 0.0
    # Only the frames whose SCI was decoded count: at -6 dB the PSCCH fails too.
    assert np.all(loaded.frames <= 20)
    refused = hil("link", "tbcc", "--table", tmp_path / "x.csv", "--out", tmp_path / "out")
    assert refused.returncode == 2 and "--table applies to the pscch and pssch" in refused.stderr
