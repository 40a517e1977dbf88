"""`hil sweep`: a grid x seeds of highway_density at a tiny size on a real Dask LocalCluster (loopback, in
its own OS processes), resumed, with a failing point, interrupted by Ctrl-C, and refusing bad input
before anything runs."""
import csv
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from scipy import stats

from hil import sweep
from hil.cli import main
from hil.sweep import SweepError, parse_grid
from hil.sweep_plot import mean_ci95, summarise
from conftest import hil, hil_popen, wait_until_gone

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "highway_density.toml"
TINY = ["--set", "run.duration_ms=200"]
DENSITY, POWER = "highway.density_veh_per_km", "radio.tx_power_dbm"


def _rows(out: Path) -> list[dict]:
    with (out / "sweep.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def _metrics_mtimes(out: Path) -> dict:
    return {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/metrics.json")}


def _scheduler_port(stdout: str) -> int:
    return int(re.search(r"Dask: \d+ workers at tcp://127\.0\.0\.1:(\d+)", stdout).group(1))


def _refused(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


def _sweep(out: Path, *extra) -> subprocess.CompletedProcess:
    return hil("sweep", SCENARIO, *TINY, "--out", out, *extra, timeout=300, start_new_session=True)


@pytest.mark.processes
def test_grid_of_two_keys_and_two_seeds_then_a_rerun_skips_finished_points(tmp_path):
    out = tmp_path / "sweep"
    grid = ["--grid", f"{DENSITY}=5:10:5", "--grid", f"{POWER}=10,23", "--seeds", "2", "--workers", "2"]
    result = _sweep(out, *grid)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "8 points: 0 finished before, 8 to run" in result.stdout
    assert "8 ran, 0 failed" in result.stdout
    assert _refused(_scheduler_port(result.stdout))  # the LocalCluster is gone with the command

    rows = _rows(out)
    assert [(r[DENSITY], r[POWER], r["seed"]) for r in rows] == [
        (d, p, s) for d in ("5", "10") for p in ("10", "23") for s in ("1", "2")]  # integer keys stay integers
    for row in rows:
        run = out / row["run_dir"]
        scenario = json.loads((run / "scenario.json").read_text())
        metrics = json.loads((run / "metrics.json").read_text())
        assert (scenario["highway"]["density_veh_per_km"], scenario["radio"]["tx_power_dbm"], scenario["run"]["seed"]) \
            == (float(row[DENSITY]), float(row[POWER]), int(row["seed"]))
        assert scenario["run"]["duration_ms"] == 200 and len(scenario["vehicles"]) == 2 * int(row[DENSITY])
        assert row["status"] == "ok" and row["error"] == ""
        assert float(row["prr"]) == metrics["prr"] and int(row["losses.collision"]) == metrics["losses"]["collision"]
        assert float(row["packet_delay_ms.p95"]) == metrics["packet_delay_ms"]["p95"]
        assert "prr_by_distance" not in row  # a list, not a scalar
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    before = _metrics_mtimes(out)
    assert len(before) == 8
    again = _sweep(out, *grid)  # everything finished: nothing runs, no cluster starts
    assert again.returncode == 0, again.stdout + again.stderr
    assert "8 points: 8 finished before, 0 to run" in again.stdout and "Dask:" not in again.stdout
    assert _metrics_mtimes(out) == before
    assert _rows(out) == rows

    lost = out / rows[5]["run_dir"] / "metrics.json"  # one point's results lost: only it runs again
    lost.unlink()
    third = _sweep(out, *grid[:-1], "1")
    assert third.returncode == 0, third.stdout + third.stderr
    assert "8 points: 7 finished before, 1 to run" in third.stdout and "1 ran, 0 failed" in third.stdout
    after = _metrics_mtimes(out)
    assert {k: v for k, v in after.items() if k != lost.parent.name} == {k: v for k, v in before.items()
                                                                        if k != lost.parent.name}
    assert [r["prr"] for r in _rows(out)] == [r["prr"] for r in rows]  # same seed, same run


@pytest.mark.processes
def test_a_failing_point_is_reported_and_the_others_complete(tmp_path):
    out = tmp_path / "sweep"
    grid = ["--grid", f"{DENSITY}=5,10", "--seeds", "1", "--workers", "2"]
    # The run of density 10 cannot write its occupancy log (a directory is in its place): that run
    # raises in its worker.
    blocked = out / "runs" / f"{DENSITY}=10__seed=1" / "occupancy.csv"
    blocked.mkdir(parents=True)
    result = _sweep(out, *grid)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "1 ran, 1 failed" in result.stdout
    assert re.search(rf"failed: runs/{re.escape(DENSITY)}=10__seed=1: IsADirectoryError: .*occupancy\.csv", result.stdout)
    ok, failed = _rows(out)
    assert (ok[DENSITY], ok["status"], ok["error"]) == ("5", "ok", "")
    assert json.loads((out / ok["run_dir"] / "metrics.json").read_text())["complete"] is True
    assert (failed[DENSITY], failed["status"]) == ("10", "failed") and "IsADirectoryError" in failed["error"]
    assert (out / "sweep.png").exists()  # drawn from the point that ran

    blocked.rmdir()  # the cause removed: the rerun runs the failed point alone
    again = _sweep(out, *grid)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "2 points: 1 finished before, 1 to run" in again.stdout and "1 ran, 0 failed" in again.stdout
    assert [r["status"] for r in _rows(out)] == ["ok", "ok"]


@pytest.mark.processes
@pytest.mark.parametrize("how, code, said", [("ctrl-c", 130, "interrupted"), ("sigterm", 143, "terminated")])
def test_ctrl_c_or_sigterm_stops_the_cluster_and_keeps_the_finished_rows(tmp_path, how, code, said):
    out = tmp_path / "sweep"
    proc = hil_popen("sweep", SCENARIO, "--set", "run.duration_ms=1000", "--grid", f"{DENSITY}=5:40:5", "--seeds", "2",
                     "--workers", "2", "--out", out, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while not (out / "sweep.csv").exists() or len((out / "sweep.csv").read_text().splitlines()) < 2:
            assert proc.poll() is None, proc.communicate()  # the header and a finished point
            assert time.monotonic() < deadline, "no point finished in 240 s"
            time.sleep(0.2)
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: the whole process group
        else:
            proc.terminate()  # SIGTERM to `hil sweep` alone
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == code, stdout + stderr
    assert f"{said}: stopping the sweep" in stderr
    assert wait_until_gone("-s", str(proc.pid)) == []  # workers and nanny processes all ended
    assert _refused(_scheduler_port(stdout))
    rows = _rows(out)
    finished = int(re.search(r"(\d+) ran, 0 failed", stdout).group(1))
    assert 1 <= len(rows) == finished < 16
    assert all(json.loads((out / r["run_dir"] / "metrics.json").read_text())["complete"] for r in rows)


@pytest.mark.parametrize("args, named", [
    (["--grid", "highway.no_such_key=1,2"], "highway.no_such_key: unknown key"),
    (["--grid", f"{DENSITY}=10:5:1"], f"--grid {DENSITY}: expected START:STOP:STEP"),
    (["--grid", f"{DENSITY}=5:10:0"], f"--grid {DENSITY}: expected START:STOP:STEP"),
    (["--grid", f"{DENSITY}=-5,10"], f"{DENSITY}=-5"),  # a value the scenario refuses
    (["--grid", DENSITY], "expected KEY=START:STOP:STEP or KEY=v1,v2"),
    (["--grid", "run.seed=1,2"], "--grid run.seed: the seed is swept by --seeds"),
    (["--grid", f"{DENSITY}=5", "--grid", f"{DENSITY}=10"], f"--grid {DENSITY}: the key is swept twice"),
    (["--grid", "run.duration_ms=100,200"], "--grid run.duration_ms: also given by --set"),
    (["--grid", f"{DENSITY}=5", "--seeds", "0"], "--seeds 0: need at least one seed"),
    (["--grid", f"{DENSITY}=5", "--workers", "0"], "--workers 0"),
    ([], "--grid: give at least one"),
])
def test_bad_input_is_refused_naming_it_before_anything_runs(tmp_path, capsys, args, named):
    assert main(["sweep", str(SCENARIO), *TINY, "--out", str(tmp_path / "sweep"), *args]) == 2
    assert named in capsys.readouterr().err
    assert not (tmp_path / "sweep").exists()


def test_an_unreachable_scheduler_is_named(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT_S", 2.0)
    with socket.socket() as s:  # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    assert main(["sweep", str(SCENARIO), *TINY, "--out", str(tmp_path / "sweep"), "--grid", f"{DENSITY}=5",
                 "--scheduler", address]) == 2
    assert f"--scheduler {address}: cannot connect" in capsys.readouterr().err
    assert not (tmp_path / "sweep").exists()


def test_grid_values_ranges_inclusive_integers_stay_integers():
    assert parse_grid("a.b=10:30:10").values == (10, 20, 30)
    assert parse_grid("a.b=-4:2:2").values == (-4, -2, 0, 2)
    assert parse_grid("a.b=0.5:1.5:0.5").values == (0.5, 1.0, 1.5)
    assert parse_grid("a.b=1,2.5,true,eva").values == (1, 2.5, True, "eva")
    with pytest.raises(SweepError, match="a value is given twice"):
        parse_grid("a.b=1,1")


def test_mean_and_student_t_interval_over_seeds():
    values = [0.61, 0.55, 0.70, 0.64]
    mean, half = mean_ci95(values)
    low, high = stats.t.interval(0.95, len(values) - 1, loc=stats.tmean(values), scale=stats.sem(values))
    assert mean == pytest.approx((low + high) / 2) and half == pytest.approx((high - low) / 2)
    assert math.isnan(mean_ci95([0.5])[1])
    rows = [{"k": k, "j": j, "m": m, "status": s} for k, j, m, s in
            [(1, "a", 0.2, "ok"), (1, "a", 0.4, "ok"), (2, "a", 0.5, "ok"), (2, "a", 9.0, "failed"), (1, "b", "", "ok")]]
    assert summarise(rows, ["k", "j"], "m") == {("a",): [(1, pytest.approx(0.3), pytest.approx(
        stats.t.ppf(0.975, 1) * stats.sem([0.2, 0.4])), 2), (2, 0.5, pytest.approx(math.nan, nan_ok=True), 1)]}


def test_a_point_is_finished_only_by_a_complete_run_of_its_own_scenario(tmp_path):
    (point,) = sweep.plan(SCENARIO, [parse_grid(f"{DENSITY}=5")], 1, ["run.duration_ms=200"], tmp_path)
    assert sweep.finished_metrics(point) is None  # never run
    point.run_dir.mkdir(parents=True)
    (point.run_dir / "scenario.json").write_text(json.dumps(point.resolved))
    (point.run_dir / "metrics.json").write_text(json.dumps({"complete": False, "prr": 0.5}))
    assert sweep.finished_metrics(point) is None  # interrupted or failed
    (point.run_dir / "metrics.json").write_text(json.dumps({"complete": True, "prr": 0.5}))
    assert sweep.finished_metrics(point) == {"complete": True, "prr": 0.5}
    (other,) = sweep.plan(SCENARIO, [parse_grid(f"{DENSITY}=5")], 1, ["run.duration_ms=300"], tmp_path)
    assert other.run_dir == point.run_dir and sweep.finished_metrics(other) is None  # run with other settings


@pytest.mark.processes
def test_a_sweep_on_an_existing_cluster_started_with_dask_scheduler_and_dask_worker(tmp_path):
    """The multi-host recipe of the README on one host: `dask scheduler`, `dask worker`, --scheduler."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    dask = Path(sys.executable).with_name("dask")
    started = []
    try:
        started.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        started.append(subprocess.Popen([dask, "worker", address, "--nworkers", "2", "--nthreads", "1", "--host",
                                         "127.0.0.1", "--no-dashboard"], stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL, start_new_session=True))
        out = tmp_path / "sweep"
        result = _sweep(out, "--grid", f"{DENSITY}=5,10", "--seeds", "1", "--scheduler", address)
        assert result.returncode == 0, result.stdout + result.stderr
        assert f"workers at {address}" in result.stdout and "2 ran, 0 failed" in result.stdout
        assert [r[DENSITY] for r in _rows(out)] == ["5", "10"]
        assert all((out / r["run_dir"] / "metrics.json").exists() for r in _rows(out))
        assert not _refused(port)  # the sweep leaves a cluster it did not start running
    finally:
        for proc in reversed(started):
            proc.terminate()
            proc.wait(timeout=60)
    for proc in started:
        assert wait_until_gone("-s", str(proc.pid)) == []
