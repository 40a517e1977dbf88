"""`hil thres` (issue 13): the paper's Fig. "thres" from a SMART sweep over the initial auxiliary cost,
adaptive and fixed, per platoon count, with the status-unaware optimum as the reference."""
from __future__ import annotations

import csv

import pytest

from hil.aoi import AoiError
from hil.cli import main
from hil.thres import thres_table, write_thres

COLUMNS = ["seed", "status", "vehicles", "prr", "attempts", "losses.collision", "losses.half_duplex",
           "collided_pairs", "status.mode", "status.overall.max_gap_shortfall_m", "status.overall.status_packets_per_s"]


def sweep(path, mode, rows, keys):
    """A sweep.csv: rows of ({swept key: value}, minimum safe distance), one seed each in order."""
    path.mkdir()
    with (path / "sweep.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, [*keys, *COLUMNS])
        writer.writeheader()
        for seed, (values, shortfall) in enumerate(rows, 1):
            writer.writerow({**values, "seed": seed, "status": "ok", "vehicles": 16, "prr": 0.5, "attempts": 100,
                             "losses.collision": 20, "losses.half_duplex": 5, "collided_pairs": 0, "status.mode": mode,
                             "status.overall.max_gap_shortfall_m": shortfall,
                             "status.overall.status_packets_per_s": 2.0})
    return path


def test_the_figure_groups_by_platoons_and_adaptation_and_averages_over_seeds(tmp_path):
    keys = ["smart.initial_m", "smart.adaptive", "fleet.count"]
    rows = []
    for count in (1, 2):
        for adaptive in ("true", "false"):
            for m in (2.0, 10.0):
                for seed_value in (1.0, 2.0):
                    rows.append(({"smart.initial_m": m, "smart.adaptive": adaptive, "fleet.count": count},
                                 seed_value * count + (0 if adaptive == "true" else m)))
    smart = sweep(tmp_path / "s", "smart", rows, keys)
    reference = sweep(tmp_path / "r", "baseline", [({"fleet.count": 1}, 3.0), ({"fleet.count": 2}, 5.0),
                                                   ({"fleet.count": 2}, 7.0)], ["fleet.count"])
    table, ref = thres_table(smart, reference)
    assert sorted(table) == [(1, False), (1, True), (2, False), (2, True)]
    assert [(m, s["min_safe_distance_m"][0]) for m, s in table[(2, False)]] == [(2.0, 5.0), (10.0, 13.0)]
    assert table[(1, True)][0][1]["min_safe_distance_m_n"] == 2
    assert ref[2]["min_safe_distance_m"][0] == pytest.approx(6.0)
    png, table_csv, *_ = write_thres(smart, reference, tmp_path / "thres.png")
    written = list(csv.DictReader(table_csv.open()))
    assert png.stat().st_size > 0 and len(written) == 8 + 2
    assert {r["scheme"] for r in written} == {"adaptive", "fixed", "status-unaware"}
    assert main(["thres", str(smart), "--reference", str(reference), "--out", str(tmp_path / "t2.png")]) == 0


@pytest.mark.parametrize("make, message", [
    (lambda p: sweep(p, "predictive", [({"smart.initial_m": 2, "smart.adaptive": "true"}, 1.0)],
                     ["smart.initial_m", "smart.adaptive"]), "needs 'smart'"),
    (lambda p: sweep(p, "smart", [({"smart.adaptive": "true"}, 1.0)], ["smart.adaptive"]), "smart.initial_m"),
    (lambda p: sweep(p, "smart", [({"smart.initial_m": "x", "smart.adaptive": "true"}, 1.0)],
                     ["smart.initial_m", "smart.adaptive"]), "is not a number"),
])
def test_a_sweep_that_cannot_make_the_figure_is_named(tmp_path, make, message):
    path = make(tmp_path / "s")
    with pytest.raises(AoiError, match=message):
        thres_table(path)
    assert main(["thres", str(path)]) == 2
