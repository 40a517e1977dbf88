"""The UAV formation at the system level (hil/system.py) and its results (hil/uav.py, paper §5)."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.launcher import write_results
from hil.scenario import load
from hil.system import SystemLevel
from hil.uav import FormationResultsError, compute_formation_metrics, read_formation_status

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "uav_formation.toml"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A predictive and a baseline run of 700 ms, results written as `hil run` writes them."""
    out = {}
    for mode in ("predictive", "baseline"):
        scenario = load(SCENARIO, ["run.duration_ms=700", f"app.mode={mode}"])
        run_dir = tmp_path_factory.mktemp(mode)
        system = SystemLevel(scenario, run_dir)
        code, _ = system.run()
        assert code == 0
        (run_dir / "scenario.json").write_text(json.dumps(scenario.to_dict()))
        out[mode] = (scenario, run_dir, write_results(scenario, run_dir, code, system.completed))
    return out


def test_the_scenario_is_the_papers():
    scenario = load(SCENARIO)
    assert scenario.radio.phy == "abstract" and scenario.run.duration_ms == 20000
    assert len(scenario.vehicles) == 10 and scenario.world.accel_limits_mps2 == (-4.0, 4.0)
    assert scenario.predictive.t_model_ms == 1000 and scenario.app.mode == "predictive"
    leader = next(v for v in scenario.world_spec().vehicles if v.profile is not None)
    assert np.allclose(leader.profile.accel(0.25), (0.98, 3.43, 0.98))
    assert np.allclose(leader.profile.accel(0.75), (-0.49, -1.2936, -0.98))
    assert np.allclose(leader.profile.accel(5.0), 0.0)


def test_a_system_level_run_writes_the_formations_metrics_and_uav_png(runs):
    scenario, run_dir, metrics = runs["predictive"]
    formation = metrics["formation"]
    assert "status" not in metrics  # the platoon's gap figures do not apply
    assert (run_dir / "uav.png").stat().st_size > 10_000
    assert set(formation["followers"]) == {str(v) for v in range(2, 11)}
    assert formation["paper_prediction_error_6000_6030_m"] == {"x": 0.005, "y": 0.003, "z": 0.002}
    # the leader heard its followers on every axis and commanded them
    summary = json.loads((run_dir / "app-1.json").read_text())
    assert all(summary["destination"][axis]["calibration"] + summary["destination"][axis]["correction"] > 0
               for axis in ("x", "y", "z"))
    assert summary["sent"]["accel"] > 0
    # the baseline sends its status every 40 ms on every axis
    _, _, base = runs["baseline"]
    assert base["formation"]["status_packets_per_follower_per_s"] == pytest.approx(3 * 18 / 0.7)


def test_the_prediction_error_is_computed_from_the_logs(runs):
    # The metric over a window the 700 ms run reaches, against the mean |p - p_hat| recomputed here
    # with the csv module from the status logs.
    scenario, run_dir, _ = runs["predictive"]
    got = compute_formation_metrics(scenario, run_dir, window_ms=(500, 530))["prediction_error_6000_6030_m"]

    def rows(vehicle):
        with (run_dir / f"status-{vehicle}.csv").open(newline="") as handle:
            return list(csv.DictReader(handle))

    leader = {}
    order = {}
    for r in rows(1):
        key = (int(r["k"]), int(r["vehicle"]))
        axis = order[key] = order.get(key, -1) + 1  # x, y, z rows in order
        if r["d_hat_m"]:
            leader[key + (axis,)] = float(r["d_hat_m"])
    for i, axis in enumerate(("x", "y", "z")):
        errors = []
        for f in range(2, 11):
            for j, r in enumerate(rows(f)):
                key = (int(r["k"]), f, j % 3)
                if j % 3 == i and 500 <= key[0] <= 530 and key in leader:
                    errors.append(abs(float(r["d_m"]) - leader[key]))
        assert errors and got[axis] == pytest.approx(np.mean(errors), rel=1e-9, abs=1e-12)


def test_hil_uav_draws_both_runs_and_names_a_run_that_is_not_a_formation(runs, tmp_path, capsys):
    out = tmp_path / "uav.png"
    assert main(["uav", str(runs["predictive"][1]), str(runs["baseline"][1]), "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert main(["uav", str(runs["predictive"][1]), str(runs["predictive"][1])]) == 2
    assert "both predictive runs" in capsys.readouterr().err
    assert main(["uav", str(tmp_path)]) == 2
    assert "scenario.json" in capsys.readouterr().err


def test_a_status_log_that_is_not_a_formations_is_named(tmp_path):
    path = tmp_path / "status-2.csv"
    path.write_text("k,vehicle,d_m,v_mps,a_mps2,d_hat_m,v_hat_mps,sent\r\n"
                    + "".join(f"{k},2,1.0,0.0,0.0,,,\r\n" for k in range(6)))
    with pytest.raises(FormationResultsError, match="status-2.csv: vehicle 2's rows are not x, y, z triples"):
        read_formation_status(path)
