"""The platoon application end to end over real processes: SUMO bridge, emulator, two vehicles with
the Mode 4 MAC, parallel communications or the 10 ms baseline, CACC at the leader."""
import json
from pathlib import Path

import pytest
from conftest import hil_run

pytestmark = pytest.mark.processes
SDR2 = Path(__file__).resolve().parents[2] / "scenarios" / "sdr2.toml"


def run(tmp_path, mode):
    out = tmp_path / mode
    result, metrics = hil_run(SDR2, out, "--set", "run.duration_ms=1200", "--set", f"app.mode={mode}")
    assert result.returncode == 0, result.stdout + result.stderr
    return metrics, result.stdout, out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("platoon")
    return {mode: run(tmp, mode) for mode in ("predictive", "baseline")}


def test_baseline_sends_a_status_every_10_ms_and_keeps_the_gap(runs):
    metrics, stdout, _ = runs["baseline"]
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


def test_channel_use_counts_mac_transmissions_and_messages_apart(runs):
    """all_packets_per_s is the follower's MAC transmissions (its log's tx rows), messages_per_s the
    application messages they carried; the leader's confirmation repeats each take a transmission."""
    import csv

    metrics, _, out = runs["predictive"]
    follower = metrics["status"]["followers"]["2"]
    with (out / "vehicle-2.csv").open() as handle:
        tx = sum(1 for r in csv.DictReader(handle) if r["event"] == "tx" and int(r["subframe"]) < 1200)
    assert follower["all_packets_per_s"] == pytest.approx(tx / 1.2)
    assert follower["messages_per_s"] == pytest.approx(sum(follower["sent"].values()) / 1.2)
    assert follower["all_packets_per_s"] <= follower["messages_per_s"]
    leader = json.loads((out / "app-1.json").read_text())
    assert leader["sent"]["confirmation"] >= 30  # three per accepted calibration
    assert leader["on_air"]["transmissions"] >= leader["sent"]["confirmation"]  # each repeat on its own
    assert metrics["status"]["leader_channel"]["transmissions_per_s"] == pytest.approx(
        leader["on_air"]["transmissions"] / 1.2, rel=0.02)
    # the gap shortfall is judged from the follower's first command on (1 ms samples), not before
    assert follower["gap_shortfall_from_ms"] == json.loads((out / "app-2.json").read_text())["first_command_ms"] > 0
