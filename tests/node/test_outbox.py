"""The application's frames through the outbox and the real Mode 4 MAC: confirmation repeats in
transmissions of their own, leftovers that go without waiting for a new frame, staleness."""
import collections
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hil.scenario import load
from node.app import PREDICTIVE, split_frames
from node.mac import MacConfig, SpsMac
from node.outbox import Outbox
from node.predictive import CalibrationPacket, StatusPacket, decode, encode
from node.predictive.messages import ConfirmationPacket
from node.stack import VehicleStack
from node.traffic import HEADER_BYTES
from sumo_bridge.protocol import WorldState

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def platoon_state(k):
    return WorldState(k=k, ids=np.array([1, 2, 3], np.int32), position_m=np.zeros((3, 3)), velocity_mps=np.zeros((3, 3)),
                      speed_mps=np.full(3, 10.0), accel_mps2=np.zeros(3), heading_rad=np.zeros(3),
                      lane=np.zeros(3, np.int32), gap_m=np.array([np.nan, 5.0, 5.0]), front=np.array([-1, 1, 2], np.int32))


HIL3_LEADER = load(SCENARIOS / "hil3.toml").node_config(1)


def confirmations_per_transmission(seed: int) -> list[int]:
    """The leader of hil3.toml (ACCEL to two followers every 10 ms, T2 = 20, its real MAC and outbox):
    a calibration arrives at a random ms; how many of its three confirmation repeats each
    transmission carried."""
    stack = VehicleStack(dataclasses.replace(HIL3_LEADER, seed=seed))
    app = stack.app
    k_c = 200 + int(np.random.default_rng(seed).integers(100))
    copies = []
    for k in range(k_c + 60):
        packet, _ = stack._app_packet(k, platoon_state(k))
        if packet is not None:
            frames = split_frames(packet.payload[HEADER_BYTES:])
            n = sum(kind == PREDICTIVE and isinstance(decode(body), ConfirmationPacket) for kind, body in frames)
            if n:
                copies.append(n)
        if k == 5:  # both followers heard once, so the leader runs its CACC and sends ACCEL every 10 ms
            for follower in (2, 3):
                app.on_frame(k, PREDICTIVE, encode(StatusPacket(follower, 5, (5.0, 10.0, 0.0))), follower)
        if k == k_c:
            app.on_frame(k, PREDICTIVE, encode(CalibrationPacket(2, k - 1, (1, 0, 0, 0, 1, 1e-3), (5.0, 10.0, 0.0))), 2)
    return copies


def test_each_confirmation_repeat_goes_in_its_own_transmission():
    """Issue 10: the three repeats are made for ms k+1..k+3 and the MAC grants one subframe within T2:
    packed together they left in one transmission 171 of 200 times (here 180), so one lost subframe
    lost all three. Each must go in its own transmission, i.e. its own subframe."""
    outcomes = collections.Counter(tuple(confirmations_per_transmission(seed)) for seed in range(1, 201))
    assert outcomes == {(1, 1, 1): 200}


def frames_of(n, size, tag=0):
    return [bytes([tag, i]) + bytes(size - 2) for i in range(n)]


def test_leftovers_after_a_full_transport_block_go_without_a_new_frame():
    mac = SpsMac(MacConfig(rri_ms=100, t2=20), 2, 1)
    outbox = Outbox(capacity_bytes=100, name="test")
    sent = []
    for k in range(200):
        made = frames_of(5, 40) if k == 0 else []  # 200 bytes: three transport blocks of at most 100
        transmission, grant = outbox.take(k, made, mac)
        if transmission is not None:
            sent.append((k, transmission.frames))
    assert [len(frames) for _, frames in sent] == [2, 2, 1]
    assert [f for _, frames in sent for f in frames] == frames_of(5, 40)  # in order, each once
    assert sent[-1][0] <= 3 * 20  # each within T2 of the previous
    assert outbox.transmissions == 3 and outbox.frames == 5 and len(outbox) == 0


def test_repeats_wait_but_other_frames_join_the_block():
    mac = SpsMac(MacConfig(rri_ms=100, t2=20), 2, 1)
    outbox = Outbox(capacity_bytes=1000)
    repeat, other = b"\x01confirmation", b"\x02accel"
    sent = []
    for k in range(100):
        transmission, _ = outbox.take(k, [repeat, repeat, repeat, other] if k == 0 else [], mac)
        if transmission is not None:
            sent.append((k, transmission.frames))
    assert [frames for _, frames in sent] == [(repeat, other), (repeat,), (repeat,)]
    assert len({k for k, _ in sent}) == 3


def test_a_frame_not_granted_within_the_stale_limit_is_dropped_and_counted():
    class NoGrant:
        def grant(self, k, size=None):
            return None

    outbox = Outbox(capacity_bytes=100, stale_ms=50)
    outbox.take(0, [b"x" * 10], NoGrant())
    for k in range(1, 50):
        outbox.take(k, [], NoGrant())
    assert len(outbox) == 1 and outbox.dropped_stale == 0
    outbox.take(50, [], NoGrant())
    assert len(outbox) == 0 and outbox.dropped_stale == 1


def test_a_frame_larger_than_the_transport_block_is_dropped_and_counted(capsys):
    mac = SpsMac(MacConfig(rri_ms=100, t2=20), 2, 1)
    outbox = Outbox(capacity_bytes=10, name="vehicle 9")
    sent = [outbox.take(k, [b"y" * 11, b"z" * 5] if k == 0 else [], mac)[0] for k in range(60)]
    assert [t.frames for t in sent if t is not None] == [(b"z" * 5,)]  # the small one still goes
    assert outbox.dropped_too_large == 1
    assert "vehicle 9: dropped a 11-byte frame larger than the 10-byte transport block" in capsys.readouterr().err


@pytest.mark.parametrize("latency_ms", [0, 5])
def test_frames_wait_the_processing_latency(latency_ms):
    mac = SpsMac(MacConfig(rri_ms=100, t2=20), 2, 3)
    outbox = Outbox(capacity_bytes=100, latency_ms=latency_ms)
    ks = [k for k in range(40) if outbox.take(k, [b"f"] if k == 0 else [], mac)[0] is not None]
    assert len(ks) == 1 and latency_ms + 1 <= ks[0] <= latency_ms + 20
