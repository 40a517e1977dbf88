"""Real SUMO with vehicles entering and leaving the road: a late departure (depart_ms) is on the road
from exactly its step, a vehicle reaching the end of its route leaves when SUMO removes it, and the
state's presence mask says so at that step, over libsumo and TraCI alike."""
import numpy as np
import pytest

from hil.scenario import ScenarioError, load
from sumo_bridge.protocol import decode, encode_state, state_from_message
from sumo_bridge.world import make_world


def _scenario(interface="libsumo"):
    # A 200 m road: vehicle 1 (at 190 m, 20 m/s) reaches its end within 0.5 s; vehicle 3 departs at 300 ms.
    return load({"run": {"seed": 5}, "world": {"kind": "sumo", "length_m": 200.0, "interface": interface},
                 "platoons": [{"vehicles": [1, 2], "gaps_m": [10.0], "speed_mps": 20.0, "leader_start_m": 190.0},
                              {"vehicles": [3], "speed_mps": 10.0, "leader_start_m": 50.0, "lane": 1}],
                 "vehicles": [{"id": 1}, {"id": 2}, {"id": 3, "depart_ms": 300}]})


def _presence_changes(interface, tmp_path, steps=600):
    world = make_world(_scenario(interface).world_spec(), tmp_path / interface)
    try:
        states = [world.start()]
        for _ in range(steps):
            states.append(world.step({2: 0.0}))
    finally:
        world.close()
    return states


@pytest.mark.parametrize("interface", ["libsumo", "traci"])
def test_late_departure_and_arrival_at_the_route_end(interface, tmp_path):
    states = _presence_changes(interface, tmp_path)
    present = np.array([s.present for s in states])
    # vehicle 3 is absent until its departure step, then on the road where its placement puts it
    assert not present[:300, 2].any() and present[300:, 2].all()
    assert states[300].position_m[2, 0] == pytest.approx(50.0) and states[300].speed_mps[2] == pytest.approx(10.0)
    assert states[300].accel_mps2[2] == 0.0  # inserted at its depart speed: no step behind it
    # vehicle 1 leaves when SUMO removes it at the end of the road (arrived), and never comes back
    leave = int(np.argmin(present[:, 0]))
    assert 450 < leave <= 500 and not present[leave:, 0].any() and present[:leave, 0].all()
    assert states[leave - 1].position_m[0, 0] > 199.0  # it was at the road's end
    # the vehicle behind loses its front when it leaves; the absent row is a finite placeholder
    assert states[leave - 1].front[1] == 1 and states[leave].front[1] == -1
    after = states[leave]
    assert np.isfinite(after.position_m).all() and after.speed_mps[0] == 0 and after.accel_mps2[0] == 0
    assert after.lane[0] == -1 and np.isnan(after.gap_m[0]) and after.front[0] == -1
    assert present[:, 1].all()  # vehicle 2 is still driving at 600 ms (it needs 1.25 s)
    # the mask survives the wire
    back = state_from_message(decode(encode_state(after)))
    np.testing.assert_array_equal(back.present, after.present)


def test_libsumo_and_traci_agree_on_presence(tmp_path):
    a = _presence_changes("libsumo", tmp_path, 520)
    b = _presence_changes("traci", tmp_path, 520)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.present, y.present)
        np.testing.assert_array_equal(x.position_m, y.position_m)


def test_the_route_file_lists_vehicles_in_departure_order(tmp_path):
    world = make_world(_scenario().world_spec(), tmp_path / "w")
    try:
        world.start()
    finally:
        world.close()
    text = (tmp_path / "w" / "platoons.rou.xml").read_text()
    assert text.index('id="v1"') < text.index('id="v2"') < text.index('id="v3"')
    assert 'id="v3" type="platoon_car" route="route0" depart="0.300"' in text


def test_a_departure_needs_sumo():
    with pytest.raises(ScenarioError, match=r"vehicles\[0\]\.depart_ms"):
        load({"vehicles": [{"id": 1, "depart_ms": 10}, {"id": 2}]})
    with pytest.raises(ScenarioError, match=r"vehicles\[1\]\.depart_ms"):
        load({"world": {"kind": "sumo"}, "platoons": [{"vehicles": [1, 2]}],
              "vehicles": [{"id": 1}, {"id": 2, "depart_ms": -1}]})


ROUTES = """<routes>
  <vType id="car" length="5" accel="2.6" decel="4.5" sigma="0"/>
  <route id="r" edges="forward"/>
  <vehicle id="v6" type="car" route="r" depart="0" departPos="20" departSpeed="0" departLane="1"/>
  <vehicle id="background" type="car" route="r" depart="0.1" departPos="5" departSpeed="5" departLane="1" insertionChecks="none"/>
  <vehicle id="v5" type="car" route="r" depart="0.2" departPos="50" departSpeed="20" departLane="1" arrivalPos="60" insertionChecks="none"/>
</routes>
"""


@pytest.mark.parametrize("interface", ["libsumo", "traci"])
def test_vehicles_of_the_scenarios_route_file_enter_and_leave_as_sumo_drives_them(interface, tmp_path):
    (tmp_path / "extra.rou.xml").write_text(ROUTES)
    scenario = load({"run": {"seed": 5}, "world": {"kind": "sumo", "interface": interface,
                                                   "route_file": str(tmp_path / "extra.rou.xml")},
                     "platoons": [{"vehicles": [1], "speed_mps": 10.0, "leader_start_m": 100.0}],
                     "vehicles": [{"id": 1}, {"id": 5}, {"id": 6}]})
    world = make_world(scenario.world_spec(), tmp_path / "w")
    try:
        states = [world.start()] + [world.step({}) for _ in range(1000)]
    finally:
        world.close()
    present = np.array([s.present for s in states])
    assert present[:, 0].all() and present[:, 2].all()
    enter, leave = int(np.argmax(present[:, 1])), 200 + int(np.argmin(present[200:, 1]))
    assert enter == 200 and not present[:200, 1].any()  # its departure in the route file
    assert 200 < leave < 1000 and not present[leave:, 1].any()  # it arrived at its arrivalPos
    assert states[leave - 1].position_m[1, 0] == pytest.approx(60.0, abs=0.5)
    # SUMO drives its own: v6 accelerates from rest by its car-following model (accel 2.6 m/s^2)
    assert states[0].speed_mps[2] == 0 and states[1000].speed_mps[2] == pytest.approx(2.6, abs=0.1)


def test_a_vehicle_in_no_platoon_needs_a_route_file():
    with pytest.raises(ScenarioError, match="route_file"):
        load({"world": {"kind": "sumo"}, "platoons": [{"vehicles": [1]}], "vehicles": [{"id": 1}, {"id": 2}]})
