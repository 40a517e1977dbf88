"""The trace world (sumo_bridge.trace): positions interpolated at each 1 ms step between rows, velocity
from their differences, presence from a vehicle's first row to its last, commands ignored, and a bad
file named by its line and column."""
import numpy as np
import pytest

from hil.scenario import ScenarioError, load
from sumo_bridge.protocol import decode, encode_state, state_from_message
from sumo_bridge.trace import Trace, TraceError
from sumo_bridge.world import make_world

TRACE = """t_ms,vehicle,x_m,y_m,z_m
0,1,0,0,1.5
10,2,100,0,1.5
100,1,2,0,1.5
20,2,100,10,1.5
300,1,2,3,1.5
"""


def _scenario(tmp_path, text=TRACE, **world):
    (tmp_path / "road.csv").write_text(text)
    (tmp_path / "s.toml").write_text('[world]\nkind = "trace"\ntrace_file = "road.csv"\n'
                                     '[[vehicles]]\nid = 1\n[[vehicles]]\nid = 2\n')
    return load(tmp_path / "s.toml")


def _run(scenario, steps):
    world = make_world(scenario.world_spec(), None)
    states = [world.start()] + [world.step({1: 1.0, 2: None}) for _ in range(steps)]
    world.close()
    return states


def test_positions_interpolate_linearly_between_rows(tmp_path):
    states = _run(_scenario(tmp_path), 400)
    np.testing.assert_allclose(states[0].position_m[0], [0, 0, 1.5])
    np.testing.assert_allclose(states[50].position_m[0], [1.0, 0, 1.5])  # halfway along 0 -> 2 m
    np.testing.assert_allclose(states[200].position_m[0], [2.0, 1.5, 1.5])  # halfway along y 0 -> 3 m
    np.testing.assert_allclose(states[15].position_m[1], [100, 5, 1.5])
    # velocity: the difference quotient of the rows around k, in m/s; at the last row the last segment's
    np.testing.assert_allclose(states[50].velocity_mps[0], [20.0, 0, 0])
    np.testing.assert_allclose(states[300].velocity_mps[0], [0, 15.0, 0])
    np.testing.assert_allclose(states[20].velocity_mps[1], [0, 1000.0, 0])
    assert states[50].speed_mps[0] == pytest.approx(20.0)
    assert states[200].heading_rad[0] == pytest.approx(np.pi / 2)
    assert states[100].accel_mps2[0] == pytest.approx((15.0 - 20.0) / 1e-3)  # the speed's change over the step


def test_a_vehicle_is_present_from_its_first_row_to_its_last(tmp_path):
    states = _run(_scenario(tmp_path), 400)
    present = np.array([s.present for s in states])
    assert present[:301, 0].all() and not present[301:, 0].any()
    assert not present[:10, 1].any() and present[10:21, 1].all() and not present[21:, 1].any()
    # an absent vehicle holds a finite placeholder (its first, or last, row) at rest
    np.testing.assert_allclose(states[5].position_m[1], [100, 0, 1.5])
    np.testing.assert_allclose(states[350].position_m[0], [2, 3, 1.5])
    assert states[350].speed_mps[0] == 0 and states[350].accel_mps2[0] == 0
    assert states[10].accel_mps2[1] == 0  # it entered this step: no step behind it
    # the mask object is shared while nothing changes (hil.system tells a change by identity)
    assert states[30].present is states[31].present
    back = state_from_message(decode(encode_state(states[5])))
    np.testing.assert_array_equal(back.present, [True, False])


def test_commands_are_ignored(tmp_path):
    a = _run(_scenario(tmp_path), 60)
    world = make_world(_scenario(tmp_path).world_spec(), None)
    b = [world.start()] + [world.step({}) for _ in range(60)]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.position_m, y.position_m)


@pytest.mark.parametrize("text, line, column", [
    ("t_ms,vehicle,x_m,y_m\n0,1,0,0\n", 1, "z_m"),
    ("t_ms,vehicle,x_m,y_m,z_m\n0,1,0,0,1\n5,1,zero,0,1\n", 3, "x_m"),
    ("t_ms,vehicle,x_m,y_m,z_m\n0,1,0,0,1\n0,2,0,0,nan\n", 3, "z_m"),
    ("t_ms,vehicle,x_m,y_m,z_m\n0,1,0,0,1\n0,7,0,0,1\n", 3, "vehicle"),
    ("t_ms,vehicle,x_m,y_m,z_m\n0,1,0,0,1\n0,1.5,0,0,1\n", 3, "vehicle"),
    ("t_ms,vehicle,x_m,y_m,z_m\n0,1,0,0,1\n0,2,0,0,1\n\n10,1,0,0,1\n10,1,1,0,1\n", 6, "t_ms"),
    ("t_ms,vehicle,x_m,y_m,z_m\n0,1,0,0,1\n0,2,0,0,1\n-5,1,0,0,1\n", 4, "t_ms"),
    ("t_ms,vehicle,x_m,y_m,z_m\n0,1,0,0,1\n0,2,0,0\n", 3, None),
    ("t_ms,vehicle,x_m,y_m,z_m\n0,1,0,0,1\n", 2, "vehicle"),  # vehicle 2 has no row
])
def test_a_bad_trace_names_its_file_line_and_column(tmp_path, text, line, column):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TraceError) as error:
        Trace(path, [1, 2])
    assert (error.value.line, error.value.column) == (line, column)
    assert str(path) in str(error.value) and f"line {line}" in str(error.value)
    if column:
        assert f"column '{column}'" in str(error.value)
    with pytest.raises(ScenarioError, match=rf"world.trace_file: .*bad.csv: line {line}"):
        (tmp_path / "s.toml").write_text('[world]\nkind = "trace"\ntrace_file = "bad.csv"\n'
                                         '[[vehicles]]\nid = 1\n[[vehicles]]\nid = 2\n')
        load(tmp_path / "s.toml")


def test_a_trace_world_takes_no_platoons_or_controllers(tmp_path):
    (tmp_path / "road.csv").write_text(TRACE)
    base = {"world": {"kind": "trace", "trace_file": str(tmp_path / "road.csv")}, "vehicles": [{"id": 1}, {"id": 2}]}
    with pytest.raises(ScenarioError, match="platoons"):
        load({**base, "platoons": [{"vehicles": [1, 2]}]})
    with pytest.raises(ScenarioError, match=r"vehicles\[0\]\.controller"):
        load({**base, "vehicles": [{"id": 1, "controller": "gap_keeping"}, {"id": 2}]})
    with pytest.raises(ScenarioError, match="world.trace_file"):
        load({"world": {"kind": "trace"}, "vehicles": [{"id": 1}, {"id": 2}]})
    with pytest.raises(ScenarioError, match="world.trace_file"):
        load({"world": {"kind": "sumo", "trace_file": str(tmp_path / "road.csv")}, "vehicles": [{"id": 1}, {"id": 2}],
              "platoons": [{"vehicles": [1, 2]}]})
