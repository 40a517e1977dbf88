"""The UAV formation application (node/formation.py, paper §5), driven in-process over the kinematic world
with perfect communication: every frame one UAV makes in ms k reaches every other in ms k + 1."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.scenario import ScenarioError, load
from node.app import NO_TIMESTAMP
from node.formation import (ACCEL3, PREDICTIVE_AXIS, FormationApp, accel3_frame, axis_frame, decode_accel3,
                            decode_axis, split_frames)
from node.predictive import ConfirmationPacket, encode
from sumo_bridge.kinematics import KinematicWorld

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "uav_formation.toml"


def fly(duration_ms: int, *overrides: str, drop=None):
    """(scenario, apps by id, formation errors (ms, follower, 3), status packets made per ms) of an
    in-process run, frames handed over directly (no MAC, no loss, 1 ms latency; drop(k, sender, kind,
    body) True loses that frame for everyone), commands taken every world.control_period_ms."""
    scenario = load(SCENARIO, [f"run.duration_ms={duration_ms}", *overrides])
    configs = {v.id: scenario.node_config(v.id) for v in scenario.vehicles}
    apps = {i: FormationApp(c.app, i, c.seed) for i, c in configs.items()}
    formation = configs[1].app.formation
    offsets = np.array(configs[1].app.offsets_m)
    world = KinematicWorld(scenario.world_spec())
    state = world.start()
    period = scenario.world.control_period_ms
    in_flight: dict[int, bytes] = {}
    errors = np.zeros((duration_ms, len(formation) - 1, 3))
    statuses = np.zeros(duration_ms, np.int64)
    for k in range(duration_ms):
        made = {i: b"".join(app.step(k, state)) for i, app in apps.items()}
        for sender, data in in_flight.items():
            for kind, body in split_frames(data):
                if drop is not None and drop(k, sender, kind, body):
                    continue
                for i, app in apps.items():
                    if i != sender:
                        app.on_frame(k, kind, body, sender)
        in_flight = {i: data for i, data in made.items() if data}
        statuses[k] = sum(kinds.count("status") for app in apps.values() if not app.is_leader for kinds in app.kinds_sent)
        rows = [state.index(v) for v in formation]
        errors[k] = state.position_m[rows[1:]] - state.position_m[rows[0]] - offsets
        commands = {i: app.accel_mps2 for i, app in apps.items() if not app.is_leader} if k % period == 0 else {}
        state = world.step(commands)
    return scenario, apps, errors, statuses


def test_formation_holds_its_offsets_under_the_paper_profile_with_perfect_communication():
    # The bound (node.formation.FormationControl): with k_p = k_d the formation error is at most the
    # leader's estimate error |dp| + |dv|, which the threshold test keeps within delta of the observed
    # status at every check, the observation within 3 sigma of the truth on p and on v; after the
    # leader's last acceleration (1 s) the start-up transient decays as (1 + 2t) e^(-2t) (poles at
    # -2 rad/s): from 2.5 s on, 1 % of the ~0.1 m it is at most. So |e| <= delta + 3 (sigma_p + sigma_v)
    # + 0.01 m on every axis.
    scenario, apps, errors, _ = fly(4000)
    p = scenario.predictive
    bound = p.threshold + 3 * (p.sensor_noise_std[0] + p.sensor_noise_std[1]) + 0.01
    settled = np.abs(errors[2500:])
    assert settled.max() < bound, (settled.max(axis=(0, 1)), bound)
    assert np.abs(errors[:20]).max() < 1e-3  # it starts in formation (the offsets are the initial ones)
    assert all(app.first_command_ms is not None and app.first_command_ms <= 20 for app in apps.values() if not app.is_leader)


def test_predictive_sends_far_fewer_status_packets_than_the_baseline():
    # Once the formation has settled (after the leader's accelerations of the first second and the
    # controller's ~2 s transient), over 2-5 s.
    _, predictive, _, sent_p = fly(5000)
    _, baseline, _, sent_b = fly(5000, "app.mode=baseline")
    assert sent_b.sum() == 9 * 3 * 5000 // 40  # every 40 ms, three axes, nine followers
    assert sent_p[2000:].sum() < sent_b[2000:].sum() / 5, (sent_p[2000:].sum(), sent_b[2000:].sum())
    # each axis has its own model: calibrations every T_model = 1000 ms on every axis of every follower
    calibrations = [a.sent_by_axis[axis]["calibration"] for a in predictive.values() if not a.is_leader
                    for axis in ("x", "y", "z")]
    assert min(calibrations) >= 4


def test_frames_round_trip_and_reject_what_is_malformed():
    assert decode_accel3(split_frames(accel3_frame(7, (1.0, -2.0, 0.5), 30, (12, NO_TIMESTAMP, 0)))[0][1]) == (
        7, (1.0, -2.0, 0.5), 30, (12, NO_TIMESTAMP, 0))
    packet = encode(ConfirmationPacket(3, 1000))
    kind, body = split_frames(axis_frame(2, packet))[0]
    assert kind == PREDICTIVE_AXIS and decode_axis(body) == (2, packet)
    with pytest.raises(ValueError, match="'axis' is 3"):
        decode_axis(bytes((3,)) + packet)
    with pytest.raises(ValueError, match="'length' is 5"):
        decode_accel3(b"\0" * 5)
    with pytest.raises(ValueError, match="accel_y"):
        decode_accel3(split_frames(accel3_frame(7, (0.0, float("nan"), 0.0), 0))[0][1])
    with pytest.raises(ValueError, match="'kind' 2"):
        split_frames(b"\x02\x01\x00\x00")  # node.app's ACCEL is not a formation frame


def test_a_follower_rejects_commands_out_of_its_limits_or_not_from_its_leader():
    scenario = load(SCENARIO, ["run.duration_ms=10"])
    c = scenario.node_config(2)
    app = FormationApp(c.app, 2, c.seed)
    with pytest.raises(ValueError, match="accel_z.*outside"):
        app.on_frame(0, ACCEL3, split_frames(accel3_frame(2, (0.0, 0.0, 4.5), 0))[0][1], 1)
    with pytest.raises(ValueError, match="not its leader 1"):
        app.on_frame(0, ACCEL3, split_frames(accel3_frame(2, (0.0, 0.0, 1.0), 0))[0][1], 3)
    assert app.accel_mps2 is None and app.rejected == {"accel_not_from_leader": 1, "accel_out_of_limits": 1}


@pytest.mark.parametrize("override, key", [
    ("formation.offsets_m=[[1.0, 2.0]]", "formation.offsets_m[0]"),
    ("formation.offsets_m=[[1.0, 2.0, 3.0]]", "formation.offsets_m: needs one [dx, dy, dz] per follower (9)"),
    ("formation.axes=\"xy\"", "formation.axes: unknown key"),
    ("world.accel_limits_mps2=[-2.94, 4.0]", "world.accel_limits_mps2: a UAV's limits must be symmetric"),
    ("formation.velocity_gain=0.0", "formation.velocity_gain"),
    ("app.platoons=\"all\"", "app.platoons"),
])
def test_bad_formation_inputs_are_rejected_naming_the_key(override, key):
    with pytest.raises(ScenarioError) as error:
        load(SCENARIO, [override])
    assert key in str(error.value)


def test_a_lost_status_is_repaired_on_its_axis():
    """The leader's command echoes, per axis, the last status timestamp it has of the follower: the
    first status of UAV 5 after 1.4 s (statuses are rare by then: the leader flies at constant
    velocity) lost in transit shows in the next commands and UAV 5 sends a correction on that axis at
    once, so the leader's estimate is its belief again (node.app.LostStatusWatch, as the platoon's);
    the other axes send none."""
    lost = []

    def drop(k, sender, kind, body):
        if sender == 5 and kind == PREDICTIVE_AXIS and k > 1400 and not lost:
            axis, data = decode_axis(body)
            if data[0] == 1:  # a status packet (message type 1)
                lost.append((k, axis))
                return True
        return False

    _, apps, _, _ = fly(1900, drop=drop)
    assert lost, "UAV 5 sent no status to lose"
    k, axis = lost[0]
    follower, leader = apps[5], apps[1]
    assert follower.lost_statuses == 1
    corrections = {a: follower.sent_by_axis[a]["correction"] for a in ("x", "y", "z")}
    others = [c for a, c in corrections.items() if a != "xyz"[axis]]
    assert corrections["xyz"[axis]] == others[0] + 1 == others[1] + 1  # the periodic ones, plus the repair
    for a in range(3):
        assert leader.destinations[a].estimate(5, 1899) == pytest.approx(follower.sources[a].estimate(1899), abs=1e-9)
