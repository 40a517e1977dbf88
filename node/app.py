"""The platoon application of one vehicle (paper §2-3): leader or follower, predictive or baseline.

- Follower (a source): every 1 ms its true status s = [d, v, a] (gap to the vehicle in front, speed,
  acceleration, from the bridge) goes to the parallel transmitter (node.predictive.Source), whose
  packets go on air; or, in the status-unaware baseline, its observed status goes on air every
  `baseline_interval_ms`. It applies the acceleration the leader last sent it (held until the next).
- Leader (the destination): node.predictive.Destination recovers every follower's status each 1 ms
  (in the baseline it holds the last one received) and answers calibrations with confirmations. Every
  `control_every_ms` it runs the paper's CACC law (eq. "control", node.control.Cacc) down the platoon
  on the recovered statuses and sends each follower its acceleration in a conventional packet carrying
  the last status timestamp it received from that follower.

Frames: one transport block carries any number of frames, each `kind (uint8), length (uint16), body`:
PREDICTIVE (a node.predictive.messages packet) or ACCEL (follower id uint16, acceleration float64,
the last status timestamp received from it uint32, -1 if none as 0xFFFFFFFF). A pure functional core:
no sockets; `step` once per ms, then `on_frame` for what was decoded, then `log_rows`.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from node.control import Cacc
from node.predictive import Destination, PredictiveConfig, Source, StatusPacket, decode, encode
from node.predictive.messages import ConfirmationPacket

PREDICTIVE, ACCEL = 1, 2
_FRAME = struct.Struct("<BH")
_ACCEL = struct.Struct("<HdI")
NO_TIMESTAMP = 0xFFFFFFFF
_KIND_NAMES = {1: "status", 2: "calibration", 3: "confirmation", 4: "correction"}  # by message type byte


@dataclass(frozen=True)
class AppConfig:
    """One vehicle's part in the platoon experiment."""

    mode: str  # "predictive" or "baseline" (status-unaware, fixed interval)
    leader: int
    platoon: tuple[int, ...]  # leader first, then the followers in order
    predictive: PredictiveConfig = field(default_factory=PredictiveConfig)
    baseline_interval_ms: int = 10
    control_every_ms: int = 10
    cacc: Cacc | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("predictive", "baseline"):
            raise ValueError(f"mode: must be 'predictive' or 'baseline', got {self.mode!r}")
        if not 1 <= self.baseline_interval_ms <= 1000:
            raise ValueError("baseline_interval_ms: must be in 1..1000")
        if not 1 <= self.control_every_ms <= 1000:
            raise ValueError("control_every_ms: must be in 1..1000")
        if not self.platoon or self.platoon[0] != self.leader:
            raise ValueError(f"leader: must be the platoon's first vehicle {self.platoon}")


def frame(kind: int, body: bytes) -> bytes:
    return _FRAME.pack(kind, len(body)) + body


def split_frames(data: bytes) -> list[tuple[int, bytes]]:
    """The (kind, body) frames of a transport block's application part; ValueError if malformed."""
    frames, i = [], 0
    while i + _FRAME.size <= len(data):
        kind, length = _FRAME.unpack_from(data, i)
        if kind == 0:  # zero padding up to the TBS
            break
        if kind not in (PREDICTIVE, ACCEL) or i + _FRAME.size + length > len(data):
            raise ValueError(f"frame at byte {i}: field 'kind' {kind} or 'length' {length} is invalid")
        frames.append((kind, data[i + _FRAME.size:i + _FRAME.size + length]))
        i += _FRAME.size + length
    return frames


class VehicleApp:
    """Leader or follower logic of one vehicle; `role` follows from AppConfig.leader."""

    def __init__(self, config: AppConfig, vehicle_id: int, seed: int):
        self.config = config
        self.vehicle_id = vehicle_id
        self.is_leader = vehicle_id == config.leader
        self.k: int | None = None
        self.accel_mps2: float | None = None  # the follower's last commanded acceleration
        self.sent = {"status": 0, "calibration": 0, "correction": 0, "confirmation": 0, "accel": 0}
        if self.is_leader:
            self.destination = Destination(config.predictive)
            self.last_timestamp = {f: NO_TIMESTAMP for f in config.platoon[1:]}
        else:
            self.source = Source(config.predictive, vehicle_id, seed)
            self._baseline_rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(vehicle_id, 41)))
        self._true = None
        self.kinds_sent: list[str] = []  # what the follower's last step produced, for the status log

    def step(self, k: int, state) -> list[bytes]:
        """Frames to send for ms k, given the bridge's state_k (sourcing the true status)."""
        self.k = k
        me = state.index(self.vehicle_id)
        if not self.is_leader:
            d = float(state.gap_m[me])
            status = (d if math.isfinite(d) else 0.0, float(state.speed_mps[me]), float(state.accel_mps2[me]))
            self._true = status
            if self.config.mode == "predictive":
                packets = self.source.step(k, status)
            else:
                packets = []
                if k % self.config.baseline_interval_ms == 0:
                    noise = self._baseline_rng.standard_normal(3) * np.array(self.config.predictive.sensor_noise_std)
                    packets = [encode(StatusPacket(self.vehicle_id, k, tuple(float(x) for x in np.add(status, noise))))]
            self.kinds_sent = [_KIND_NAMES[p[0]] for p in packets]
            for kind in self.kinds_sent:
                self.sent[kind] += 1
            return [frame(PREDICTIVE, p) for p in packets]
        out = [frame(PREDICTIVE, p) for p in self.destination.step(k)]
        self.sent["confirmation"] += len(out)
        if k % self.config.control_every_ms == 0 and self.config.cacc is not None:
            out += self._control(k, state, me)
        return out

    def _control(self, k: int, state, me: int) -> list[bytes]:
        """eq. "control" down the platoon on the recovered statuses; one ACCEL frame per follower."""
        cacc = self.config.cacc
        leader_v, leader_a = float(state.speed_mps[me]), float(state.accel_mps2[me])
        front_v, front_a = leader_v, leader_a
        frames = []
        for follower in self.config.platoon[1:]:
            estimate = self.destination.estimate(follower, k)
            if estimate is None:
                break  # nothing heard yet: it and those behind it keep their acceleration
            d, v = estimate[0], estimate[1]
            a = cacc.accel(d, v, front_v, leader_v, front_a, leader_a)
            frames.append(frame(ACCEL, _ACCEL.pack(follower, a, self.last_timestamp[follower])))
            self.sent["accel"] += 1
            front_v, front_a = v, a
        return frames

    def on_frame(self, k: int, kind: int, body: bytes) -> None:
        """A frame decoded in ms k (after step(k))."""
        if kind == PREDICTIVE:
            if self.is_leader:
                packet = decode(body)
                if packet.vehicle in self.last_timestamp and not isinstance(packet, ConfirmationPacket):
                    self.last_timestamp[packet.vehicle] = packet.timestamp_ms
                    self.destination.on_packet(k, body)
            elif self.config.mode == "predictive":
                self.source.on_packet(k, body)
        elif kind == ACCEL and not self.is_leader:
            follower, accel, _ = _ACCEL.unpack(body)
            if follower == self.vehicle_id and math.isfinite(accel):
                self.accel_mps2 = accel

    def log_rows(self, k: int) -> list[tuple]:
        """(k, vehicle, d, v, a, d_hat, v_hat, sent) rows for ms k: a follower logs its true status, the
        estimate it believes the leader holds and the packets it produced; the leader logs what it
        recovered of each follower."""
        if self.is_leader:
            rows = []
            for f in self.config.platoon[1:]:
                e = self.destination.estimate(f, k)
                rows.append((k, f, "", "", "", *(("", "") if e is None else (e[0], e[1])), ""))
            return rows
        d, v, a = self._true
        e = self.source.estimate(k) if self.config.mode == "predictive" else None
        return [(k, self.vehicle_id, d, v, a, *(("", "") if e is None else (e[0], e[1])), ";".join(self.kinds_sent))]

