"""Several platoons running the application at once (issue 12): the [fleet] generator on the built
two-way highway, app.platoons = "all", per-platoon and overall status metrics, at the system level over
real SUMO."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.scenario import ScenarioError, load
from hil.results import compute_status_metrics
from hil.system import run_system

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def fleet(count=3, size=3, **more):
    return {"run": {"duration_ms": 2500, "seed": 2}, "radio": {"phy": "abstract"}, "world": {"kind": "sumo"},
            "fleet": {"count": count, "size": size, "leader_profile": "hil3_pulse", **more.pop("fleet", {})},
            "control": {"desired_gap_m": 5.0}, "app": {"mode": "predictive", "platoons": "all"},
            "predictive": {"t_model_ms": 100, "threshold": 0.15}, "mac": {"t2": 20}, **more}


def test_the_fleet_fills_the_slots_of_the_two_way_highway():
    s = load(fleet(count=6, size=8, fleet={"gap_m": 5.0, "spacing_m": 50.0}))
    assert [v.id for v in s.vehicles] == list(range(1, 49))
    slots = [(p.direction, p.lane) for p in s.platoons]
    assert slots[:4] == [("forward", 0), ("backward", 0), ("forward", 1), ("backward", 1)] and slots[4] == slots[0]
    # Two rows in each of the first two slots: the second platoon 8 x 5 m + 7 x 5 m + 50 m behind the first.
    assert s.platoons[0].leader_start_m - s.platoons[4].leader_start_m == pytest.approx(125.0)
    assert s.platoons[4].leader_start_m - 75.0 == pytest.approx(0.0)  # the last one starts at the road's start
    assert s.app_platoons() == tuple(p.vehicles for p in s.platoons)
    assert s.node_config(13).app.leader == 9 and s.node_config(13).app.platoon == tuple(range(9, 17))


@pytest.mark.parametrize("change, key", [
    ({"vehicles": [{"id": 1}]}, "fleet"),
    ({"fleet": {"count": 200, "size": 8}}, "fleet.count"),
    ({"app": {"mode": "predictive", "platoons": "all", "leader": 4}}, "app.leader"),
    ({"app": {"mode": "predictive", "platoons": "some"}}, "app.platoons"),
])
def test_bad_fleet_or_app_settings_name_the_key(change, key):
    document = fleet()
    document.update({k: {**document.get(k, {}), **v} if isinstance(v, dict) else v for k, v in change.items()})
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load(document)


def test_every_platoon_runs_its_own_leader_and_followers(tmp_path):
    outcome = run_system(load(fleet()), tmp_path)
    assert outcome.exit_code == 0
    status = json.loads((tmp_path / "metrics.json").read_text())["status"]
    assert set(status["platoons"]) == {"1", "4", "7"}
    assert [status["platoons"][leader]["followers"] for leader in ("1", "4", "7")] == [[2, 3], [5, 6], [8, 9]]
    assert sorted(map(int, status["followers"])) == [2, 3, 5, 6, 8, 9]
    for leader, platoon in status["platoons"].items():
        summary = json.loads((tmp_path / f"app-{leader}.json").read_text())
        assert summary["leader"] and set(summary["destination"]) and sum(summary["destination"].values()) > 0
        for follower in platoon["followers"]:
            app = json.loads((tmp_path / f"app-{follower}.json").read_text())
            # Commanded by its own leader (another platoon's ACCEL frames are for other followers).
            assert app["first_command_ms"] is not None and app["rejected"]["accel_not_from_leader"] == 0
    shortfalls = [p["max_gap_shortfall_m"] for p in status["platoons"].values()]
    assert status["overall"]["max_gap_shortfall_m"] == max(shortfalls)
    assert status["leader"] == 1 and (tmp_path / "status.png").exists()
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["collided_pairs"] == len({tuple(sorted(c["vehicles"])) for c in metrics["collisions"]})
    # Status logs cut mid-line (a process killed with SIGKILL): the cut rows are dropped, the rest judged.
    scenario = load(fleet())
    for vehicle in (1, 2):
        path = tmp_path / f"status-{vehicle}.csv"
        text = path.read_bytes()
        last = text.rfind(b"\r\n", 0, len(text) - 2) + 2  # where the last row starts
        path.write_bytes(text[:last + 7])
    cut = compute_status_metrics(scenario, tmp_path)
    assert cut["followers"]["2"]["error_mean"] == pytest.approx(status["followers"]["2"]["error_mean"], rel=0.01)
    three, before = cut["followers"]["3"], status["followers"]["3"]  # the leader's cut row was of follower 3
    assert three["max_gap_shortfall_m"] == before["max_gap_shortfall_m"]  # its own log is whole
    assert three["error_mean"] == pytest.approx(before["error_mean"], rel=0.01)
    path.write_bytes(text.replace(b"\r\n5,2,", b"\r\n5,2,five-metres,", 1))
    with pytest.raises(ValueError, match=r"status-2\.csv: line \d+: column 'd_m' is not a number"):
        compute_status_metrics(scenario, tmp_path)


def test_background_vehicles_carry_the_generators_traffic_beside_the_platoons(tmp_path):
    document = fleet(count=2, size=3, fleet={"background": 3, "spacing_m": 40.0},
                     traffic={"scheduler": "mac", "period_ms": 100, "payload_bytes": 190})
    s = load(document)
    assert [v.id for v in s.vehicles] == list(range(1, 10))
    assert s.app_platoons() == ((1, 2, 3), (4, 5, 6))  # a vehicle alone is no platoon of the application
    lone = s.platoons[2:]
    assert [p.vehicles for p in lone] == [(7,), (8,), (9,)]
    assert [(p.direction, p.lane) for p in lone] == [("forward", 0), ("backward", 0), ("forward", 1)]
    # Ahead of the first leader of its slot, one vehicle length + spacing_m, on the leaders' profile.
    assert lone[0].leader_start_m == pytest.approx(s.platoons[0].leader_start_m + 5.0 + 40.0)
    assert {p.leader_profile for p in lone} == {"hil3_pulse"}
    assert s.node_config(7).app is None and s.node_config(7).traffic.scheduler == "mac"
    outcome = run_system(s, tmp_path)
    assert outcome.exit_code == 0 and set(outcome.metrics["status"]["platoons"]) == {"1", "4"}
    for v in (7, 8, 9):  # 2.5 s of 190 B every 100 ms, each granted by its MAC
        assert 20 <= (tmp_path / f"vehicle-{v}.csv").read_text().count(",tx,") <= 26
        assert not (tmp_path / f"status-{v}.csv").exists()
    # negative; more rows ahead of the first leaders than the 1500 m road holds; no platoons to be beside
    for change in ({"background": -1}, {"background": 300}, {"count": 0, "background": 2}):
        with pytest.raises(ScenarioError, match="fleet.background"):
            load(fleet(fleet=change))


def test_a_run_without_figures_writes_every_table(tmp_path):
    # run.plots = false (a sweep's runs): metrics.json and the CSV tables, no *.png.
    outcome = run_system(load(fleet(count=1, size=2), ["run.duration_ms=300", "run.plots=false"]), tmp_path)
    assert outcome.exit_code == 0 and "status" in outcome.metrics
    assert (tmp_path / "prr_by_distance.csv").exists() and not list(tmp_path.glob("*.png"))


def test_the_papers_multi_platoon_scenario_loads_with_its_stated_settings():
    s = load(SCENARIOS / "multi_platoon.toml", ["fleet.count=8"])
    assert len(s.vehicles) == 64 and len(s.app_platoons()) == 8
    assert {p.leader_profile for p in s.platoons} == {"paper_highway"}
    assert s.world.length_m == 1500 and s.world.lanes_per_direction == 2 and s.world.accel_limits_mps2 == (-2.94, 4.0)
    assert s.predictive.t_model_ms == s.predictive.t_correction_ms == 500 and s.app.control_every_ms == 10
    assert s.mac.rri_ms == 10 and s.mac.allow_nonstandard_rri and not s.mac.sensing and s.radio.phy == "abstract"


def test_a_runs_resolved_scenario_loads_again(tmp_path):
    # scenario.json holds the [fleet] (or [highway]) and the tables it made: it loads back to the same
    # scenario; tables that differ from the generator's are still refused.
    for scenario in (load(fleet()), load(SCENARIOS / "highway_density.toml", ["highway.density_veh_per_km=20"])):
        resolved = json.loads(json.dumps(scenario.to_dict()))
        assert load(resolved) == scenario
    resolved = json.loads(json.dumps(load(fleet()).to_dict()))
    resolved["vehicles"][0]["id"] = 99
    with pytest.raises(ScenarioError, match="fleet"):
        load(resolved)
