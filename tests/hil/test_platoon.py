"""The platoon application end to end over real processes: SUMO bridge, emulator, two vehicles with
the Mode 4 MAC, parallel communications or the 10 ms baseline, CACC at the leader."""
from pathlib import Path

import pytest
from conftest import hil_run

pytestmark = pytest.mark.processes
SDR2 = Path(__file__).resolve().parents[2] / "scenarios" / "sdr2.toml"


def run(tmp_path, mode):
    out = tmp_path / mode
    result, metrics = hil_run(SDR2, out, "--set", "run.duration_ms=1200", "--set", f"app.mode={mode}")
    assert result.returncode == 0, result.stdout + result.stderr
    return metrics, result.stdout


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("platoon")
    return {mode: run(tmp, mode) for mode in ("predictive", "baseline")}


def test_baseline_sends_a_status_every_10_ms_and_keeps_the_gap(runs):
    metrics, stdout = runs["baseline"]
    follower = metrics["status"]["followers"]["2"]
    assert follower["status_packets_per_s"] == pytest.approx(100.0, abs=1.0)
    assert follower["error_p95"] < 0.15 and follower["max_gap_shortfall_m"] < 0.3
    assert "baseline: follower" in stdout


def test_prediction_sends_fewer_status_packets_over_the_air(runs):
    predictive = runs["predictive"][0]["status"]["followers"]["2"]
    baseline = runs["baseline"][0]["status"]["followers"]["2"]
    # issue 5: at least 5 times fewer OTA status packets than the 10 ms baseline (all kinds counted)
    assert predictive["all_packets_per_s"] * 5 <= baseline["status_packets_per_s"]
    assert predictive["error_p95"] < 0.1  # the scenario's threshold, outside short transients
    assert predictive["sent"]["calibration"] >= 10  # a model every 100 ms
    assert predictive["max_gap_shortfall_m"] < 0.3  # the leader's CACC keeps the follower at 10 m


def test_timestamps_keep_both_ends_aligned_under_processing_latency(tmp_path):
    """The follower's packets leave 5 ms after they are made (the paper's timing misalignment): with
    timestamps the leader re-anchors at the packet's time and agrees with the follower most of the
    time; without, it anchors at arrival and the two estimates part."""
    aligned = {}
    for timestamps in ("true", "false"):
        out = tmp_path / timestamps
        result, metrics = hil_run(SDR2, out, "--set", "run.duration_ms=1500", "--set",
                                  "vehicles[1].processing_latency_ms=5", "--set", f"predictive.timestamps={timestamps}")
        assert result.returncode == 0, result.stdout + result.stderr
        aligned[timestamps] = metrics["status"]["followers"]["2"]["aligned_fraction"]
    assert aligned["true"] > 0.7 and aligned["false"] < 0.3
