"""The platoon application in-process: frames, and a leader and a follower over a perfect link."""
import numpy as np
import pytest

from node.app import ACCEL, PREDICTIVE, AppConfig, VehicleApp, frame, split_frames
from node.control import Cacc
from node.predictive import PredictiveConfig
from sumo_bridge.protocol import WorldState


def state(k, gap, v_leader, v_follower, a_leader=0.0, a_follower=0.0):
    return WorldState(k=k, ids=np.array([1, 2], np.int32), position_m=np.zeros((2, 3)), velocity_mps=np.zeros((2, 3)),
                      speed_mps=np.array([v_leader, v_follower]), accel_mps2=np.array([a_leader, a_follower]),
                      heading_rad=np.zeros(2), lane=np.zeros(2, np.int32), gap_m=np.array([np.nan, gap]),
                      front=np.array([-1, 1], np.int32))


def test_frames_round_trip_and_padding_ends_them():
    data = frame(PREDICTIVE, b"abc") + frame(ACCEL, b"\x01" * 14) + bytes(20)
    assert split_frames(data) == [(PREDICTIVE, b"abc"), (ACCEL, b"\x01" * 14)]


@pytest.mark.parametrize("data", [frame(7, b"x"), frame(PREDICTIVE, b"abc")[:-1]])
def test_malformed_frames_are_rejected(data):
    with pytest.raises(ValueError, match="field"):
        split_frames(data)


@pytest.mark.parametrize("mode", ["predictive", "baseline"])
def test_leader_recovers_the_follower_and_drives_it(mode):
    config = AppConfig(mode=mode, leader=1, platoon=(1, 2), predictive=PredictiveConfig(sensor_noise_std=(0, 0, 0)),
                       cacc=Cacc(10.0, (-2.94, 4.0)))
    leader, follower = VehicleApp(config, 1, 1), VehicleApp(config, 2, 1)
    gap, sent_by_follower = 12.0, 0
    for k in range(300):
        s = state(k, gap, 10.0, 10.0)
        to_follower = leader.step(k, s)
        to_leader = follower.step(k, s)
        sent_by_follower += len(to_leader)
        for data in to_leader:
            for kind, body in split_frames(data):
                leader.on_frame(k, kind, body, 2)
        for data in to_follower:
            for kind, body in split_frames(data):
                follower.on_frame(k, kind, body, 1)
    estimate = leader.destination.estimate(2, 299)
    assert estimate[0] == pytest.approx(12.0) and estimate[1] == pytest.approx(10.0)
    # eq. "control" with w1 = -omega_n^2: a gap 2 m too long -> accelerate at 0.04 * 2 m/s^2
    assert follower.accel_mps2 == pytest.approx(0.08)
    if mode == "baseline":
        assert sent_by_follower == 30  # one status every 10 ms
    else:
        # the first slot's correction packet carries the status; a constant one is predicted afterwards
        assert follower.sent["correction"] == 1 and follower.sent["status"] == 0
        assert follower.sent["calibration"] == 2  # at 100 and 200 ms, once 101 samples exist


# -- acceleration frames over the air --------------------------------------------------------------

import math  # noqa: E402
import struct  # noqa: E402

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from node.app import NO_TIMESTAMP, accel_frame, decode_accel  # noqa: E402
from node.predictive import CalibrationPacket, CorrectionPacket, StatusPacket, encode  # noqa: E402

CONFIG = AppConfig(mode="predictive", leader=1, platoon=(1, 2, 3), predictive=PredictiveConfig(sensor_noise_std=(0, 0, 0)),
                   cacc=Cacc(5.0, (-2.94, 4.0)))


def accel_body(follower, accel, echo=NO_TIMESTAMP, made=0):
    return split_frames(accel_frame(follower, accel, echo, made))[0][1]


@pytest.mark.parametrize("body", [b"", b"\x02\x00", accel_body(2, 1.0)[:-1], accel_body(2, 1.0) + b"\x00"])
def test_a_malformed_acceleration_body_is_a_value_error_naming_the_length(body):
    with pytest.raises(ValueError, match="field 'length'"):
        decode_accel(body)


def test_a_non_finite_acceleration_is_rejected():
    with pytest.raises(ValueError, match="field 'accel'"):
        decode_accel(struct.pack("<HdII", 2, math.nan, 0, 0))


def test_a_follower_obeys_only_its_own_leader_within_its_limits():
    follower = VehicleApp(CONFIG, 2, 1)
    follower.step(0, state(0, 5.0, 10.0, 10.0))
    follower.on_frame(0, ACCEL, accel_body(2, 1.5), 1)
    assert follower.accel_mps2 == 1.5
    with pytest.raises(ValueError, match="from vehicle 3, not its leader 1"):
        follower.on_frame(0, ACCEL, accel_body(2, 1e9), 3)  # issue 10: this set the command to 1e9 m/s^2
    with pytest.raises(ValueError, match=r"field 'accel' 1000000000.0 m/s\^2 is outside the vehicle's limits"):
        follower.on_frame(0, ACCEL, accel_body(2, 1e9), 1)
    with pytest.raises(ValueError, match="outside the vehicle's limits"):
        follower.on_frame(0, ACCEL, accel_body(2, -3.0), 1)
    follower.on_frame(0, ACCEL, accel_body(3, 2.0), 1)  # the leader's command to another follower
    follower.on_frame(0, ACCEL, accel_body(3, 2.0), 3)  # another vehicle's frame for someone else: not ours
    assert follower.accel_mps2 == 1.5
    assert follower.rejected == {"accel_not_from_leader": 1, "accel_out_of_limits": 2, "aux_cost_invalid": 0}
    follower.on_frame(0, ACCEL, accel_body(2, 4.0), 1)  # the limit itself is a valid command
    assert follower.accel_mps2 == 4.0


def follower_stack(vehicle=2):
    from pathlib import Path

    from hil.scenario import load
    from node.stack import VehicleStack

    return VehicleStack(load(Path(__file__).resolve().parents[2] / "scenarios" / "hil3.toml").node_config(vehicle))


def platoon_state(k):
    return WorldState(k=k, ids=np.array([1, 2, 3], np.int32), position_m=np.zeros((3, 3)), velocity_mps=np.zeros((3, 3)),
                      speed_mps=np.full(3, 10.0), accel_mps2=np.zeros(3), heading_rad=np.zeros(3),
                      lane=np.zeros(3, np.int32), gap_m=np.array([np.nan, 5.0, 5.0]), front=np.array([-1, 1, 2], np.int32))


BODIES = st.one_of(st.binary(max_size=100),
                   st.sampled_from([7, 17, 18, 19, 31, 79]).flatmap(lambda n: st.binary(min_size=n, max_size=n)))


@pytest.mark.parametrize("vehicle", [1, 2])
def test_a_frame_of_any_kind_sender_and_bytes_is_taken_or_a_value_error(vehicle):
    """Hypothesis over frames (kind, sender, body of any size around the real ones) into the
    application: a frame is taken or rejected with a ValueError the vehicle counts and survives
    (issue 10: struct.error escaped the node's `except ValueError` in 1,141 of 20,000 fuzzed frames)."""
    app = VehicleApp(CONFIG, vehicle, 1)

    @settings(max_examples=2_000, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.sampled_from([PREDICTIVE, ACCEL]), st.sampled_from([1, 2, 3, 7]), BODIES)
    def one(kind, sender, body):
        app.step(app.k + 1, platoon_state(app.k + 1))
        try:
            app.on_frame(app.k, kind, body, sender)
        except ValueError:
            pass
        if not app.is_leader:
            assert app.accel_mps2 is None or -2.94 <= app.accel_mps2 <= 4.0

    app.step(0, platoon_state(0))
    one()


def mutated_blocks(n, seed):
    """n transport blocks as a platoon sends them (ACCEL, status, calibration, confirmation frames
    from the leader or a follower), each with 1-8 random bytes overwritten, truncated or extended."""
    from node.predictive.messages import ConfirmationPacket
    from node.traffic import payload_header

    rng = np.random.default_rng(seed)
    bodies = [accel_frame(2, 1.0, 10, 20), accel_frame(3, -1.0, NO_TIMESTAMP, 20),
              frame(PREDICTIVE, encode(StatusPacket(2, 5, (5.0, 10.0, 0.0)))),
              frame(PREDICTIVE, encode(CalibrationPacket(2, 5, (1, 0, 0, 0, 1, 0), (5.0, 10.0, 0.0)))),
              frame(PREDICTIVE, encode(ConfirmationPacket(2, 5)))]
    for i in range(n):
        data = bytearray(payload_header(int(rng.choice([1, 2, 3])), i, 0) + b"".join(
            bodies[j] for j in rng.integers(len(bodies), size=rng.integers(1, 4))))
        for _ in range(rng.integers(1, 9)):
            data[rng.integers(11, len(data))] = rng.integers(256)  # after the 11-byte header: still ours
        cut = rng.integers(3)
        if cut == 1:
            data = data[:rng.integers(11, len(data) + 1)]
        elif cut == 2:
            data += rng.bytes(rng.integers(1, 20))
        yield bytes(data)


@pytest.mark.parametrize("vehicle", [1, 2])
def test_no_transport_block_crashes_a_vehicle_and_no_command_leaves_the_limits(vehicle, capfd):
    """20,000 mutated real transport blocks into the vehicle's receive path: nothing escapes, the
    rejections are named on stderr, and a follower's command stays None or within its limits."""
    from pathlib import Path

    from hil.scenario import load
    from node.stack import VehicleStack

    stack = VehicleStack(load(Path(__file__).resolve().parents[2] / "scenarios" / "hil3.toml").node_config(vehicle))
    stack.app.step(0, platoon_state(0))
    for data in mutated_blocks(20_000, seed=vehicle):
        stack.deliver_block(0, data)
        if not stack.app.is_leader:
            assert stack.app.accel_mps2 is None or -2.94 <= stack.app.accel_mps2 <= 4.0
    err = capfd.readouterr().err
    assert "dropped a" in err and "Traceback" not in err


# -- the leader's echoed timestamp, lost statuses, the gap ----------------------------------------

def two_vehicle_state(k, gap):
    return state(k, gap, 10.0, 10.0)


def run_pair(config, n_ms, gap_of, lost=lambda k, frames: False):
    """Leader 1 and follower 2 as the process runs them: step(k) builds TX_k, the radio reports what
    went on air (on_sent), RX_{k-1} is delivered in ms k. `lost(k, frames)` drops the follower's
    transmission of ms k on its way to the leader."""
    leader, follower = VehicleApp(config, 1, 1), VehicleApp(config, 2, 1)
    air = {}
    aligned = []
    for k in range(n_ms):
        s = two_vehicle_state(k, gap_of(k))
        sent_l, sent_f = leader.step(k, s), follower.step(k, s)
        leader.on_sent(k, sent_l)
        follower.on_sent(k, sent_f)
        for sender, app, frames in air.pop(k - 1, []):
            for data in frames:
                for kind, body in split_frames(data):
                    app.on_frame(k, kind, body, sender)
        air[k] = [(1, follower, sent_l)] + ([] if lost(k, sent_f) else [(2, leader, sent_f)])
        aligned.append(leader.destination.estimate(2, k) == follower.source.estimate(k))
    return leader, follower, np.array(aligned)


def lose_the_status_of_ms_400(k, frames):
    return k == 400 and any(kind == PREDICTIVE and body[0] == 1 for f in frames for kind, body in split_frames(f))


@pytest.mark.parametrize("repair", [True, False])
def test_a_status_lost_on_its_way_is_repaired_by_a_correction_at_once(repair):
    """The gap steps 12 -> 13 m at 400 ms: the follower's status of ms 400 is lost. The leader's next
    ACCEL (computed at 410, at least 2 ms after the status went on air) still echoes the correction
    of ms 0, so the follower knows (paper Sec. 2) and sends a correction at once: both ends agree again
    within 12 ms. Without the repair they disagree until the next periodic correction (1 s)."""
    config = AppConfig(mode="predictive", leader=1, platoon=(1, 2), cacc=Cacc(10.0, (-2.94, 4.0)),
                       predictive=PredictiveConfig(sensor_noise_std=(0, 0, 0), lms_ridge=100.0,
                                                   repair_lost_status=repair))
    leader, follower, aligned = run_pair(config, 900, lambda k: 12.0 if k < 400 else 13.0, lose_the_status_of_ms_400)
    assert follower.sent["status"] == 1 and aligned[1:400].all() and not aligned[400:410].any()
    if repair:
        assert follower.lost_statuses == 1 and follower.source.repairs == 1 and follower.sent["correction"] == 2
        assert aligned[413:].all()
        assert leader.destination.estimate(2, 899)[0] == pytest.approx(13.0)
        assert leader.last_timestamp[2] == 412  # the ACCEL of 410 heard in 411, the correction made in 412
    else:
        assert follower.lost_statuses == 0 and follower.sent["correction"] == 1
        assert not aligned[400:].any()
        assert leader.destination.estimate(2, 899)[0] == pytest.approx(12.0)


def test_a_delivered_status_is_never_taken_for_lost():
    """Every status delivered one ms after it went on air, the gap changing all the time: the echo
    catches up before any ACCEL computed 2 ms after the status could say otherwise."""
    config = AppConfig(mode="predictive", leader=1, platoon=(1, 2), cacc=Cacc(10.0, (-2.94, 4.0)),
                       predictive=PredictiveConfig(sensor_noise_std=(0, 0, 0)))
    _, follower, aligned = run_pair(config, 3000, lambda k: 10.0 + 0.5 * math.sin(k / 150))
    assert follower.sent["status"] > 20 and follower.lost_statuses == 0 and follower.sent["correction"] == 3


def test_the_leaders_echo_is_set_after_validation_and_never_goes_back():
    leader = VehicleApp(CONFIG, 1, 1)
    leader.step(50, platoon_state(50))
    leader.on_frame(50, PREDICTIVE, encode(StatusPacket(2, 40, (5.0, 10.0, 0.0))), 2)
    assert leader.last_timestamp[2] == 40
    with pytest.raises(ValueError, match="timestamp_ms"):  # stamped after its arrival: rejected
        leader.on_frame(50, PREDICTIVE, encode(StatusPacket(2, 60, (5.0, 10.0, 0.0))), 2)
    assert leader.last_timestamp[2] == 40
    leader.on_frame(50, PREDICTIVE, encode(StatusPacket(2, 30, (5.0, 10.0, 0.0))), 2)  # late and stale
    leader.on_frame(50, PREDICTIVE, encode(CalibrationPacket(2, 45, (1, 0, 0, 0, 1, 0), (5.0, 10.0, 0.0))), 2)
    leader.on_frame(50, PREDICTIVE, encode(StatusPacket(2, 48, (5.0, 10.0, 0.0))), 3)  # relayed by another vehicle
    assert leader.last_timestamp[2] == 40  # a calibration is confirmed on its own, it does not anchor
    leader.on_frame(50, PREDICTIVE, encode(CorrectionPacket(2, 47, (1, 0, 0, 0, 1, 0), (5.0, 10.0, 0.0))), 2)
    assert leader.last_timestamp == {2: 47, 3: NO_TIMESTAMP}


def test_a_missing_gap_holds_the_last_one_instead_of_zero():
    """No vehicle ahead on the lane (a NaN gap, e.g. across an edge boundary): taken as 0 m it made the
    leader's CACC brake hard; the follower holds its last finite gap, and sources nothing before one."""
    follower = VehicleApp(CONFIG, 2, 1)
    assert follower.step(0, state(0, math.nan, 10.0, 10.0)) == [] and follower.log_rows(0) == []
    follower.step(1, state(1, 7.0, 10.0, 10.0))
    follower.step(2, state(2, math.nan, 10.0, 10.0))
    assert follower.source.observed[0] == 7.0 and follower.log_rows(2)[0][2] == 7.0


def test_status_lines_are_a_csv_file_of_the_rows_to_the_micro_unit():
    import csv
    import io

    from node.stack import STATUS_FIELDS, STATUS_HEADER, status_text

    rows = [(7, 2, 5.0000012200000015, 10.0, -0.0123456789, 5.003455841920648, 10.008216181435012, "status;calibration"),
            (7, 3, "", "", "", "", "", ""), (8, 2, 4.9, 9.5, 0.25, "", "", "")]
    parsed = list(csv.DictReader(io.StringIO(STATUS_HEADER + status_text(rows), newline="")))
    assert [tuple(r[f] for f in STATUS_FIELDS) for r in parsed] == [
        ("7", "2", "5.000001", "10.000000", "-0.012346", "5.003456", "10.008216", "status;calibration"),
        ("7", "3", "", "", "", "", "", ""), ("8", "2", "4.900000", "9.500000", "0.250000", "", "", "")]
