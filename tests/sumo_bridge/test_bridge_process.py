"""The bridge as a real process over real sockets: a closed loop with SUMO through `hil run`, the
same trajectory across runs, bad commands rejected, a silent vehicle and Ctrl-C ending the run cleanly."""
import csv
import json
import math
import os
import signal
import time

import msgpack
import numpy as np
import pytest
from conftest import hil, hil_popen, hil_run, vehicle_pid, wait_for_file, wait_until_gone

from hil.launcher import free_tcp_address
from sumo_bridge.protocol import VERSION, BridgePeer, ProtocolError

pytestmark = pytest.mark.processes
SUMO_PLATOON = """
name = "t"
[run]
duration_ms = {duration}
seed = 2
peer_timeout_s = 20.0
[world]
kind = "sumo"
trajectory_every_ms = {every}
[[platoons]]
vehicles = [1, 2, 3]
gaps_m = [10.0, 10.0]
leader_start_m = 100.0
leader_profile = "paper_highway"
[traffic]
period_ms = 100
payload_bytes = 190
mcs = 7
[[vehicles]]
id = 1
[[vehicles]]
id = 2
controller = "gap_keeping"
[[vehicles]]
id = 3
controller = "gap_keeping"
"""


def trajectory(run_dir):
    rows = list(csv.DictReader((run_dir / "trajectory.csv").open()))
    by = {}
    for r in rows:
        by.setdefault(int(r["vehicle"]), []).append((int(r["k"]), float(r["speed_mps"]), float(r["gap_m"])))
    return {v: np.array(t) for v, t in by.items()}


def test_follower_keeps_its_gap_through_the_leaders_profile(tmp_path):
    path = tmp_path / "platoon.toml"
    path.write_text(SUMO_PLATOON.format(duration=6000, every=10))
    out = tmp_path / "run"
    result, _ = hil_run(path, out)
    assert result.returncode == 0, result.stdout + result.stderr
    bridge = json.loads((out / "bridge.json").read_text())
    assert bridge["status"] == "completed" and bridge["collisions"] == [] and bridge["rejected"] == {}
    t = trajectory(out)
    k, leader_speed = t[1][:, 0], t[1][:, 1]
    np.testing.assert_allclose(leader_speed, np.interp(k / 1000, [0, 5, 15], [10, 22.2, 22.2]), atol=1e-6)
    # Constant-spacing control (node/control.py) makes the first follower's gap error e obey
    # e'' + k_speed e' + k_gap e = a_leader(t): the linear system's response, computed here by scipy,
    # is what SUMO must show, give or take the 1 ms steps and the one-step command delay.
    from scipy.signal import lsim

    seconds = k / 1000
    a_leader = np.where(seconds < 5.0, 2.44, 0.0)
    _, e, _ = lsim(([1.0], [1.0, 1.2, 0.45]), a_leader, seconds)
    gap = t[2][:, 2]
    np.testing.assert_allclose(gap, 10.0 + e, atol=0.03)
    assert gap.max() > 14.5 and gap[-1] < gap.max() - 0.5  # it rode the ramp, and closes in again
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] and metrics["prr"] == 1.0 and metrics["transmissions"] == 180


def test_same_scenario_same_trajectory_across_runs(tmp_path):
    path = tmp_path / "platoon.toml"
    path.write_text(SUMO_PLATOON.format(duration=800, every=1))
    for run in ("a", "b"):
        result, _ = hil_run(path, tmp_path / run)
        assert result.returncode == 0, result.stdout + result.stderr
    a, b = ((tmp_path / run / "trajectory.csv").read_bytes() for run in ("a", "b"))
    assert a == b and a.count(b"\n") == 1 + 3 * 800


@pytest.fixture
def bridge_process(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(SUMO_PLATOON.format(duration=1000, every=1).replace("peer_timeout_s = 20.0", "peer_timeout_s = 3.0")
                    .replace("[world]\n", "[world]\ncontrol_period_ms = 1\n")
                    .replace("vehicles = [1, 2, 3]\ngaps_m = [10.0, 10.0]", "vehicles = [1, 2]\ngaps_m = [10.0]")
                    .replace('[[vehicles]]\nid = 3\ncontroller = "gap_keeping"\n', ""))
    state, command = free_tcp_address(), free_tcp_address()
    out = tmp_path / "bridge"
    proc = hil_popen("bridge", path, "--out", out, "--bridge-state", state, "--bridge-command", command,
                     "--no-emulator")
    peers = [BridgePeer(state, command, f"node-{v}".encode()) for v in (1, 2)]
    yield proc, peers, out, command
    for p in peers:
        p.close()
    if proc.poll() is None:
        proc.kill()
    proc.communicate()


def test_bad_commands_are_rejected_and_a_silent_vehicle_ends_the_run(bridge_process):
    import zmq

    proc, (leader, follower), out, command_address = bridge_process
    for peer in (leader, follower):
        peer.handshake(60)
    assert follower.state(0, 60).gap_m[1] == pytest.approx(10.0)
    leader.command(0, 1, None)
    follower.command(0, 2, math.nan)
    with pytest.raises(ProtocolError, match="accel_mps2") as error:
        follower.state(1, 10)
    assert error.value.field == "accel_mps2"
    follower.command(0, 2, 9.0)  # beyond the paper's +4 m/s^2
    with pytest.raises(ProtocolError, match=r"outside the vehicle's limits \[-2.94, 4\]"):
        follower.state(1, 10)
    follower.command(0, 1, 1.0)  # node-2 speaking for vehicle 1
    with pytest.raises(ProtocolError, match="vehicle"):
        follower.state(1, 10)
    follower._dealer.send(msgpack.packb({"v": 99, "type": "command", "k": 0, "vehicle": 2, "accel_mps2": 0.0}))
    with pytest.raises(ProtocolError, match="version 99"):
        follower.state(1, 10)
    # A stranger, on a raw socket
    context = zmq.Context()
    stranger = context.socket(zmq.DEALER)
    stranger.setsockopt(zmq.ROUTING_ID, b"node-9")
    stranger.connect(command_address)
    stranger.send(msgpack.packb({"v": VERSION, "type": "command", "k": 0, "vehicle": 9, "accel_mps2": 0.0}))
    assert stranger.poll(10_000)
    reply = msgpack.unpackb(stranger.recv())
    assert reply["type"] == "error" and reply["field"] == "routing_id"
    stranger.close(0)
    context.term()
    follower.command(0, 2, 1.0)  # finally a good one: the step is taken
    state = follower.state(1, 10)
    assert state.speed_mps[1] == pytest.approx(10.0 + 1.0e-3)
    leader.command(1, 1, None)  # ... and then vehicle 2 falls silent
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 3 and "vehicle(s) 2" in err
    summary = json.loads((out / "bridge.json").read_text())
    assert summary["status"] == "peer_timeout" and summary["steps_completed"] == 2
    assert summary["rejected"] == {"accel_mps2": 2, "vehicle": 1, "v": 1, "routing_id": 1}


def test_ctrl_c_stops_the_bridge_with_its_results(bridge_process):
    proc, peers, out, _ = bridge_process
    for peer in peers:
        peer.handshake(60)
    peers[0].state(0, 60)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert json.loads((out / "bridge.json").read_text())["status"] == "interrupted"
    assert (out / "trajectory.csv").read_text().count("\n") == 1 + 2  # state 0 of both vehicles


UAVS = """
name = "uav"
[run]
duration_ms = 400
peer_timeout_s = 20.0
[world]
kind = "kinematics"
vehicle_length_m = 0.0
accel_limits_mps2 = [-4.0, 4.0]
trajectory_every_ms = 1
[[platoons]]
vehicles = [1, 2, 3]
leader_profile = "speed_table"
profile_table = [[0.0, 5.0, 0.0, 0.0], [0.25, 5.0, 0.0, 0.75], [1.0, 5.0, 0.0, 0.75]]
[control]
desired_gap_m = 8.0
[traffic]
period_ms = 50
payload_bytes = 100
mcs = 5
[[vehicles]]
id = 1
position_m = [20.0, 0.0, 30.0]
velocity_mps = [5.0, 0.0, 0.0]
[[vehicles]]
id = 2
position_m = [10.0, 0.0, 30.0]
velocity_mps = [5.0, 0.0, 0.0]
controller = "gap_keeping"
[[vehicles]]
id = 3
position_m = [0.0, 0.0, 30.0]
velocity_mps = [5.0, 0.0, 0.0]
controller = "gap_keeping"
"""


def test_kinematic_formation_runs_end_to_end(tmp_path):
    path = tmp_path / "uav.toml"
    path.write_text(UAVS)
    out = tmp_path / "run"
    result, _ = hil_run(path, out)
    assert result.returncode == 0, result.stdout + result.stderr
    rows = [r for r in csv.DictReader((out / "trajectory.csv").open()) if r["vehicle"] == "1"]
    z = np.array([float(r["z_m"]) for r in rows])
    k = np.array([int(r["k"]) for r in rows]) / 1000
    # the leader climbs at a vertical speed ramping 0 -> 0.75 m/s over 0.25 s (3 m/s^2), then holding
    expected = 30.0 + np.where(k < 0.25, 1.5 * k**2, 1.5 * 0.25**2 + 0.75 * (k - 0.25))
    np.testing.assert_allclose(z, expected, atol=1e-9)
    followers = [r for r in csv.DictReader((out / "trajectory.csv").open()) if r["vehicle"] == "2"]
    assert float(followers[-1]["speed_mps"]) > 5.0  # 10 m behind, 8 wanted: it closes in
    assert json.loads((out / "metrics.json").read_text())["prr"] == 1.0


def test_gui_needs_a_display(tmp_path):
    path = tmp_path / "platoon.toml"
    path.write_text(SUMO_PLATOON.format(duration=100, every=10))
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = hil("run", path, "--gui", "--out", tmp_path / "run", env=env, timeout=60)
    assert result.returncode == 2 and "display" in result.stderr


def test_paced_bridge_keeps_the_wall_clock_and_counts_late_commands(tmp_path):
    path = tmp_path / "paced.toml"
    path.write_text(SUMO_PLATOON.format(duration=500, every=1).replace('seed = 2', 'seed = 2\nmode = "paced"'))
    state, command = free_tcp_address(), free_tcp_address()
    out = tmp_path / "bridge"
    proc = hil_popen("bridge", path, "--out", out, "--bridge-state", state, "--bridge-command", command,
                     "--no-emulator")
    peers = [BridgePeer(state, command, f"node-{v}".encode()) for v in (1, 2, 3)]
    try:
        for peer in peers:
            peer.handshake(60)
        _, err = proc.communicate(timeout=60)  # nobody commands: the bridge must not wait for them
    finally:
        for peer in peers:
            peer.close()
    assert proc.returncode == 0, err
    summary = json.loads((out / "bridge.json").read_text())
    assert summary["steps_completed"] == 500 and summary["mode"] == "paced"
    assert summary["late_commands"] == 3 * 50  # every vehicle missed each of the 50 control steps
    # Step k is taken no earlier than t0 + k ms, so 500 steps span at least 499 ms of the bridge's own
    # clock, however loaded the machine (a lockstep bridge runs ~10,000 steps/s).
    assert summary["steps_per_s"] <= 500 / 0.499


def test_a_dead_vehicle_ends_a_sumo_run_with_no_process_left(tmp_path):
    path = tmp_path / "platoon.toml"
    path.write_text(SUMO_PLATOON.format(duration=100_000, every=10))
    out = tmp_path / "run"
    proc = hil_popen("run", path, "--out", out)
    wait_for_file(out / "trajectory.csv", min_bytes=5000)
    os.kill(vehicle_pid(out, 3), signal.SIGKILL)
    out_text, err = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "vehicle 3" in out_text + err
    assert json.loads((out / "bridge.json").read_text())["steps_completed"] > 0
    assert not json.loads((out / "metrics.json").read_text())["complete"]
    assert wait_until_gone("-f", str(out)) == []


@pytest.mark.processes
def test_commands_the_vehicle_cannot_take_are_errors_not_the_end_of_the_run(bridge_process):
    """Issue 10, part 3: the protocol's types but not the vehicle's kind (a profile-driven leader
    commanded 1.0, a SUMO follower commanded a 3-vector or a 1-vector) ended the run ('world_failed',
    no reply); now each is answered with an error naming the field, and the run goes on."""
    proc, (leader, follower), out, _ = bridge_process
    for peer in (leader, follower):
        peer.handshake(60)
    follower.state(0, 60)
    leader.command(0, 1, 1.0)
    with pytest.raises(ProtocolError, match="follows its leader profile") as error:
        leader.state(1, 10)
    assert error.value.field == "accel_mps2"
    leader.command(0, 1, None)
    follower.command(0, 2, (1.0, 0.0, 0.0))
    with pytest.raises(ProtocolError, match="SUMO takes one longitudinal acceleration"):
        follower.state(1, 10)
    follower._dealer.send(msgpack.packb({"v": VERSION, "type": "command", "k": 0, "vehicle": 2, "accel_mps2": [1.0]}))
    with pytest.raises(ProtocolError, match="a number, three numbers or nil"):
        follower.state(1, 10)
    follower.command(0, 2, 1.0)
    assert follower.state(1, 10).speed_mps[1] == pytest.approx(10.0 + 1.0e-3)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=30)
    summary = json.loads((out / "bridge.json").read_text())
    assert summary["status"] == "interrupted" and summary["rejected"] == {"accel_mps2": 3}


def test_an_unexpected_exception_is_reported_as_a_crash(tmp_path, monkeypatch):
    """bridge.json said completed / exit 0 when the loop died of an exception nobody expected."""
    from sumo_bridge import bridge
    from hil.scenario import load

    def broken(*_):
        raise RuntimeError("injected fault")

    monkeypatch.setattr(bridge, "make_world", broken)
    scenario = load({"world": {"kind": "kinematics"}, "platoons": [{"vehicles": [1, 2]}],
                     "vehicles": [{"id": 1, "position_m": [10.0, 0.0, 1.5]}, {"id": 2}]})
    settings = bridge.BridgeSettings(duration_ms=10, state_address=free_tcp_address(),
                                     command_address=free_tcp_address(), emulator=False)
    assert bridge.run_bridge(scenario.world_spec(), settings, tmp_path) == bridge.EXIT_CRASHED
    summary = json.loads((tmp_path / "bridge.json").read_text())
    assert summary["status"] == "crashed" and summary["exit_code"] == 1
    assert "RuntimeError" in summary["message"] and "injected fault" in summary["message"]
