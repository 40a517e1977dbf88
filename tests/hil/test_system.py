"""The system level (hil/system.py, [radio] phy = "abstract"): the testbed's vehicle code in one process."""
from __future__ import annotations

import filecmp
import json
from pathlib import Path

import pytest

from hil.scenario import ScenarioError, load
from hil.system import SystemLevel, run_system
from node.mac import MacConfig, SpsMac
from node.traffic import PeriodicTraffic, TrafficConfig

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def dense(density: float, duration_ms: int, *more: str):
    return load(SCENARIOS / "highway_density.toml",
                [f"highway.density_veh_per_km={density}", f"run.duration_ms={duration_ms}", *more])


def test_batched_vehicles_write_the_files_their_stacks_would(tmp_path):
    # The batched loop (vehicles without an application built at their wakeups, heard all at once)
    # against every vehicle through VehicleStack every ms, as the vehicle processes run them.
    scenario = dense(30, 700)
    for batched in (True, False):
        SystemLevel(scenario, tmp_path / str(batched), batched).run()
    files = sorted(p.name for p in (tmp_path / "True").iterdir())
    assert len(files) == len(scenario.vehicles) + 1  # the vehicle logs and occupancy.csv
    assert not [f for f in files if not filecmp.cmp(tmp_path / "True" / f, tmp_path / "False" / f, shallow=False)]
    rows = (tmp_path / "True" / "vehicle-1.csv").read_text().splitlines()
    events = {r.split(",")[1] for r in rows[1:]}
    assert {"tx", "rx", "cbr", "end"} <= events


@pytest.mark.parametrize("mode", ["predictive", "baseline"])
def test_platoon_application_batched_writes_what_its_stacks_would(tmp_path, mode):
    # The application vehicles heard with the others (sensing, CBR, rows at once, their decoded blocks
    # delivered after) against each through VehicleStack.hear every ms: the same logs, statuses and
    # application summaries, over real SUMO.
    scenario = load(SCENARIOS / "hil3.toml", ['radio.phy="abstract"', "run.duration_ms=1500", f"app.mode={mode}"])
    for batched in (True, False):
        SystemLevel(scenario, tmp_path / str(batched), batched).run()
    files = sorted(p.name for p in (tmp_path / "True").iterdir() if p.is_file())
    assert {"status-2.csv", "app-2.json", "vehicle-3.csv"} <= set(files)
    assert not [f for f in files if not filecmp.cmp(tmp_path / "True" / f, tmp_path / "False" / f, shallow=False)]
    summary = json.loads((tmp_path / "True" / "app-1.json").read_text())
    assert sum(summary["destination"].values()) > 0  # the leader got its followers' frames


def test_same_seed_same_run_directory(tmp_path):
    scenario = dense(20, 400)
    for name in ("a", "b"):
        run_system(scenario, tmp_path / name)
    for path in (tmp_path / "a").glob("*.csv"):
        assert filecmp.cmp(path, tmp_path / "b" / path.name, shallow=False), path.name
    metrics = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert metrics["attempts"] > 0 and metrics["complete"]


def test_interrupted_run_keeps_what_it_did(tmp_path):
    scenario = dense(20, 1000, "run.progress_every_ms=100")

    def stop(done):
        if done == 300:
            raise KeyboardInterrupt

    code, message = SystemLevel(scenario, tmp_path).run(progress=stop)
    assert code == 130 and "300" in message
    last = (tmp_path / "vehicle-1.csv").read_text().splitlines()[-1]
    assert last.startswith("300,end")


def test_scenario_errors_name_the_key():
    with pytest.raises(ScenarioError, match="radio.phy"):
        load(SCENARIOS / "highway_density.toml", ['radio.phy="waveform"'])
    with pytest.raises(ScenarioError, match="highway.density_veh_per_km.*does not fit"):
        dense(1000, 100, "highway.length_m=1000", "highway.lanes_per_direction=1", "highway.lane_speeds_kmh=[70.0]")
    with pytest.raises(ScenarioError, match="highway.lane_speeds_kmh"):
        load(SCENARIOS / "highway_density.toml", ["highway.lane_speeds_kmh=[70.0]"])
    with pytest.raises(ScenarioError, match="vehicles"):
        load(SCENARIOS / "highway_density.toml", ["vehicles=[{id=1}]"])


def test_highway_is_filled_by_density_per_lane():
    s = dense(100, 100)
    assert len(s.vehicles) == 200
    lanes = {}
    for v in s.vehicles:
        lanes.setdefault(v.position_m[1], []).append(v)
    assert sorted(lanes) == [-10.0, -6.0, -2.0, 2.0, 6.0, 10.0]  # 3 lanes a way, 4 m wide
    assert all(len(vs) in (33, 34) for vs in lanes.values())
    for y, vs in lanes.items():
        speed = {round(v.velocity_mps[0] * 3.6, 6) for v in vs}
        assert len(speed) == 1 and (list(speed)[0] > 0) == (y > 0)
    assert all(0 <= v.position_m[0] < 2000 for v in s.vehicles)


def test_traffic_next_due_and_mac_next_event_let_a_caller_skip():
    # Calling the generator and the MAC only at next_due / next_event gives the very grants and packets
    # of calling them every ms (what the batched system level relies on).
    for seed in range(5):
        traffic = TrafficConfig(period_ms=100, payload_bytes=190, mcs=5, scheduler="mac")
        every = (PeriodicTraffic(1, traffic, 5, seed), SpsMac(MacConfig(rri_ms=100), 5, seed))
        skipping = (PeriodicTraffic(1, traffic, 5, seed), SpsMac(MacConfig(rri_ms=100), 5, seed))
        got_every, got_skip = [], []
        for k in range(3000):
            packet = every[0].due(k)
            grant = every[1].grant(k, 190 if packet else None)
            if grant:
                got_every.append(grant)
        k = 0
        while k < 3000:
            packet = skipping[0].due(k)
            grant = skipping[1].grant(k, 190 if packet else None)
            if grant:
                got_skip.append(grant)
            wake = [w for w in (skipping[0].next_due(k + 1), skipping[1].next_event(k + 1)) if w is not None]
            k = min(wake) if wake else 3000
        assert got_every == got_skip and len(got_every) > 20


def test_a_format_without_a_table_is_refused_before_the_run_naming_the_command(tmp_path, monkeypatch):
    import shutil

    from radio.abstraction import tables

    shutil.copy(tables.TABLE_DIR / "pscch.csv", tmp_path)  # the PSCCH's table, and no PSSCH one
    monkeypatch.setattr(tables, "default_tables", lambda: tables.TableSet(tmp_path))
    with pytest.raises(ScenarioError, match=r"traffic\.mcs: no PSSCH BLER table for MCS 5.*make it with: hil link pssch --mcs 5"):
        dense(20, 100)
    (tmp_path / "pscch.csv").unlink()
    with pytest.raises(ScenarioError, match=r"radio\.phy: no PSCCH BLER table.*make it with: hil link pscch"):
        dense(20, 100)


@pytest.mark.processes
def test_hil_run_of_the_paper_platoon_at_the_system_level(tmp_path):
    # The paper's 3-vehicle platoon (real SUMO in-process, MAC, parallel communications, CACC) through
    # `hil run` with phy = "abstract": the testbed's run directory, one process.
    import subprocess
    import sys

    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(SCENARIOS / "hil3.toml"), "--out", str(out),
                             "--set", 'radio.phy="abstract"', "--set", "run.duration_ms=4000"],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    for name in ("scenario.json", "system.json", "trajectory.csv", "status-2.csv", "app-1.json", "metrics.json",
                 "status.png", "prr_by_distance.csv"):
        assert (out / name).exists(), name
    metrics = json.loads((out / "metrics.json").read_text())
    followers = metrics["status"]["followers"]
    assert set(followers) == {"2", "3"}
    for f in followers.values():
        assert f["all_packets_per_s"] < 30  # prediction: far fewer than the 100/s of the 10 ms baseline
        assert f["max_gap_shortfall_m"] < 0.5  # the CACC keeps the gap on the leader's commands
    assert json.loads((out / "system.json").read_text())["subframes_completed"] == 4000


@pytest.mark.processes
def test_sigterm_stops_a_system_level_run_keeping_its_results(tmp_path):
    # A service manager's SIGTERM (and an impatient Ctrl-C after it) on `hil run` of the system level:
    # exit 143 at a subframe boundary, every log ended there, metrics and system.json written, no
    # traceback.
    import signal
    import time

    from conftest import hil_popen, wait_for_file

    out = tmp_path / "run"
    proc = hil_popen("run", SCENARIOS / "highway_density.toml", "--out", out, "--set", "run.duration_ms=600000",
                     "--set", "highway.density_veh_per_km=20")
    log = out / "vehicle-1.csv"
    wait_for_file(log, min_bytes=200)  # the loop has run some 100 ms
    proc.send_signal(signal.SIGTERM)
    # The Ctrl-C once the SIGTERM has ended the loop (its "end" rows are written): sent at once, both
    # could be pending together, and the interpreter runs SIGINT's handler first (signal number order);
    # that race is tests/hil/test_faults.py's, in-process.
    deadline = time.monotonic() + 60
    while proc.poll() is None and ",end," not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.01)
    try:
        proc.send_signal(signal.SIGINT)
    except ProcessLookupError:
        pass
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stdout + stderr
    assert "terminated" in stdout and "Traceback" not in stderr
    system = json.loads((out / "system.json").read_text())
    done = system["subframes_completed"]
    assert system["exit_code"] == 143 and 0 < done < 600000
    metrics = json.loads((out / "metrics.json").read_text())
    assert not metrics["complete"] and metrics["subframes_done"] == done and metrics["attempts"] > 0
    for path in out.glob("vehicle-*.csv"):
        assert path.read_text().splitlines()[-1].startswith(f"{done},end")
