"""Vehicles entering and leaving the road, at the system level (radio.phy = "abstract") on real SUMO
(scenarios/enter_leave.toml: one vehicle departs late, one reaches the end of its road) and on a trace,
and at the IQ level (the testbed's processes) on the same SUMO scenario: off the road a vehicle has no
tx or rx rows, its packets reach nobody, its MAC senses nothing, its log says `enter`/`leave` where the
world says so, and the results judge it only while it is on the road. Both levels run the same vehicle
code, so with the MAC's sensing off (the same random selections) they send the very same packets."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from conftest import hil_run

from hil.launcher import write_results
from hil.scenario import load
from hil.system import SystemLevel

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "enter_leave.toml"


def rows(run_dir: Path, vehicle: int) -> list[dict]:
    with (run_dir / f"vehicle-{vehicle}.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def stays_from_trajectory(run_dir: Path, ids) -> dict:
    """{vehicle: (first, last + 1)} from trajectory.csv written every ms: the world's own record."""
    with (run_dir / "trajectory.csv").open(newline="") as handle:
        ks = {v: [] for v in ids}
        for row in csv.DictReader(handle):
            ks[int(row["vehicle"])].append(int(row["k"]))
    for v, k in ks.items():  # one unbroken stay
        assert k == list(range(k[0], k[-1] + 1)), v
    return {v: (k[0], k[-1] + 1) for v, k in ks.items()}


def run_system(scenario, run_dir: Path, batched: bool = True):
    system = SystemLevel(scenario, run_dir, batched)
    code, message = system.run()
    assert code == 0, message
    return system, write_results(scenario, run_dir, code, system.completed)


def check_presence(run_dir: Path, metrics: dict, ids, stays: dict, duration: int) -> None:
    """What absence means in the logs and the results, against the stays the world reported."""
    transmissions = []
    for v in ids:
        since, until = stays[v]
        events = [(int(r["subframe"]), r["event"]) for r in rows(run_dir, v)]
        presence = [(k, e) for k, e in events if e in ("enter", "leave")]
        expected = ([(0, "leave")] if since > 0 else []) + ([(since, "enter")] if 0 < since < duration else []) \
            + ([(until, "leave")] if until < duration else [])
        assert presence == expected, v
        for k, event in events:
            if event in ("tx", "rx", "pssch_crc_fail", "cbr"):
                assert since <= k < until, (v, k, event)  # nothing while off the road
        transmissions += [(v, k) for k, e in events if e == "tx"]
        heard_from = {int(r["peer"]) for r in rows(run_dir, v) if r["event"] == "rx"}
        assert heard_from, v
    # Nobody hears a packet of a vehicle off the road: every rx names a transmission of its sender...
    sent = {(v, int(r["seq"])): int(r["subframe"]) for v in ids for r in rows(run_dir, v) if r["event"] == "tx"}
    for v in ids:
        for r in rows(run_dir, v):
            if r["event"] == "rx":
                k = sent[(int(r["peer"]), int(r["seq"]))]
                assert int(r["subframe"]) == k and stays[int(r["peer"])][0] <= k < stays[int(r["peer"])][1]
    # ... and the results judge each transmission only at the vehicles on the road in its subframe.
    attempts = sum(1 for s, k in transmissions for r in ids if r != s and stays[r][0] <= k < stays[r][1])
    everyone = len(transmissions) * (len(ids) - 1)
    assert metrics["transmissions"] == len(transmissions)
    assert metrics["attempts"] == attempts < everyone
    assert sum(b["attempts"] for b in metrics["prr_by_distance"]) == attempts


@pytest.fixture(scope="module")
def sumo_run(tmp_path_factory):
    scenario = load(SCENARIO, ['radio.phy="abstract"', "world.trajectory_every_ms=1"])
    run_dir = tmp_path_factory.mktemp("enter_leave")
    system, metrics = run_system(scenario, run_dir)
    return scenario, run_dir, system, metrics


def test_on_sumo_a_late_departure_and_an_arrival(sumo_run):
    scenario, run_dir, system, metrics = sumo_run
    ids = [v.id for v in scenario.vehicles]
    stays = stays_from_trajectory(run_dir, ids)
    duration = scenario.run.duration_ms
    assert stays[3] == (120, duration)  # its depart_ms
    assert stays[2] == stays[4] == (0, duration)
    assert 0 < stays[1][1] < duration and stays[1][0] == 0  # SUMO removed it at the road's end
    check_presence(run_dir, metrics, ids, stays, duration)
    assert metrics["prr"] > 0.9


def test_an_entering_mac_has_sensed_nothing_of_its_absence(sumo_run):
    scenario, run_dir, system, metrics = sumo_run
    stays = stays_from_trajectory(run_dir, [v.id for v in scenario.vehicles])
    sent = {v.id: {int(r["subframe"]) for r in rows(run_dir, v.id) if r["event"] == "tx"} for v in scenario.vehicles}
    for i, v in enumerate(scenario.vehicles):
        since, until = stays[v.id]
        mac = system.stacks[i].mac
        monitored = [k for k in range(system.completed) if mac.monitored(k)]
        # every subframe it was on the road and did not send in, and none other (the window is 1000 ms)
        assert monitored == [k for k in range(since, min(until, system.completed)) if k not in sent[v.id]], v.id


def test_batched_and_one_by_one_write_the_same_files(sumo_run, tmp_path):
    scenario, run_dir, _, _ = sumo_run
    run_system(scenario, tmp_path, batched=False)
    for v in scenario.vehicles:
        name = f"vehicle-{v.id}.csv"
        assert (tmp_path / name).read_bytes() == (run_dir / name).read_bytes(), name


def test_on_a_trace_vehicles_enter_and_leave_at_their_first_and_last_row(tmp_path):
    rng = np.random.default_rng(4)
    lines = ["t_ms,vehicle,x_m,y_m,z_m"]
    for v, (first, last, x) in {1: (0, 299, 0.0), 2: (37, 299, 50.0), 3: (0, 211, 120.0), 4: (0, 299, 80.0)}.items():
        for t in range(first, last + 1, 20):
            lines.append(f"{t},{v},{x + 0.02 * t + rng.normal(0, 0.1):.3f},{2.0 * (v % 2)},1.5")
        if (last - first) % 20:
            lines.append(f"{last},{v},{x + 0.02 * last:.3f},{2.0 * (v % 2)},1.5")
    (tmp_path / "trace.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "s.toml").write_text(SCENARIO.read_text().split("[[platoons]]")[0].replace(
        'kind = "sumo"', 'kind = "trace"\ntrace_file = "trace.csv"') + "".join(f"[[vehicles]]\nid = {v}\n" for v in range(1, 5)))
    scenario = load(tmp_path / "s.toml", ['radio.phy="abstract"', "run.duration_ms=300", "world.trajectory_every_ms=1"])
    _, metrics = run_system(scenario, tmp_path / "run")
    stays = stays_from_trajectory(tmp_path / "run", [1, 2, 3, 4])
    assert stays == {1: (0, 300), 2: (37, 300), 3: (0, 212), 4: (0, 300)}
    check_presence(tmp_path / "run", metrics, [1, 2, 3, 4], stays, 300)


@pytest.mark.processes
def test_the_iq_testbed_enters_and_leaves_as_the_system_level_does(tmp_path):
    sets = ["mac.sensing=false", "world.trajectory_every_ms=1"]
    runs = {}
    for level in ("iq", "abstract"):
        result, metrics = hil_run(SCENARIO, tmp_path / level, *(a for s in (f'radio.phy="{level}"', *sets)
                                                                 for a in ("--set", s)))
        assert result.returncode == 0, result.stdout + result.stderr
        runs[level] = metrics
    scenario = load(SCENARIO)
    ids = [v.id for v in scenario.vehicles]
    stays = stays_from_trajectory(tmp_path / "iq", ids)
    assert stays == stays_from_trajectory(tmp_path / "abstract", ids)  # the same SUMO run
    assert stays[3][0] == 120 and stays[1][1] < scenario.run.duration_ms
    check_presence(tmp_path / "iq", runs["iq"], ids, stays, scenario.run.duration_ms)
    for v in ids:  # the same enter, leave and tx rows, subframe for subframe
        same = [[r for r in rows(tmp_path / level, v) if r["event"] in ("tx", "enter", "leave")]
                for level in ("iq", "abstract")]
        assert same[0] == same[1], v
    assert runs["iq"]["attempts"] == runs["abstract"]["attempts"]


def test_the_shared_channel_code_leaves_out_a_vehicle_off_the_road(tmp_path):
    """At both levels the same rule (radio.channel.scene.ChannelScene.receivers): off the road, no
    reception; and a node's fading Doppler comes from its velocity when it is first on the road."""
    from hil.emulator import EmulatorCore
    from radio.abstraction.receptions import SubframeAbstraction
    from radio.channel.scene import ChannelScene, ChannelSpec
    from radio.numerology import NUMEROLOGY_20MHZ
    from radio.sidelink.pool import SubchannelConfig
    from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission

    scene = ChannelScene(ChannelSpec(node_ids=(1, 2, 3), seed=1))
    off = np.array([True, True, False])
    assert scene.receivers([0]).tolist() == [1, 2] and scene.receivers([0], off).tolist() == [1]
    still, moving = np.zeros((3, 3)), np.array([[0.0, 0, 0], [0, 0, 0], [30.0, 0, 0]])
    scene.observe_velocities(still, off)
    scene.observe_velocities(moving, off)  # still off: nothing fixed yet
    scene.observe_velocities(moving, np.ones(3, bool))  # on the road now, at 30 m/s
    assert scene.start_velocities[2, 0] == 30.0 and scene.start_velocities[1, 0] == 0.0

    # The system level's abstraction
    pool = SubchannelConfig(n_subchannels=5, subchannel_size_rb=20, n_rb=100)
    phy = SubframeAbstraction(ChannelScene(ChannelSpec(node_ids=(1, 2, 3), seed=1)), pool, NUMEROLOGY_20MHZ)
    positions = np.array([[0.0, 0, 1.5], [50.0, 0, 1.5], [100.0, 0, 1.5]])
    tx = make_transmission(pool, b"x" * 20, 0, 5, 1)
    outcome = phy.receptions(0, {1: (tx, 23.0)}, positions, None, off)
    assert outcome.receivers.tolist() == [1] and outcome.reception(2) is None and outcome.reception(1) is not None
    assert phy.receptions(1, {}, positions, None, off).receivers.tolist() == [0, 1]  # a quiet subframe too

    # The emulator's core: an off-road vehicle gets nothing to hear; a TX from it is muted, "off_road"
    core = EmulatorCore(load({"vehicles": [{"id": i, "position_m": [50.0 * (i - 1), 0, 1.5]} for i in (1, 2, 3)],
                              "radio": {"n_subchannels": 5, "subchannel_size_rb": 20}}))
    samples = SidelinkTransmitter(NUMEROLOGY_20MHZ, core.scenario.radio.pool()).transmit([tx], 0)
    got = core.step(0, {1: (samples, 23.0)}, positions, None, off)
    assert got[2].samples is not None and got[1].half_duplex
    assert got[3].samples is None and not got[3].idle and not got[3].half_duplex
    got = core.step(1, {3: (samples, 23.0)}, positions, None, off)
    assert core.last_rejected == [(3, "off_road", "a TX while off the road")]
    assert got[1].idle and got[2].idle and got[3].samples is None and not got[3].half_duplex


def test_a_stack_off_the_road_generates_nothing_and_enters_once():
    scenario = load({"traffic": {"period_ms": 10, "offset_ms": 3, "payload_bytes": 100},
                     "vehicles": [{"id": 1}, {"id": 2}]})
    from node.stack import VehicleStack

    stack = VehicleStack(scenario.node_config(1))
    assert stack.set_present(0, False) == {"subframe": 0, "event": "leave"}  # not on the road at the start
    sent = []
    for k in range(200):
        if k == 57:
            assert stack.set_present(57, True) == {"subframe": 57, "event": "enter"}
        if k == 150:
            assert stack.set_present(150, False) == {"subframe": 150, "event": "leave"}
        assert stack.set_present(k, 57 <= k < 150) is None  # told again, nothing changes
        tx, packet = stack.next_transmission(k)
        if packet is not None:
            sent.append((k, packet.seq))
    # the traffic's own schedule while on the road, its packets numbered from its first one on it
    assert sent == [(k, n) for n, k in enumerate(range(63, 150, 10))]
    assert stack.wakeup(150) is None and stack.wakeup(10) is None
    with pytest.raises(ValueError, match="enters the road again at subframe 300"):
        stack.set_present(300, True)
