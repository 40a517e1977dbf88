"""The UAV formation application of one UAV (paper §5, "Case Study: Multi UAV Formation Flight"): the
leader or a follower, parallel communications (predictive) or the status-unaware baseline, in the
SUMO-free 3-D kinematic world (sumo_bridge.kinematics).

- Status (paper §5, "Parallel Communications Implementation": "it is the absolute coordinates rather
  than the distance. As there is three axes, two more models are added"): per axis x, y, z the UAV's
  absolute position p, velocity v and acceleration a, s = (p, v, a), so each follower runs three
  node.predictive.Source (one model, one threshold test |p - p_hat| + |v - v_hat| > delta, one
  calibration cycle per axis) and the leader three node.predictive.Destination (one per axis, each
  holding a Track per follower). Their logic is not copied: this module only routes packets by axis.
  The acceleration a is the one the world applied over the last 1 ms step, (v_k - v_{k-1}) / 1 ms
  (exact: the world holds the acceleration constant over a step), 0 at k = 0.
- Leader (the destination): every `control_every_ms` the formation controller (`FormationControl`)
  computes each follower's 3-axis acceleration from the follower's recovered position and velocity
  per axis, the leader's own true state and the follower's formation offset, and sends it in an ACCEL3
  frame; a follower applies the last one it got (held, as the platoon's followers do).
- Baseline (status-unaware): every `baseline_interval_ms` each follower sends its observed status of
  every axis (with the sources' sensor noise) as three status packets; the leader's Destinations hold
  the last one (no model: both ends start from node.predictive's HOLD_MODEL and no calibration is sent).

Keying by axis. node.predictive's packets carry a vehicle id (uint16) and nothing else that could
name a stream. We frame them: a PREDICTIVE_AXIS frame (kind 5) is one axis byte (0 x, 1 y, 2 z)
followed by the unchanged predictive packet of that axis's Source or Destination, whose vehicle field
is the UAV's real id. Chosen over a derived stream id (e.g. 4 * vehicle + axis in the packet's vehicle
field) because the packets, their decoder and node.predictive stay exactly as the platoon uses them,
the vehicle field keeps meaning the vehicle (so the sender check, the logs and the summaries need no
decoding of ids), the id space is not cut to a quarter, and it costs one byte per message. The
confirmations travel the same way, so each reaches the Source of its axis.

Frames (node.app's `kind (uint8), length (uint16), body`; kinds 1 and 2 are node.app's platoon frames,
kind 3 is reserved for another feature):
    ACCEL3           4  follower id uint16, acceleration x, y, z float64, per axis the last status
                        timestamp received from it uint32 (0xFFFFFFFF if none), the ms the leader
                        computed it uint32
    PREDICTIVE_AXIS  5  axis uint8, then a node.predictive.messages packet
A follower takes frames only from its own leader (the transport block's sender field) and only
commands within its limits on every axis; malformed frames raise ValueError naming the field.

Status log (status-<id>.csv, node.stack's format unchanged: k, vehicle, d_m, v_mps, a_mps2, d_hat_m,
v_hat_mps, sent): three rows per UAV per ms, in axis order x, y, z, with d_m the axis's position p (m),
v_mps, a_mps2 its velocity and acceleration, d_hat_m / v_hat_mps the estimate (a follower: what its
Source holds as the leader's estimate, its belief; the leader: its Destination's recovered status of
that follower), `sent` the kinds that axis's Source produced in that ms. `read_formation_status` in
hil.results reads it back and checks the triples.

Joining (ours, the paper says nothing of it): the leader commands a follower once it has heard it on
every axis, so a follower without a command has not been heard; until its first command it sends a
correction on every axis every REJOIN_EVERY_MS (Source.repair). Without it, two UAVs whose first
semi-persistent selections coincide (every UAV selects in the same ms at the start) and which then
send only their calibrations and corrections (~2 per second: a UAV at rest never trips the threshold)
keep colliding for their whole reselection counter (25-75 transmissions at RRI 10 ms, node.mac: 36.321
counts transmissions, not time), i.e. for the whole run: measured, 2 of 9 followers never commanded.

Lost status (PredictiveConfig.repair_lost_status, as node.app's platoon): the leader's command echoes,
per axis, the last status timestamp it received from the follower, and a follower whose last status
or correction on an axis the echo shows lost sends a correction on that axis at once (one
node.app.LostStatusWatch per axis). Without it a lost status leaves the two ends apart until the next
periodic correction, up to 1 s, and the leader steers on its wrong estimate (measured: a 1 m error in
x, a 2.2 m excursion of the formation).

Simplifications (README, "Simplifications and deviations"): the formation controller runs on the leader's
true state (it senses its own coordinates, paper §5) and its acceleration over the last ms; a
follower that has not been heard on every axis gets no command (it keeps its last, initially zero).

A pure functional core, the same per-ms contract as node.app.VehicleApp: `step` once per ms,
`on_sent`, then `on_frame` for what was decoded, then `log_rows`.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from node.app import NO_TIMESTAMP, LostStatusWatch, frame
from node.app import split_frames as app_split_frames
from node.predictive import Destination, PredictiveConfig, Source, StatusPacket, decode, encode
from node.predictive.messages import ConfirmationPacket, CorrectionPacket

ACCEL3, PREDICTIVE_AXIS = 4, 5
FRAME_KINDS = (ACCEL3, PREDICTIVE_AXIS)
AXES = ("x", "y", "z")
STEP_S = 1e-3
_ACCEL3 = struct.Struct("<H3d3II")
REJOIN_EVERY_MS = 50  # a follower its leader has not commanded yet sends a correction per axis this often
_KIND_NAMES = {1: "status", 2: "calibration", 3: "confirmation", 4: "correction"}  # by message type byte


@dataclass(frozen=True)
class FormationControl:
    """The leader-side formation law of one axis, for each follower n (paper §5: "each UAV a desired
    distance away from its leader in each dimension"; the law is ours, the paper gives none):

        u_n = a_L + k_p (p_L + o_n - p_n) + k_d (v_L - v_n),   clipped to the limits per axis,

    with p_n, v_n the follower's recovered position and velocity, p_L, v_L, a_L the leader's and o_n
    the formation offset. For a double-integrator follower (p_n'' = u_n) the formation error
    e = p_L + o_n - p_n obeys e'' + k_d e' + k_p e = 0 (the feed-forward a_L cancels the leader's
    motion), stable for any k_p, k_d > 0. The defaults k_p = 4 s^-2, k_d = 4 s^-1 put both poles at
    s = -2 rad/s (critically damped: no overshoot; settling ~2.3 s), far below the 10 ms control
    period's Nyquist rate (314 rad/s) and slow enough that the ~10-20 ms of command latency of a
    10 ms reservation interval costs ~2-4 % of phase at 2 rad/s. With k_p = k_d the impulse response
    of 1 / (s^2 + k_d s + k_p) is positive with integral 1 / k_p, so an estimate error of
    |dp| + |dv| <= delta (the threshold test) moves the UAV at most delta off its offset."""

    position_gain: float = 4.0  # k_p, 1/s^2
    velocity_gain: float = 4.0  # k_d, 1/s
    accel_limits_mps2: tuple[float, float] = (-4.0, 4.0)

    def accel(self, position_m, velocity_mps, leader_position_m, leader_velocity_mps, leader_accel_mps2,
              offset_m) -> tuple[float, float, float]:
        """u (m/s^2, per axis) of one follower from 3-vectors (recovered follower, leader, offset)."""
        low, high = self.accel_limits_mps2
        out = []
        for i in range(3):
            u = (leader_accel_mps2[i] + self.position_gain * (leader_position_m[i] + offset_m[i] - position_m[i])
                 + self.velocity_gain * (leader_velocity_mps[i] - velocity_mps[i]))
            out.append(min(max(u, low), high))
        return tuple(out)


@dataclass(frozen=True)
class FormationConfig:
    """One UAV's part in the formation experiment (paper §5); ValueError naming the field if impossible."""

    mode: str  # "predictive" or "baseline" (status-unaware, fixed interval)
    leader: int
    formation: tuple[int, ...]  # leader first, then the followers
    offsets_m: tuple[tuple[float, float, float], ...]  # one per follower: its desired position - the leader's
    predictive: PredictiveConfig = field(default_factory=PredictiveConfig)
    baseline_interval_ms: int = 40
    control_every_ms: int = 10
    control: FormationControl = field(default_factory=FormationControl)

    def __post_init__(self) -> None:
        if self.mode not in ("predictive", "baseline"):
            raise ValueError(f"mode: must be 'predictive' or 'baseline', got {self.mode!r}")
        if not self.formation or self.formation[0] != self.leader:
            raise ValueError(f"leader: must be the formation's first vehicle {self.formation}")
        if len(set(self.formation)) != len(self.formation):
            raise ValueError(f"formation: a vehicle appears twice in {self.formation}")
        if len(self.offsets_m) != len(self.formation) - 1:
            raise ValueError(f"offsets_m: needs one [dx, dy, dz] per follower ({len(self.formation) - 1}), "
                             f"got {len(self.offsets_m)}")
        for i, offset in enumerate(self.offsets_m):
            if len(offset) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in offset):
                raise ValueError(f"offsets_m[{i}]: must be 3 finite numbers [dx, dy, dz] (m), got {offset!r}")
        if not 1 <= self.baseline_interval_ms <= 1000:
            raise ValueError("baseline_interval_ms: must be in 1..1000")
        if not 1 <= self.control_every_ms <= 1000:
            raise ValueError("control_every_ms: must be in 1..1000")
        c = self.control
        low, high = c.accel_limits_mps2
        if not (math.isfinite(low) and math.isfinite(high) and low < 0 < high and low == -high):
            raise ValueError(f"accel_limits_mps2: a UAV's limits must be symmetric [-a, a] with a > 0 (a point "
                             f"mass has no preferred direction on an axis; paper §5: [-4, 4]), got "
                             f"{c.accel_limits_mps2!r}")
        for name in ("position_gain", "velocity_gain"):
            value = getattr(c, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0 (the PD law is stable for any "
                                 f"positive gains), got {value!r}")

    def offset_of(self, follower: int) -> tuple[float, float, float]:
        return self.offsets_m[self.formation.index(follower) - 1]


def accel3_frame(follower: int, accel_mps2, made_ms: int, echo_ms=(NO_TIMESTAMP,) * 3) -> bytes:
    """An ACCEL3 frame: the leader's 3-axis command to `follower`, computed in ms made_ms, echoing per
    axis the last status timestamp received from it."""
    return frame(ACCEL3, _ACCEL3.pack(follower, *accel_mps2, *echo_ms, made_ms))


def decode_accel3(body: bytes) -> tuple[int, tuple[float, float, float], int, tuple[int, int, int]]:
    """(follower, (ax, ay, az) m/s^2, ms computed, echoed timestamps per axis) of an ACCEL3 body;
    ValueError naming the field."""
    if len(body) != _ACCEL3.size:
        raise ValueError(f"3-axis acceleration frame: field 'length' is {len(body)} bytes, it has {_ACCEL3.size}")
    follower, ax, ay, az, ex, ey, ez, made = _ACCEL3.unpack(body)
    for name, value in zip(AXES, (ax, ay, az)):
        if not math.isfinite(value):
            raise ValueError(f"3-axis acceleration frame for vehicle {follower}: field 'accel_{name}' is not "
                             f"finite ({value!r})")
    return follower, (ax, ay, az), made, (ex, ey, ez)


def axis_frame(axis: int, packet: bytes) -> bytes:
    """A PREDICTIVE_AXIS frame: the predictive packet of one axis's Source or Destination."""
    return frame(PREDICTIVE_AXIS, bytes((axis,)) + packet)


def decode_axis(body: bytes) -> tuple[int, bytes]:
    """(axis 0..2, predictive packet bytes) of a PREDICTIVE_AXIS body; ValueError naming the field."""
    if not body:
        raise ValueError("per-axis predictive frame: field 'length' is 0 bytes, it needs an axis byte")
    if body[0] >= len(AXES):
        raise ValueError(f"per-axis predictive frame: field 'axis' is {body[0]}, not one of 0, 1, 2 (x, y, z)")
    return body[0], body[1:]


def split_frames(data: bytes) -> list[tuple[int, bytes]]:
    """The (kind, body) frames of a formation transport block's application part (node.app's framing,
    the formation's kinds); ValueError if malformed."""
    return app_split_frames(data, FRAME_KINDS)


class FormationApp:
    """Leader or follower logic of one UAV; the role follows from FormationConfig.leader."""

    split_frames = staticmethod(split_frames)
    supervisor = m = None  # SMART runs the platoon application only (node.app)

    def __init__(self, config: FormationConfig, vehicle_id: int, seed: int):
        self.config = config
        self.vehicle_id = vehicle_id
        self.is_leader = vehicle_id == config.leader
        self.accel_mps2: tuple[float, float, float] | None = None  # a follower's last commanded acceleration
        self.first_command_ms: int | None = None
        self.sent = {"status": 0, "calibration": 0, "correction": 0, "confirmation": 0, "accel": 0}
        self.sent_by_axis = {a: {"status": 0, "calibration": 0, "correction": 0} for a in AXES}
        self.rejected = {"accel_not_from_leader": 0, "accel_out_of_limits": 0}
        self.lost_statuses = 0  # statuses or corrections the leader's echo showed lost, each repaired
        self._previous_v: np.ndarray | None = None
        self._true: list | None = None  # per axis (p, v, a) of the last step
        self.kinds_sent: list[list[str]] = [[], [], []]
        if self.is_leader:
            self.destinations = [Destination(config.predictive) for _ in AXES]
            self.last_timestamp = [{f: NO_TIMESTAMP for f in config.formation[1:]} for _ in AXES]
        else:
            self._watches = [LostStatusWatch() for _ in AXES]
            # Three independent sensor-noise streams (one per axis), each its own seed tree.
            self.sources = [Source(config.predictive, vehicle_id, np.random.SeedSequence(seed, spawn_key=(vehicle_id, 50 + i)))
                            for i in range(len(AXES))]
            self._baseline_rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(vehicle_id, 41)))

    def on_crc_failure(self, k: int) -> None:
        """A PSSCH CRC failure heard: nothing to do (SMART's supervision node is the platoon leader's)."""

    def _own_state(self, state, me: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a) 3-vectors of this UAV at ms k; a over the last 1 ms step."""
        p = np.asarray(state.position_m[me], float)
        v = np.asarray(state.velocity_mps[me], float)
        a = np.zeros(3) if self._previous_v is None else (v - self._previous_v) / STEP_S
        self._previous_v = v.copy()
        return p, v, a

    def step(self, k: int, state) -> list[bytes]:
        """Frames to send for ms k, given the world's state_k (sourcing the true status)."""
        me = state.index(self.vehicle_id)
        p, v, a = self._own_state(state, me)
        if self.is_leader:
            out = []
            for axis, destination in enumerate(self.destinations):
                out += [axis_frame(axis, c) for c in destination.step(k)]
            self.sent["confirmation"] += len(out)
            if k % self.config.control_every_ms == 0:
                out += self._control(k, p, v, a)
            return out
        self._true = [(float(p[i]), float(v[i]), float(a[i])) for i in range(3)]
        out = []
        if self.config.mode == "predictive" and self.first_command_ms is None and k and k % REJOIN_EVERY_MS == 0:
            for source in self.sources:
                source.repair()  # not yet heard on every axis: a correction on each in this step
        if self.config.mode == "predictive":
            per_axis = [source.step(k, self._true[i]) for i, source in enumerate(self.sources)]
        else:
            per_axis = [[], [], []]
            if k % self.config.baseline_interval_ms == 0:
                std = np.array(self.config.predictive.sensor_noise_std)
                for i in range(3):
                    observed = np.add(self._true[i], self._baseline_rng.standard_normal(3) * std)
                    per_axis[i] = [encode(StatusPacket(self.vehicle_id, k, tuple(float(x) for x in observed)))]
        for i, packets in enumerate(per_axis):
            kinds = [_KIND_NAMES[pk[0]] for pk in packets]
            self.kinds_sent[i] = kinds
            for kind in kinds:
                self.sent[kind] += 1
                self.sent_by_axis[AXES[i]][kind] += 1
            frames = [axis_frame(i, pk) for pk in packets]
            if self.config.mode == "predictive":
                self._watches[i].produced(k, packets, frames)
            out += frames
        return out

    def _control(self, k: int, p, v, a) -> list[bytes]:
        """The formation law for every follower heard on all three axes; one ACCEL3 frame each."""
        frames = []
        for follower in self.config.formation[1:]:
            estimates = [d.estimate(follower, k) for d in self.destinations]
            if any(e is None for e in estimates):
                continue  # not heard on every axis yet: it keeps its acceleration
            u = self.config.control.accel([e[0] for e in estimates], [e[1] for e in estimates], p, v, a,
                                          self.config.offset_of(follower))
            frames.append(accel3_frame(follower, u, k, [t[follower] for t in self.last_timestamp]))
            self.sent["accel"] += 1
        return frames

    def on_sent(self, k: int, frames) -> None:
        """The radio put these frames on air in subframe k (the lost-status watches need it)."""
        if not self.is_leader:
            for watch in self._watches:
                watch.on_sent(k, frames)

    def on_frame(self, k: int, kind: int, body: bytes, sender: int) -> None:
        """A frame decoded in ms k (after step(k)) from vehicle `sender`. ValueError names what was wrong
        with a frame it rejects; the state is left as it was."""
        if self.is_leader:
            if kind != PREDICTIVE_AXIS:
                return
            axis, data = decode_axis(body)
            packet = decode(data)
            if (isinstance(packet, ConfirmationPacket) or packet.vehicle not in self.config.formation[1:]
                    or sender != packet.vehicle):
                return  # another leader's confirmation, another formation's or a relayed status
            self.destinations[axis].on_packet(k, data)
            if isinstance(packet, (StatusPacket, CorrectionPacket)):
                last = self.last_timestamp[axis]
                if last[packet.vehicle] == NO_TIMESTAMP or packet.timestamp_ms > last[packet.vehicle]:
                    last[packet.vehicle] = packet.timestamp_ms
            return
        if kind == PREDICTIVE_AXIS and sender == self.config.leader:
            if self.config.mode == "predictive":
                axis, data = decode_axis(body)
                self.sources[axis].on_packet(k, data)
            return
        if kind != ACCEL3:
            return
        follower, accel, made, echoes = decode_accel3(body)
        if follower != self.vehicle_id:
            return
        if sender != self.config.leader:
            self.rejected["accel_not_from_leader"] += 1
            raise ValueError(f"3-axis acceleration frame for vehicle {follower} from vehicle {sender}, not its "
                             f"leader {self.config.leader}: ignored")
        low, high = self.config.control.accel_limits_mps2
        for name, value in zip(AXES, accel):
            if not low <= value <= high:
                self.rejected["accel_out_of_limits"] += 1
                raise ValueError(f"3-axis acceleration frame for vehicle {follower}: field 'accel_{name}' "
                                 f"{value!r} m/s^2 is outside the vehicle's limits [{low}, {high}]")
        self.accel_mps2 = accel
        if self.first_command_ms is None:
            self.first_command_ms = k
        if self.config.mode == "predictive" and self.config.predictive.repair_lost_status:
            for i, echo in enumerate(echoes):
                if self._watches[i].lost(echo, made):
                    self.lost_statuses += 1
                    self.sources[i].repair()

    def log_rows(self, k: int) -> list[tuple]:
        """status-<id>.csv rows of ms k (node.stack.status_text), three per UAV in axis order x, y, z: a
        follower its true (p, v, a) per axis with its Source's belief of the leader's estimate and the
        kinds produced; the leader each follower's recovered (p_hat, v_hat) per axis."""
        if self.is_leader:
            rows = []
            for f in self.config.formation[1:]:
                for d in self.destinations:
                    e = d.estimate(f, k)
                    rows.append((k, f, "", "", "", *(("", "") if e is None else (e[0], e[1])), ""))
            return rows
        if self._true is None:
            return []
        rows = []
        for i in range(3):
            e = self.sources[i].estimate(k) if self.config.mode == "predictive" else None
            rows.append((k, self.vehicle_id, *self._true[i], *(("", "") if e is None else (e[0], e[1])),
                         ";".join(self.kinds_sent[i])))
        return rows

    def summary(self) -> dict:
        """The formation's part of app-<id>.json: per-axis counts (node.stack.VehicleStack.summary)."""
        if self.is_leader:
            return {"destination": {a: dict(d.received) for a, d in zip(AXES, self.destinations)}}
        out = {"sent_by_axis": self.sent_by_axis}
        if self.config.mode == "predictive":
            out["source"] = {a: {"calibrations_confirmed": s.confirmed, "switches": s.switches}
                             for a, s in zip(AXES, self.sources)}
        return out
