"""`hil aoi` (issue 12): the paper's Fig. "aoi" from sweep directories: the interval of the smallest
minimum safe distance, the predictive band, and sweep directories that cannot make the figure."""
from __future__ import annotations

import csv
import math

import pytest

from hil.aoi import AoiError, aoi_table, optimum, write_aoi
from hil.cli import main

COLUMNS = ["app.baseline_interval_ms", "seed", "status", "vehicles", "prr", "attempts", "losses.collision", "losses.half_duplex",
           "collided_pairs", "status.mode", "status.overall.max_gap_shortfall_m", "status.overall.status_packets_per_s"]


def sweep_dir(path, mode, shortfalls, extra=None, vehicles=16):
    """A sweep.csv of runs {interval: [shortfall per seed]} (interval None: a predictive sweep's)."""
    path.mkdir()
    with (path / "sweep.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, [*(extra or {}), *COLUMNS])
        writer.writeheader()
        for interval, values in shortfalls.items():
            for seed, value in enumerate(values, 1):
                writer.writerow({**(extra or {}), "app.baseline_interval_ms": interval if interval is not None else "",
                                 "seed": seed, "status": "ok", "vehicles": vehicles, "prr": 0.5, "attempts": 100, "losses.collision": 20,
                                 "losses.half_duplex": 5, "collided_pairs": 0, "status.mode": mode,
                                 "status.overall.max_gap_shortfall_m": value,
                                 "status.overall.status_packets_per_s": 10})
    return path


def test_the_optimum_is_the_interval_of_the_smallest_mean_and_the_band_is_the_predictive_runs(tmp_path):
    baseline = sweep_dir(tmp_path / "b", "baseline", {10: [4.0, 5.0], 20: [2.0, 3.0], 40: [3.0, 3.5], 80: [9.0, 9.0]})
    predictive = sweep_dir(tmp_path / "p", "predictive", {None: [1.0, 1.2, 0.8]})
    table, band = aoi_table(baseline, predictive)
    assert [x for x, _ in table] == [10, 20, 40, 80]
    assert optimum(table) == (20, True)
    mean, half = band["min_safe_distance_m"]
    # Student t with 2 degrees of freedom: t_0.975 = 4.303, s = 0.2
    assert mean == pytest.approx(1.0) and half == pytest.approx(4.302653 * 0.2 / math.sqrt(3), rel=1e-5)
    assert table[0][1]["collision_share"] == (pytest.approx(0.2), pytest.approx(0.0))
    png, table_csv, *_ = write_aoi(baseline, predictive, tmp_path / "aoi.png", "test")
    rows = list(csv.DictReader(table_csv.open()))
    assert png.stat().st_size > 0 and [r["scheme"] for r in rows] == ["baseline"] * 4 + ["predictive"]
    assert float(rows[1]["min_safe_distance_m_mean"]) == pytest.approx(2.5)


def test_an_optimum_at_an_end_of_the_sweep_is_not_interior(tmp_path):
    table, _ = aoi_table(sweep_dir(tmp_path / "b", "baseline", {10: [1.0], 20: [2.0], 30: [3.0]}))
    assert optimum(table) == (10, False)


@pytest.mark.parametrize("make, message", [
    (lambda p: p, "sweep.csv"),  # no sweep at all
    (lambda p: sweep_dir(p, "predictive", {10: [1.0]}), "needs 'baseline'"),
    (lambda p: sweep_dir(p, "baseline", {}), "no finished run"),
])
def test_a_directory_that_cannot_make_the_figure_is_named(tmp_path, make, message):
    path = make(tmp_path / "b")
    with pytest.raises(AoiError, match=message):
        aoi_table(path)


def test_a_sweep_csv_edited_by_hand_is_named_not_a_traceback(tmp_path):
    path = sweep_dir(tmp_path / "b", "baseline", {10: [1.0], 20: [2.0]})
    text = (path / "sweep.csv").read_text()
    (path / "sweep.csv").write_text(text.replace("\n20,", "\ntwenty,"))
    with pytest.raises(AoiError, match="'twenty' is not a number"):
        aoi_table(path)
    (path / "sweep.csv").write_text(text.replace(",seed,", ",run,"))
    with pytest.raises(AoiError, match="no column 'seed'"):
        aoi_table(path)


def test_a_predictive_sweep_of_another_density_is_refused(tmp_path):
    baseline = sweep_dir(tmp_path / "b", "baseline", {10: [1.0], 20: [2.0]})
    predictive = sweep_dir(tmp_path / "p", "predictive", {None: [1.0]}, vehicles=24)
    with pytest.raises(AoiError, match="one density"):
        aoi_table(baseline, predictive)


def test_a_second_swept_key_is_refused_by_the_command(tmp_path, capsys):
    path = tmp_path / "b"
    path.mkdir()
    for count in (2, 3):
        sub = sweep_dir(tmp_path / f"b{count}", "baseline", {10: [1.0], 20: [2.0]}, {"fleet.count": count})
        lines = (sub / "sweep.csv").read_text().splitlines(keepends=True)
        with (path / "sweep.csv").open("a") as handle:
            handle.writelines(lines if count == 2 else lines[1:])
    assert main(["aoi", str(path)]) == 2
    assert "fleet.count is swept too" in capsys.readouterr().err
