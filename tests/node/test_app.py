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
