"""The platoon application of one vehicle (paper §2-3): leader or follower, predictive or baseline.

- Follower (a source): every 1 ms its true status s = [d, v, a] (gap to the vehicle in front, speed,
  acceleration, from the bridge) goes to the parallel transmitter (node.predictive.Source), whose
  packets go on air; or, in the status-unaware baseline, its observed status goes on air every
  `baseline_interval_ms`. It applies the acceleration the leader last sent it (held until the next).
- Leader (the destination): node.predictive.Destination recovers every follower's status each 1 ms
  (in the baseline it holds the last one received) and answers calibrations with confirmations. Every
  `control_every_ms` it runs the paper's CACC law (eq. "control", node.control.Cacc) down the platoon
  on the recovered statuses and sends each follower its acceleration in a conventional packet carrying
  the last status timestamp it received from that follower (paper Sec. 2, "SDR Implementation": "the
  follower vehicle can determine if the packet is missing according to the timestamp").
- Lost status (`PredictiveConfig.repair_lost_status`): the follower knows the timestamp of the last
  status or correction it sent (its anchor) and, from the radio (`on_sent`), the subframe it went on
  air in; the leader hears RX_s in ms s + 1, so an ACCEL computed in ms s + 2 or later that echoes an
  older timestamp says the anchor was lost, and the follower sends a correction at once (ours: the
  paper says the follower can tell, not what it does then). An anchor never reported on air (dropped
  as stale) counts as lost once an ACCEL computed STALE_FRAME_MS + 2 ms after it echoes an older one.

- SMART (mode "smart", paper Sec. 3 and Algorithm 1, node.smart): as predictive, but a follower's
  check sends when its policy for the current auxiliary cost m says so (node.smart.PolicyBank.at(m));
  the leader is its platoon's supervision node (node.smart.Supervisor): every ms it feeds it its
  followers' recovered gap errors, every PSSCH CRC failure it hears (`on_crc_failure`) and every
  periodic correction that has not arrived CORRECTION_GRACE_MS after its ms; every eval interval it
  adapts m, and m goes out with every batch of ACCEL frames (an AUX_COST frame), so a follower takes it
  within one control period of a change, or the next after a loss.

Frames: one transport block carries any number of frames, each `kind (uint8), length (uint16), body`:
PREDICTIVE (a node.predictive.messages packet), ACCEL (follower id uint16, acceleration float64,
the last status timestamp received from it uint32, 0xFFFFFFFF if none, the ms the leader computed it
uint32) or AUX_COST (SMART's m, float64, for every follower of the sending leader). A follower takes
frames only from its own leader (the transport block's sender field: an integrity check against
other platoons and stray senders, not authentication), and only accelerations within its limits;
`decode_accel` and `decode_aux_cost` reject a malformed body with a ValueError naming the field. A
pure functional core: no sockets; `step` once per ms, `on_sent` for what went on air, then `on_frame`
for what was decoded, then `log_rows`.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from node.control import Cacc
from node.outbox import STALE_FRAME_MS
from node.predictive import Destination, PredictiveConfig, Source, StatusPacket, decode, encode
from node.predictive.messages import CORRECTION, STATUS, ConfirmationPacket, CorrectionPacket
from node.smart import PolicyBank, SmartConfig, Supervisor

PREDICTIVE, ACCEL, AUX_COST = 1, 2, 3
_FRAME = struct.Struct("<BH")
_ACCEL = struct.Struct("<HdII")
_AUX_COST = struct.Struct("<d")
CORRECTION_GRACE_MS = STALE_FRAME_MS + 2  # by then a periodic correction has arrived, or it never will
NO_TIMESTAMP = 0xFFFFFFFF
_KIND_NAMES = {1: "status", 2: "calibration", 3: "confirmation", 4: "correction"}  # by message type byte


@dataclass(frozen=True)
class AppConfig:
    """One vehicle's part in the platoon experiment."""

    mode: str  # "predictive", "smart" (predictive, the send decision SMART's policy) or "baseline" (status-unaware)
    leader: int
    platoon: tuple[int, ...]  # leader first, then the followers in order
    predictive: PredictiveConfig = field(default_factory=PredictiveConfig)
    baseline_interval_ms: int = 10
    control_every_ms: int = 10
    cacc: Cacc | None = None
    accel_limits_mps2: tuple[float, float] = (-2.94, 4.0)  # a follower obeys no command outside them
    smart: SmartConfig = field(default_factory=SmartConfig)  # mode "smart": policies, Algorithm 1

    def __post_init__(self) -> None:
        if self.mode not in ("predictive", "smart", "baseline"):
            raise ValueError(f"mode: must be 'predictive', 'smart' or 'baseline', got {self.mode!r}")
        if not 1 <= self.baseline_interval_ms <= 1000:
            raise ValueError("baseline_interval_ms: must be in 1..1000")
        if not 1 <= self.control_every_ms <= 1000:
            raise ValueError("control_every_ms: must be in 1..1000")
        if not self.platoon or self.platoon[0] != self.leader:
            raise ValueError(f"leader: must be the platoon's first vehicle {self.platoon}")
        low, high = self.accel_limits_mps2
        if not (math.isfinite(low) and math.isfinite(high) and low < 0 < high):
            raise ValueError(f"accel_limits_mps2: must be finite [low, high] with low < 0 < high, got "
                             f"{self.accel_limits_mps2!r}")


class LostStatusWatch:
    """A follower's side of the lost-status repair of one source (module docstring, "Lost status"):
    its anchor, the last status or correction it produced, with the frame that carries it and the
    subframe the radio put that frame on air in; the leader's echo of the last timestamp it received
    then tells whether the anchor got through. The platoon application keeps one per follower, the UAV
    formation one per axis (node.formation)."""

    __slots__ = ("anchor",)

    def __init__(self) -> None:
        self.anchor: list | None = None  # [timestamp, frame, on-air subframe or None]

    def produced(self, k: int, packets: list[bytes], frames: list[bytes]) -> None:
        """The source's packets of ms k and the frames carrying them: a status or correction anchors."""
        for p, f in zip(packets, frames):
            if p[0] in (STATUS, CORRECTION):
                self.anchor = [k, f, None]

    def on_sent(self, k: int, frames) -> None:
        anchor = self.anchor
        if anchor is not None and anchor[2] is None and anchor[1] in frames:
            anchor[2] = k

    def lost(self, echo: int, made: int) -> bool:
        """The leader's command of ms `made` echoes `echo`: True once it shows the anchor lost (the leader
        hears RX_s in ms s + 1, so a command of ms s + 2 or later should echo it; an anchor never on
        air counts from STALE_FRAME_MS + 2 after it); then the anchor is forgotten, as when it arrived."""
        anchor = self.anchor
        if anchor is None:
            return False
        t, _, on_air = anchor
        if echo != NO_TIMESTAMP and echo >= t:
            self.anchor = None  # the leader has it
            return False
        if made >= (on_air + 2 if on_air is not None else t + STALE_FRAME_MS + 2):
            self.anchor = None
            return True
        return False


def frame(kind: int, body: bytes) -> bytes:
    return _FRAME.pack(kind, len(body)) + body


def accel_frame(follower: int, accel_mps2: float, echo_ms: int, made_ms: int) -> bytes:
    """An ACCEL frame: the leader's command to `follower`, echoing its last status timestamp."""
    return frame(ACCEL, _ACCEL.pack(follower, accel_mps2, echo_ms, made_ms))


def decode_accel(body: bytes) -> tuple[int, float, int, int]:
    """(follower, acceleration m/s^2, echoed timestamp or NO_TIMESTAMP, ms computed) of an ACCEL body;
    ValueError naming the field if it is malformed."""
    if len(body) != _ACCEL.size:
        raise ValueError(f"acceleration frame: field 'length' is {len(body)} bytes, an acceleration frame has "
                         f"{_ACCEL.size}")
    follower, accel, echo, made = _ACCEL.unpack(body)
    if not math.isfinite(accel):
        raise ValueError(f"acceleration frame for vehicle {follower}: field 'accel' is not finite ({accel!r})")
    return follower, accel, echo, made


def decode_aux_cost(body: bytes) -> float:
    """SMART's auxiliary cost m of an AUX_COST body; ValueError naming the field if it is malformed."""
    if len(body) != _AUX_COST.size:
        raise ValueError(f"auxiliary-cost frame: field 'length' is {len(body)} bytes, it has {_AUX_COST.size}")
    (m,) = _AUX_COST.unpack(body)
    if not (math.isfinite(m) and m >= 0):
        raise ValueError(f"auxiliary-cost frame: field 'm' is not a finite number >= 0 ({m!r})")
    return m


FRAME_KINDS = (PREDICTIVE, ACCEL, AUX_COST)


def split_frames(data: bytes, kinds: tuple[int, ...] = FRAME_KINDS) -> list[tuple[int, bytes]]:
    """The (kind, body) frames of a transport block's application part, each of one of `kinds` (the
    platoon's; node.formation passes the UAV formation's); ValueError if malformed."""
    frames, i = [], 0
    while i + _FRAME.size <= len(data):
        kind, length = _FRAME.unpack_from(data, i)
        if kind == 0:  # zero padding up to the TBS
            break
        if kind not in kinds or i + _FRAME.size + length > len(data):
            raise ValueError(f"frame at byte {i}: field 'kind' {kind} or 'length' {length} is invalid")
        frames.append((kind, data[i + _FRAME.size:i + _FRAME.size + length]))
        i += _FRAME.size + length
    return frames


class VehicleApp:
    """Leader or follower logic of one vehicle; `role` follows from AppConfig.leader."""

    split_frames = staticmethod(split_frames)  # a transport block's frames, of the platoon's kinds

    def __init__(self, config: AppConfig, vehicle_id: int, seed: int):
        self.config = config
        self.vehicle_id = vehicle_id
        self.is_leader = vehicle_id == config.leader
        self.k: int | None = None
        self.accel_mps2: float | None = None  # the follower's last commanded acceleration
        self.first_command_ms: int | None = None  # the ms the follower first heard its leader's command
        self.sent = {"status": 0, "calibration": 0, "correction": 0, "confirmation": 0, "accel": 0}
        self.rejected = {"accel_not_from_leader": 0, "accel_out_of_limits": 0, "aux_cost_invalid": 0}
        self.lost_statuses = 0  # anchors the leader's echo showed lost (each repaired by a correction)
        smart = config.mode == "smart"
        self.supervisor = self.policies = self._decide = None
        self.m = config.smart.start_m if smart else None  # SMART's auxiliary cost: the leader's, as last heard
        if self.is_leader:
            self.destination = Destination(config.predictive)
            self.last_timestamp = {f: NO_TIMESTAMP for f in config.platoon[1:]}
            if smart:
                self.supervisor = Supervisor(config.smart)
                self._last_correction = {f: -1 for f in config.platoon[1:]}
        else:
            self.source = Source(config.predictive, vehicle_id, seed)
            if smart:
                self.policies = PolicyBank.load(config.smart.policy_dir, config.smart.grid)
                self._decide = self.policies.at(self.m).decide
            self._baseline_rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(vehicle_id, 41)))
        self._true = None
        self._gap_m: float | None = None  # the last finite gap (held while there is no vehicle ahead)
        self._watch = LostStatusWatch()
        self.kinds_sent: list[str] = []  # what the follower's last step produced, for the status log

    def step(self, k: int, state) -> list[bytes]:
        """Frames to send for ms k, given the bridge's state_k (sourcing the true status)."""
        self.k = k
        me = state.index(self.vehicle_id)
        if not self.is_leader:
            return self._source_step(k, state, me)
        out = [frame(PREDICTIVE, p) for p in self.destination.step(k)]
        self.sent["confirmation"] += len(out)
        if self.supervisor is not None:
            self._supervise(k)
        if k % self.config.control_every_ms == 0 and self.config.cacc is not None:
            out += self._control(k, state, me)
            if self.supervisor is not None:
                out.append(frame(AUX_COST, _AUX_COST.pack(self.m)))
        return out

    def _supervise(self, k: int) -> None:
        """The supervision node's ms k (Algorithm 1): gap errors, overdue corrections, the interval's end."""
        supervisor, desired = self.supervisor, self.config.cacc.desired_gap_m
        for follower in self.config.platoon[1:]:
            estimate = self.destination.estimate(follower, k)
            if estimate is not None:
                supervisor.gap_error(estimate[0] - desired)
        cfg = self.config.predictive
        due = k - CORRECTION_GRACE_MS
        if cfg.corrections and due > 0 and due % cfg.t_correction_ms == 0:
            supervisor.collision(sum(1 for last in self._last_correction.values() if last < due))
        if supervisor.due(k):
            self.m = supervisor.end_interval(k)

    def on_crc_failure(self, k: int) -> None:
        """A PSSCH CRC failure heard in ms k (an SCI decoded, its data not): a collision the supervision
        node can see (node.smart.supervision)."""
        if self.supervisor is not None:
            self.supervisor.collision()

    def _source_step(self, k: int, state, me: int) -> list[bytes]:
        """The follower's status of ms k to its source (or the baseline's timer). A gap that is not a
        number (no vehicle ahead on the lane, e.g. across an edge boundary) holds the last finite one:
        taken as 0 m it would make the leader's CACC brake; before any finite gap nothing is sourced."""
        d = float(state.gap_m[me])
        if math.isfinite(d):
            self._gap_m = d
        elif self._gap_m is None:
            self.kinds_sent = []
            return []
        status = (self._gap_m, float(state.speed_mps[me]), float(state.accel_mps2[me]))
        self._true = status
        if self.config.mode != "baseline":
            packets = self.source.step(k, status, self._decide)
        else:
            packets = []
            if k % self.config.baseline_interval_ms == 0:
                noise = self._baseline_rng.standard_normal(3) * np.array(self.config.predictive.sensor_noise_std)
                packets = [encode(StatusPacket(self.vehicle_id, k, tuple(float(x) for x in np.add(status, noise))))]
        self.kinds_sent = [_KIND_NAMES[p[0]] for p in packets]
        for kind in self.kinds_sent:
            self.sent[kind] += 1
        frames = [frame(PREDICTIVE, p) for p in packets]
        self._watch.produced(k, packets, frames)
        return frames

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
            frames.append(accel_frame(follower, a, self.last_timestamp[follower], k))
            self.sent["accel"] += 1
            front_v, front_a = v, a
        return frames

    def on_sent(self, k: int, frames) -> None:
        """The radio put these frames on air in subframe k (node.outbox: each frame goes once)."""
        self._watch.on_sent(k, frames)

    def on_frame(self, k: int, kind: int, body: bytes, sender: int) -> None:
        """A frame decoded in ms k (after step(k)), from vehicle `sender` (the transport block's header).
        ValueError names what was wrong with a frame it rejects; the state is left as it was."""
        if self.is_leader:
            if kind != PREDICTIVE:
                return
            packet = decode(body)
            vehicle = packet.vehicle
            if (isinstance(packet, ConfirmationPacket) or vehicle not in self.last_timestamp
                    or sender != vehicle):
                return  # another destination's confirmation, another platoon's or a relayed status
            self.destination.on_packet(k, body)  # raises ValueError before anything is recorded
            if self.supervisor is not None and isinstance(packet, CorrectionPacket):
                self._last_correction[vehicle] = max(self._last_correction[vehicle], packet.timestamp_ms)
            if isinstance(packet, (StatusPacket, CorrectionPacket)):
                last = self.last_timestamp[vehicle]
                if last == NO_TIMESTAMP or packet.timestamp_ms > last:
                    self.last_timestamp[vehicle] = packet.timestamp_ms
            return
        if sender != self.config.leader:
            if kind == ACCEL and decode_accel(body)[0] == self.vehicle_id:
                self.rejected["accel_not_from_leader"] += 1
                raise ValueError(f"acceleration frame for vehicle {self.vehicle_id} from vehicle {sender}, "
                                 f"not its leader {self.config.leader}: ignored")
            return
        if kind == PREDICTIVE:
            if self.config.mode != "baseline":
                self.source.on_packet(k, body)
            return
        if kind == AUX_COST:
            if self.policies is not None:
                try:
                    self.m = decode_aux_cost(body)
                except ValueError:
                    self.rejected["aux_cost_invalid"] += 1
                    raise
                self._decide = self.policies.at(self.m).decide
            return
        follower, accel, echo, made = decode_accel(body)
        if follower != self.vehicle_id:
            return
        low, high = self.config.accel_limits_mps2
        if not low <= accel <= high:
            self.rejected["accel_out_of_limits"] += 1
            raise ValueError(f"acceleration frame for vehicle {follower}: field 'accel' {accel!r} m/s^2 is "
                             f"outside the vehicle's limits [{low}, {high}]")
        self.accel_mps2 = accel
        if self.first_command_ms is None:
            self.first_command_ms = k
        if self.config.mode != "baseline" and self.config.predictive.repair_lost_status and self._watch.lost(echo, made):
            self.lost_statuses += 1
            self.source.repair()

    def log_rows(self, k: int) -> list[tuple]:
        """(k, vehicle, d, v, a, d_hat, v_hat, sent) rows for ms k: a follower logs its true status, the
        estimate it believes the leader holds and the packets it produced; the leader logs what it
        recovered of each follower. A follower logs nothing before its first finite gap."""
        if self.is_leader:
            rows = []
            for f in self.config.platoon[1:]:
                e = self.destination.estimate(f, k)
                rows.append((k, f, "", "", "", *(("", "") if e is None else (e[0], e[1])), ""))
            return rows
        if self._true is None:
            return []
        d, v, a = self._true
        e = self.source.estimate(k) if self.config.mode != "baseline" else None
        return [(k, self.vehicle_id, d, v, a, *(("", "") if e is None else (e[0], e[1])), ";".join(self.kinds_sent))]
