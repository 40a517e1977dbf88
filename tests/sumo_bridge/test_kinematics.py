"""KinematicWorld against closed-form constant-acceleration physics (not against its own code)."""
import math

import numpy as np
import pytest

from sumo_bridge.kinematics import KinematicWorld
from sumo_bridge.profiles import make_profile
from sumo_bridge.protocol import STATE_ARRAYS, decode, encode_state, state_from_message
from sumo_bridge.world import STEP_S, VehicleSpec, WorldSpec

LIMITS = (-4.0, 4.0)


def world(*vehicles, length=5.0):
    return KinematicWorld(WorldSpec("kinematics", tuple(vehicles), vehicle_length_m=length))


def leader(profile, velocity=(10.0, 0.0, 0.0), position=(0.0, 0.0, 0.0)):
    return VehicleSpec(0, LIMITS, profile=profile, position_m=position, velocity_mps=velocity)


def follower(vehicle, position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0), front=-1, limits=LIMITS):
    return VehicleSpec(vehicle, limits, front=front, position_m=position, velocity_mps=velocity)


def test_constant_acceleration_matches_closed_form():
    p0, v0, a = np.array([1.0, 2.0, 3.0]), np.array([3.0, -1.0, 2.0]), np.array([1.5, -2.0, 0.5])
    w = world(follower(1, p0, v0))
    w.start()
    for k in range(1, 1001):
        s = w.step({1: tuple(a)})
        t = k * STEP_S
        np.testing.assert_allclose(s.position_m[0], p0 + v0 * t + a * t**2 / 2, rtol=0, atol=1e-9)
        np.testing.assert_allclose(s.velocity_mps[0], v0 + a * t, rtol=0, atol=1e-9)
    assert s.k == 1000
    assert s.speed_mps[0] == pytest.approx(np.linalg.norm(v0 + a))
    assert s.heading_rad[0] == pytest.approx(math.atan2(v0[1] + a[1], v0[0] + a[0]))
    direction = (v0 + a) / np.linalg.norm(v0 + a)
    assert s.accel_mps2[0] == pytest.approx(a @ direction)
    assert s.lane.tolist() == [-1]


def test_acceleration_beyond_limits_is_clipped_per_axis():
    w = world(follower(1, velocity=(1.0, 1.0, 1.0), limits=(-2.0, 3.0)))
    w.start()
    for _ in range(100):
        s = w.step({1: (5.0, -7.0, 1.0)})
    np.testing.assert_allclose(s.velocity_mps[0], np.array([1.0, 1.0, 1.0]) + np.array([3.0, -2.0, 1.0]) * 0.1,
                               rtol=0, atol=1e-12)


def test_command_is_held_until_the_next_one():
    a1, a2 = np.array([2.0, 0.0, -1.0]), np.array([-3.0, 1.0, 0.0])
    w = world(follower(1))
    w.start()
    w.step({1: tuple(a1)})
    for k in range(2, 301):
        s = w.step({1: None} if k % 2 else {})
    t1 = 0.3
    np.testing.assert_allclose(s.velocity_mps[0], a1 * t1, rtol=0, atol=1e-12)
    w.step({1: tuple(a2)})
    for _ in range(299):
        s = w.step({})
    np.testing.assert_allclose(s.velocity_mps[0], a1 * t1 + a2 * 0.3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.position_m[0], a1 * t1**2 / 2 + a1 * t1 * 0.3 + a2 * 0.3**2 / 2, rtol=0, atol=1e-12)


def test_scalar_command_accelerates_along_the_heading():
    w = world(follower(1, velocity=(3.0, 4.0, 0.0)), follower(2))  # vehicle 2 at rest
    w.start()
    for _ in range(500):
        s = w.step({1: 2.0, 2: 2.0})
    direction = np.array([0.6, 0.8, 0.0])
    np.testing.assert_allclose(s.velocity_mps[0], (5.0 + 2.0 * 0.5) * direction, rtol=0, atol=1e-12)
    assert s.speed_mps[0] == pytest.approx(6.0, abs=1e-12)
    assert s.heading_rad[0] == pytest.approx(math.atan2(4.0, 3.0), abs=1e-12)
    assert s.accel_mps2[0] == pytest.approx(2.0, abs=1e-12)
    assert s.velocity_mps[1].tolist() == [0.0, 0.0, 0.0] and s.accel_mps2[1] == 0.0


def test_leader_follows_a_velocity_table_at_every_ms():
    rows = np.array([[0.0, 5.0, 0.0, 0.0], [0.5, 7.0, 1.0, 0.0], [1.2, 7.0, 1.0, -1.4], [2.0, 5.0, -1.0, -1.4]])
    p0 = np.array([10.0, -5.0, 50.0])
    w = world(leader(make_profile("speed_table", rows), velocity=rows[0, 1:], position=p0))
    states = [w.start()] + [w.step({}) for _ in range(2500)]
    t = np.arange(2501) * STEP_S
    v = np.stack([np.interp(t, rows[:, 0], rows[:, 1 + axis]) for axis in range(3)], axis=1)
    # the velocity is linear within each ms, so the trapezoid rule integrates it exactly
    p = p0 + np.concatenate([np.zeros((1, 3)), np.cumsum((v[1:] + v[:-1]) / 2 * STEP_S, axis=0)])
    np.testing.assert_allclose([s.velocity_mps[0] for s in states], v, rtol=0, atol=1e-9)
    np.testing.assert_allclose([s.position_m[0] for s in states], p, rtol=0, atol=1e-9)


def test_leader_pulse_gains_its_integral():
    w = world(leader(make_profile("sdr2_pulse")))
    speeds = [w.start().speed_mps[0]] + [w.step({}).speed_mps[0] for _ in range(2600)]
    assert speeds[478] == 10.0
    assert speeds[2478] - speeds[478] == pytest.approx(4.0 * 2.0 * 2 / 3, abs=1e-6)
    assert speeds[2600] == speeds[2478]


def test_gap_is_distance_minus_length():
    w = world(leader(make_profile("constant"), velocity=(1.0, 0.0, 0.0)),
              follower(1, position=(-2.0, -6.0, -9.0), velocity=(1.0, 0.5, 0.0), front=0),
              follower(2, position=(-2.0, -6.0, -29.0), velocity=(1.0, 0.5, 0.0), front=1), length=4.0)
    s = w.start()
    assert math.isnan(s.gap_m[0]) and s.gap_m[1:].tolist() == [11.0 - 4.0, 20.0 - 4.0]
    assert s.front.tolist() == [-1, 0, 1]
    for _ in range(1000):
        s = w.step({})
    assert s.gap_m[1] == pytest.approx(math.hypot(2.0, 6.0 - 0.5, 9.0) - 4.0, abs=1e-9)
    assert s.gap_m[2] == pytest.approx(16.0, abs=1e-9)
    assert s.collisions == ()


def test_collision_when_a_follower_drives_into_its_front():
    w = world(leader(make_profile("constant"), velocity=(0.0, 0.0, 0.0)),
              follower(1, position=(-20.0, 0.0, 0.0), front=0))
    w.start()
    first = math.ceil(math.sqrt(7.5) * 1000)  # 20 - 5 - 4 t^2 / 2 <= 0
    for k in range(1, first + 50):
        s = w.step({1: (4.0, 0.0, 0.0)})
        assert s.gap_m[1] == pytest.approx(15.0 - 2.0 * (k * STEP_S) ** 2, abs=1e-9)
        assert s.collisions == (((1, 0),) if k >= first else ())


def test_same_inputs_give_bit_identical_states():
    specs = (leader(make_profile("hil3_pulse")), follower(1, (-10.0, 0, 0), (10.0, 0, 0), front=0),
             follower(2, (-20.0, 1.0, 0), (10.0, 0, 1.0), front=1))
    a, b = world(*specs), world(*specs)
    assert encode_state(a.start()) == encode_state(b.start())
    rng = np.random.default_rng(7)
    for k in range(500):
        commands = {1: tuple(rng.uniform(-4, 4, 3)), 2: float(rng.uniform(-4, 4)) if k % 3 else None}
        assert encode_state(a.step(commands)) == encode_state(b.step(commands))


def test_state_round_trips_through_the_protocol():
    w = world(leader(make_profile("constant")), follower(1, (-4.0, 0, 0), (11.0, 0, 0), front=0))
    for s in (w.start(), w.step({1: (1.0, 2.0, 3.0)})):
        assert s.collisions == ((1, 0),)
        back = state_from_message(decode(encode_state(s)))
        assert back.k == s.k and back.collisions == s.collisions
        for name, (dtype, width) in STATE_ARRAYS.items():
            mine = getattr(s, name)
            assert mine.dtype == dtype and mine.shape == ((2, 3) if width == 3 else (2,)), name
            assert getattr(back, name).tobytes() == mine.tobytes(), name
    w.close()
    w.close()


@pytest.mark.parametrize("change, field", [
    (dict(front=9), "front"),
    (dict(position_m=(0.0, math.nan, 0.0)), "position_m"),
    (dict(velocity_mps=(math.inf, 0.0, 0.0)), "velocity_mps"),
    (dict(accel_limits_mps2=(3.0, -3.0)), "accel_limits_mps2"),
])
def test_bad_spec_names_the_vehicle_and_field(change, field):
    bad = VehicleSpec(**{**follower(1, front=0).__dict__, **change})
    with pytest.raises(ValueError, match=f"vehicle 1: field '{field}'"):
        world(leader(make_profile("constant")), bad)


def test_commanding_a_leader_is_an_error():
    w = world(leader(make_profile("constant")))
    w.start()
    w.step({0: None})
    with pytest.raises(ValueError, match="vehicle 0.*follows its profile"):
        w.step({0: (1.0, 0.0, 0.0)})
