"""Real SUMO (libsumo, and TraCI for the same path) driven by the bridge's world: the built highway,
platoon insertion, the leader's profile, commanded accelerations, gaps, collisions, determinism."""
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import sumolib

from hil.scenario import ScenarioError, load
from sumo_bridge.network import build_highway
from sumo_bridge.profiles import clipping_notice
from sumo_bridge.protocol import encode_state
from sumo_bridge.sumo import SumoError
from sumo_bridge.world import STEP_S, make_world


def scenario(platoon=None, world=None, n=3):
    return load({
        "run": {"seed": 5},
        "world": {"kind": "sumo", **(world or {})},
        "platoons": [{"vehicles": list(range(1, n + 1)), "gaps_m": [10.0] * (n - 1), "speed_mps": 10.0,
                      "leader_start_m": 100.0, **(platoon or {})}],
        "vehicles": [{"id": i} for i in range(1, n + 1)],
    })


@pytest.fixture
def world_of(tmp_path):
    worlds = []

    def make(s):
        worlds.append(make_world(s.world_spec(), tmp_path / f"sumo{len(worlds)}"))
        return worlds[-1]

    yield make
    for w in worlds:
        w.close()


def test_built_highway_is_the_papers_road(tmp_path):
    net = sumolib.net.readNet(str(build_highway(tmp_path, 1500.0, 2, two_way=True)))
    edges = {e.getID(): e for e in net.getEdges()}
    assert set(edges) == {"forward", "backward"}
    for e in edges.values():
        assert e.getLaneNumber() == 2 and e.getLength() == pytest.approx(1500.0, abs=0.01)
    assert edges["forward"].getFromNode().getCoord()[0] < edges["forward"].getToNode().getCoord()[0]


def test_platoon_enters_with_the_given_gaps_and_speed(world_of):
    s = scenario(platoon={"gaps_m": [10.0, 20.0]})
    state = world_of(s).start()
    np.testing.assert_allclose(state.position_m[:, 0], [100.0, 85.0, 60.0])
    np.testing.assert_allclose(state.gap_m[1:], [10.0, 20.0])
    assert math.isnan(state.gap_m[0]) and state.front.tolist() == [-1, 1, 2]
    np.testing.assert_allclose(state.speed_mps, 10.0)
    assert state.lane.tolist() == [0, 0, 0]
    np.testing.assert_allclose(state.heading_rad, 0.0, atol=1e-12)  # +x


def test_leader_follows_the_paper_highway_profile(world_of):
    w = world_of(scenario(platoon={"leader_profile": "paper_highway"}))
    w.start()
    expected = lambda t: np.interp(t, [0, 5, 15, 20, 35], [10, 22.2, 22.2, 9.7, 22.2])
    worst = 0.0
    for k in range(1, 18001):
        state = w.step({})
        if k % 250 == 0:
            worst = max(worst, abs(state.speed_mps[0] - expected(k * STEP_S)))
    assert worst < 1e-6  # piecewise-constant accelerations on whole-ms breakpoints: exact up to rounding
    assert state.speed_mps[0] == pytest.approx(22.2 - 2.5 * 3, abs=1e-6)


def test_commanded_acceleration_changes_speed_by_a_dt_per_step(world_of):
    w = world_of(scenario())
    previous = w.start()
    for a in (1.0, -2.0, 3.5, -2.94, 4.0):
        state = w.step({2: a})
        assert state.speed_mps[1] - previous.speed_mps[1] == pytest.approx(a * STEP_S, abs=1e-9)
        assert state.accel_mps2[1] == pytest.approx(a, abs=1e-6)
        # ballistic update: the distance is the mean speed times dt
        moved = state.position_m[1, 0] - previous.position_m[1, 0]
        assert moved == pytest.approx((state.speed_mps[1] + previous.speed_mps[1]) / 2 * STEP_S, abs=1e-6)
        assert state.speed_mps[2] == pytest.approx(10.0)  # no command: held at zero
        previous = state


def test_gaps_match_positions_and_lengths(world_of):
    w = world_of(scenario(n=4))
    w.start()
    rng = np.random.default_rng(3)
    for _ in range(300):
        state = w.step({v: float(rng.uniform(-2.94, 4.0)) for v in (2, 3, 4)})
    x = state.position_m[:, 0]
    np.testing.assert_allclose(state.gap_m[1:], x[:-1] - 5.0 - x[1:], atol=1e-6)


def test_backward_platoon_drives_minus_x_in_the_other_carriageway(world_of):
    state = world_of(scenario(platoon={"direction": "backward", "lane": 1})).start()
    np.testing.assert_allclose(np.abs(state.heading_rad), math.pi, atol=1e-9)
    np.testing.assert_allclose(state.velocity_mps[:, 0], -10.0)
    assert np.all(state.position_m[:, 1] > 0)  # right-hand traffic: the other side of the road
    np.testing.assert_allclose(state.position_m[:, 0], [1400.0, 1415.0, 1430.0])


def test_collision_is_reported_not_hidden(world_of):
    w = world_of(scenario(platoon={"gaps_m": [1.0, 10.0]}))
    w.start()
    collisions = []
    for _ in range(1500):
        collisions += w.step({2: 4.0}).collisions
        if collisions:
            break
    assert (2, 1) in collisions


def test_same_scenario_same_trajectory_bit_for_bit(world_of):
    def run():
        w = world_of(scenario(platoon={"leader_profile": "sdr2_pulse"}))
        out = [encode_state(w.start())]
        rng = np.random.default_rng(9)
        for _ in range(600):
            out.append(encode_state(w.step({2: float(rng.uniform(-2, 2)), 3: float(rng.uniform(-2, 2))})))
        w.close()
        return out

    assert run() == run()


def test_traci_and_libsumo_give_the_same_states(world_of):
    def run(interface):
        w = world_of(scenario(platoon={"leader_profile": "hil3_pulse"}, world={"interface": interface}))
        states = [w.start()] + [w.step({2: 0.5, 3: -0.5}) for _ in range(200)]
        w.close()
        return states

    for a, b in zip(run("libsumo"), run("traci")):
        np.testing.assert_array_equal(a.position_m, b.position_m)
        np.testing.assert_array_equal(a.speed_mps, b.speed_mps)


def test_leader_takes_no_command(world_of):
    w = world_of(scenario(platoon={"leader_profile": "paper_highway"}))
    w.start()
    with pytest.raises(ValueError, match="vehicle 1 follows its profile"):
        w.step({1: 1.0})


def test_sumo_errors_surface_with_sumos_message(tmp_path, world_of):
    net = build_highway(tmp_path, 1500.0, 2)
    s = scenario(world={"net_file": str(net)}, platoon={"edges": ["nowhere"]})
    with pytest.raises(SumoError, match="The edge 'nowhere' within the route 'route0' is not known"):
        world_of(s).start()


def test_malformed_network_is_an_error_not_a_crash(tmp_path, world_of):
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='x'></net>")  # SUMO's own parser segfaults on this one
    s = scenario(world={"net_file": str(bad)}, platoon={"edges": ["x"]})
    with pytest.raises(SumoError, match="SUMO crashed"):
        world_of(s).start()


def test_platoon_that_does_not_fit_on_the_road_is_a_scenario_error():
    with pytest.raises(ScenarioError, match=r"platoons\[0\]\.leader_start_m"):
        scenario(platoon={"leader_start_m": 20.0})
    with pytest.raises(ScenarioError, match=r"platoons\[0\]\.lane"):
        scenario(platoon={"lane": 2})
    with pytest.raises(ScenarioError, match=r"platoons\[0\]\.leader_profile"):
        scenario(platoon={"leader_profile": "warp"})


def test_given_sumocfg_keeps_its_own_additional_files(tmp_path, world_of):
    net = build_highway(tmp_path, 800.0, 1, two_way=False)
    extra = tmp_path / "poi.add.xml"
    extra.write_text('<additional><poi id="marker" x="10" y="10"/></additional>')
    cfg = tmp_path / "road.sumocfg"
    cfg.write_text(f'<configuration><input><net-file value="{net.name}"/>'
                   f'<additional-files value="{extra.name}"/></input></configuration>')
    s = scenario(world={"sumocfg_file": str(cfg)}, platoon={"edges": ["forward"]})
    w = world_of(s)
    state = w.start()
    assert state.position_m[0, 0] == pytest.approx(100.0)
    assert "marker" in w._sim.poi.getIDList()
    assert ET.parse(cfg).find(".//additional-files") is not None


def test_a_vehicle_crossing_onto_the_next_edge_finds_its_front(tmp_path, world_of):
    """Lane ids are re-read when a lane position drops: the follower, once on the leader's edge, has
    it in front, and the gap is their positions on that edge less the length."""
    import subprocess

    from sumo_bridge.network import sumo_binary

    (tmp_path / "n.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="100" y="0"/>'
                                        '<node id="c" x="1000" y="0"/></nodes>')
    (tmp_path / "e.edg.xml").write_text('<edges><edge id="e1" from="a" to="b" numLanes="1" speed="40"/>'
                                        '<edge id="e2" from="b" to="c" numLanes="1" speed="40"/></edges>')
    net = tmp_path / "two.net.xml"
    subprocess.run([sumo_binary("netconvert"), "--node-files", str(tmp_path / "n.nod.xml"), "--edge-files",
                    str(tmp_path / "e.edg.xml"), "-o", str(net)], check=True, capture_output=True)
    s = load({"world": {"kind": "sumo", "net_file": str(net)},
              "platoons": [{"vehicles": [1], "edges": ["e2"], "leader_start_m": 30.0},
                           {"vehicles": [2], "edges": ["e1", "e2"], "leader_start_m": 95.0}],
              "vehicles": [{"id": 1}, {"id": 2}]})
    w = world_of(s)
    state = w.start()
    assert state.front.tolist() == [-1, -1]  # on different edges
    for _ in range(1500):
        state = w.step({})
    assert state.front.tolist() == [-1, 1]
    assert state.gap_m[1] == pytest.approx(state.position_m[0, 0] - 5.0 - state.position_m[1, 0], abs=1e-6)


@pytest.mark.processes
def test_attach_to_a_sumo_already_running_elsewhere(tmp_path, world_of):
    """interface = "traci" with traci_host: the bridge drives a SUMO it did not start (here a child
    `sumo --remote-port`, loaded with the same platoon), through the same code path."""
    import socket
    import subprocess

    from sumo_bridge.network import Placement, sumo_binary, write_routes

    net = build_highway(tmp_path, 1500.0, 2)
    routes = write_routes(tmp_path / "p.rou.xml", [Placement(1, ("forward",), 100.0, 0, 10.0),
                                                   Placement(2, ("forward",), 85.0, 0, 10.0)], 5.0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sumo = subprocess.Popen([sumo_binary("sumo"), "-n", str(net), "-r", str(routes), "--remote-port", str(port),
                             "--step-length", "0.001", "--step-method.ballistic", "true", "--no-step-log", "true"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        s = scenario(world={"interface": "traci", "traci_host": "127.0.0.1", "traci_port": port}, n=2)
        w = world_of(s)
        state = w.start()
        assert state.gap_m[1] == pytest.approx(10.0)
        for _ in range(100):
            state = w.step({2: 1.0})
        assert state.speed_mps[1] == pytest.approx(10.0 + 0.1, abs=1e-9)
        w.close()
        assert sumo.wait(timeout=30) == 0  # closing the connection ends the remote SUMO
    finally:
        if sumo.poll() is None:
            sumo.kill()
            sumo.wait()


def test_a_traci_sumo_listens_on_no_interface_once_the_bridge_is_connected(world_of):
    """Issue 10: with interface = "traci" SUMO listened on 0.0.0.0. SUMO has no option for the
    address (INADDR_ANY is hard-coded in its tcpip/socket.cpp); what the bridge can and does make sure
    is that SUMO took the bridge as its one client and listens on nothing for the rest of the run,
    checked here from the kernel's socket table, and that the port was picked on loopback."""
    from sumo_bridge.sumo import listening_addresses

    w = world_of(scenario(world={"interface": "traci"}, n=2))
    w.start()
    assert w.traci_port is not None
    assert listening_addresses(w.traci_port) == []
    w.step({2: 0.5})
    assert listening_addresses(w.traci_port) == []


def test_listening_addresses_reads_the_kernels_table():
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen(1)
        port = sock.getsockname()[1]
        from sumo_bridge.sumo import listening_addresses

        assert listening_addresses(port) == [f"127.0.0.1:{port}"]
    assert listening_addresses(port) == []


def test_plexe_sinusoid_leader_follows_100_kmh_plus_10_sin_0_2_hz(world_of):
    # Plexe's sinusoidal leader: v = 100 + 10 sin(2 pi 0.2 t) km/h, peak 3.49 m/s^2, within [-4, 4].
    s = scenario(platoon={"leader_profile": "sinusoid", "speed_mps": 100 / 3.6},
                 world={"accel_limits_mps2": [-4.0, 4.0]})
    assert clipping_notice(s.world_spec().vehicles[0].profile, (-4.0, 4.0)) is None
    w = world_of(s)
    w.start()
    worst = 0.0
    for k in range(1, 7001):
        state = w.step({})
        if k % 50 == 0:
            expected = (100 + 10 * math.sin(2 * math.pi * 0.2 * k * STEP_S)) / 3.6
            worst = max(worst, abs(state.speed_mps[0] - expected))
    assert worst < 1e-4


def test_emergency_braking_is_clipped_to_the_worlds_limit_and_said_so(world_of):
    # Plexe's 8 m/s^2 braking from 5 s; the paper's limit -2.94 m/s^2 clips it, and the notice says so.
    s = scenario(platoon={"leader_profile": "emergency_braking", "speed_mps": 10.0})
    note = clipping_notice(s.world_spec().vehicles[0].profile, s.world.accel_limits_mps2)
    assert "-8.00" in note and "[-2.94, 4]" in note and "world.accel_limits_mps2" in note
    w = world_of(s)
    w.start()
    speeds = [w.step({}).speed_mps[0] for _ in range(10000)]
    assert speeds[4998] == pytest.approx(10.0)  # cruising until 5 s
    assert speeds[5999] == pytest.approx(10.0 - 2.94, abs=1e-6)  # 1 s at the clipped -2.94 m/s^2
    assert speeds[-1] == 0.0 and min(speeds) == 0.0  # stopped, never reversing


def test_a_run_directory_with_a_comma_is_refused_with_its_reason(tmp_path):
    # SUMO splits file options at commas: netconvert once failed on a sweep's "key=1,seed=1" directory
    # with "Could not open nodes-file"; now the world says why before SUMO starts.
    world = make_world(scenario().world_spec(), tmp_path / "a=1,seed=1" / "sumo")
    with pytest.raises(SumoError, match="comma"):
        world.start()
    world.close()
