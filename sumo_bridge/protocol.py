"""State and command messages between the bridge and its peers (ARCHITECTURE.md, "wire formats").

Every message is one msgpack map with `v` (the protocol version, `VERSION`) and `type`.

Bridge -> peers, on a PUB socket (one send reaches every vehicle and the emulator):

- `sync`: sent during the handshake until every peer has answered `ready`.
- `state`: the world at the start of subframe k, every vehicle at once. Array fields are raw
  little-endian bytes (one `np.frombuffer` each, no per-vehicle maps), N vehicles:

  ============  =======  ==============================================================
  field         dtype    meaning
  ============  =======  ==============================================================
  k             int      subframe index (1 ms step)
  ids           <i4 N    vehicle ids, scenario order
  position_m    <f8 N×3  x, y, z in the world frame (SUMO network coordinates for SUMO)
  velocity_mps  <f8 N×3  velocity vector
  speed_mps     <f8 N    speed along the heading (SUMO) or |velocity| (kinematic world)
  accel_mps2    <f8 N    longitudinal acceleration over the last step
  heading_rad   <f8 N    direction of travel, from +x counter-clockwise
  lane          <i4 N    lane index (0 = rightmost), -1 where there are no lanes
  gap_m         <f8 N    bumper-to-bumper gap to the vehicle in front, NaN if none
  front         <i4 N    id of the vehicle in front, -1 if none
  present       ?  N     1: the vehicle is on the road in subframe k, 0: not (not yet
                         departed, or arrived); any other byte is rejected
  collisions    list     [[id, id], ...] collisions SUMO reported in this step
  ============  =======  ==============================================================

  A vehicle off the road keeps its row (arrays stay full length, scenario order); its position and
  velocity are finite placeholders (where it was last, or zeros before it entered) that nobody uses.

- `end`: the run is over (`k` steps done, `reason`).

Peers -> bridge, on a DEALER socket whose routing id is `node-<id>` (vehicles) or `emulator`:

- `ready`: the peer's SUB socket has seen a `sync`, so it will see every `state` from now on.
- `command`: {k, vehicle, accel_mps2}: the acceleration the vehicle's controller decided after
  state k, applied before step k+1. A float (longitudinal, SUMO), three floats (the kinematic world)
  or nil (this vehicle commands nothing: a leader on its profile).

Bridge -> one peer, on the same ROUTER: `error` {field, message} for a command it rejected.

Decoders check everything a peer can get wrong and raise `ProtocolError` naming the sender and field.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import msgpack
import numpy as np

from radio.iq.frontend import spin_until_readable

VERSION = 2  # 2: the `present` mask (vehicles entering and leaving the road)
# zmq.MAXMSGSIZE of the sockets: a peer's ready/command is under 100 bytes; a state is ~100 bytes per
# vehicle (STATE_ARRAYS) plus its collision pairs, so MAX_STATE_BYTES covers 1,024 vehicles (the
# scenario limit) with every one of them in a collision. zmq drops a connection whose peer sends more.
MAX_PEER_MESSAGE_BYTES = 4096
MAX_STATE_BYTES = 1 << 20
_I4 = np.dtype("<i4")
_F8 = np.dtype("<f8")
_B1 = np.dtype("?")  # one byte, 0 or 1
# name -> (dtype, values per vehicle)
STATE_ARRAYS = {
    "ids": (_I4, 1), "position_m": (_F8, 3), "velocity_mps": (_F8, 3), "speed_mps": (_F8, 1),
    "accel_mps2": (_F8, 1), "heading_rad": (_F8, 1), "lane": (_I4, 1), "gap_m": (_F8, 1), "front": (_I4, 1),
    "present": (_B1, 1),
}
_ALL_PRESENT: dict[int, np.ndarray] = {}  # N -> a read-only all-True mask, shared by every such state


def all_present(n: int) -> np.ndarray:
    """A read-only mask of n vehicles all on the road (one object per n: `is` tells a state unchanged)."""
    mask = _ALL_PRESENT.get(n)
    if mask is None:
        mask = _ALL_PRESENT[n] = np.ones(n, bool)
        mask.flags.writeable = False
    return mask


class ProtocolError(ValueError):
    """A bridge message that breaks the protocol; names the sender (when known) and the field."""

    def __init__(self, message: str, *, field: str | None = None, sender: str | None = None):
        where = f"bridge message from {sender}" if sender else "bridge message"
        super().__init__(f"{where}: field '{field}': {message}" if field else f"{where}: {message}")
        self.field = field
        self.sender = sender


@dataclass
class WorldState:
    """Every vehicle's true state at one subframe (arrays in scenario order, see the table above)."""

    k: int
    ids: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    heading_rad: np.ndarray
    lane: np.ndarray
    gap_m: np.ndarray
    front: np.ndarray
    collisions: tuple[tuple[int, int], ...] = ()
    present: np.ndarray | None = None  # bool (N,): on the road in subframe k; None: every vehicle (all_present)

    def __post_init__(self) -> None:
        if self.present is None:
            self.present = all_present(len(self.ids))

    def index(self, vehicle: int) -> int:
        """Row of a vehicle id (ProtocolError if the state has no such vehicle)."""
        global _ROWS
        ids, rows = _ROWS
        if ids is not self.ids:  # a world sends one ids array every step: the look-up is built once
            rows = {v: i for i, v in enumerate(self.ids.tolist())}
            if len(rows) != len(self.ids):
                rows = {}  # ids repeated: no row is one vehicle's, every look-up fails
            _ROWS = (self.ids, rows)
        row = rows.get(vehicle)
        if row is None:
            raise ProtocolError(f"no vehicle {vehicle} in the state (ids {self.ids.tolist()})", field="ids")
        return row


# WorldState.index's last ids array and its rows by vehicle id
_ROWS: tuple = (None, {})


@dataclass(frozen=True)
class Command:
    """One vehicle's decision after state k: an acceleration, or None (commands nothing)."""

    k: int
    vehicle: int
    accel_mps2: float | tuple[float, float, float] | None


def _pack(message: dict) -> bytes:
    return msgpack.packb({"v": VERSION, **message}, use_bin_type=True)


def encode_sync() -> bytes:
    return _pack({"type": "sync"})


def encode_ready() -> bytes:
    return _pack({"type": "ready"})


def encode_end(k: int, reason: str) -> bytes:
    return _pack({"type": "end", "k": int(k), "reason": reason})


def encode_error(field: str, message: str) -> bytes:
    # Cut long messages (a command's repr): the reply must stay under the peer's MAX_PEER_MESSAGE_BYTES.
    message = message if len(message) <= 1000 else message[:1000] + "..."
    return _pack({"type": "error", "field": str(field)[:100], "message": message})


def encode_state(state: WorldState) -> bytes:
    body = {"type": "state", "k": int(state.k),
            "collisions": [[int(a), int(b)] for a, b in state.collisions]}
    for name, (dtype, _) in STATE_ARRAYS.items():
        body[name] = np.ascontiguousarray(getattr(state, name), dtype=dtype).tobytes()
    return _pack(body)


def encode_command(command: Command) -> bytes:
    a = command.accel_mps2
    value = None if a is None else (float(a) if np.ndim(a) == 0 else [float(x) for x in a])
    return _pack({"type": "command", "k": int(command.k), "vehicle": int(command.vehicle), "accel_mps2": value})


def decode(data: bytes, sender: str | None = None) -> dict:
    """The checked envelope of any message: a map with the right version and a known type."""
    try:
        message = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"not msgpack: {exc}", sender=sender) from None
    if not isinstance(message, dict):
        raise ProtocolError(f"expected a map, got {type(message).__name__}", sender=sender)
    if message.get("v") != VERSION:
        raise ProtocolError(f"version {message.get('v')!r}, this bridge speaks {VERSION}", field="v", sender=sender)
    if message.get("type") not in ("sync", "ready", "state", "end", "command", "error"):
        raise ProtocolError(f"unknown message type {message.get('type')!r}", field="type", sender=sender)
    return message


def _int(message: dict, name: str, sender: str | None) -> int:
    value = message.get(name)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(f"expected an integer, got {value!r}", field=name, sender=sender)
    return value


def state_from_message(message: dict, sender: str | None = "the bridge") -> WorldState:
    """A WorldState from a decoded `state` message, every array checked for type and length."""
    k = _int(message, "k", sender)
    ids = message.get("ids")
    if not isinstance(ids, bytes) or len(ids) % 4:
        raise ProtocolError("expected int32 bytes", field="ids", sender=sender)
    n = len(ids) // 4
    arrays = {}
    for name, (dtype, width) in STATE_ARRAYS.items():
        raw = message.get(name)
        if not isinstance(raw, bytes) or len(raw) != n * width * dtype.itemsize:
            raise ProtocolError(f"expected {n * width} {dtype} values as bytes", field=name, sender=sender)
        array = np.frombuffer(raw, dtype=dtype)
        arrays[name] = array.reshape(n, 3) if width == 3 else array
    present = arrays["present"].view(np.uint8)
    if n and present.max() > 1:
        raise ProtocolError(f"expected 0 or 1 per vehicle, got {present.max()}", field="present", sender=sender)
    if present.all():
        arrays["present"] = all_present(n)
    collisions = message.get("collisions", [])
    if not isinstance(collisions, list) or not all(isinstance(c, list) and len(c) == 2 for c in collisions):
        raise ProtocolError("expected a list of id pairs", field="collisions", sender=sender)
    return WorldState(k=k, collisions=tuple(tuple(c) for c in collisions), **arrays)


def command_from_message(message: dict, sender: str, vehicles, limits=None) -> Command:
    """A Command from a decoded `command` message. `vehicles`: the ids the bridge drives; `limits`:
    {vehicle: (low, high)} per-axis acceleration bounds (m/s^2): a value outside them is rejected,
    so a controller that forgets its saturation is caught rather than silently clipped."""
    k, vehicle, value = message.get("k"), message.get("vehicle"), message.get("accel_mps2")
    # The common case, checked in a few comparisons (a NaN fails them and takes the full path below).
    if (message.get("type") == "command" and type(k) is int and type(vehicle) is int and vehicle in vehicles
            and (value is None or (type(value) is float and (limits is None or limits[vehicle][0] <= value <= limits[vehicle][1])))):
        return Command(k, vehicle, value)
    if message.get("type") != "command":
        raise ProtocolError(f"expected a command, got {message.get('type')!r}", field="type", sender=sender)
    k = _int(message, "k", sender)
    vehicle = _int(message, "vehicle", sender)
    if vehicle not in vehicles:
        raise ProtocolError(f"unknown vehicle {vehicle} (known: {sorted(vehicles)})", field="vehicle", sender=sender)
    if value is None:
        return Command(k, vehicle, None)
    numbers = value if isinstance(value, list) else [value]
    if len(numbers) != (3 if isinstance(value, list) else 1) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in numbers):
        raise ProtocolError(f"expected a number, three numbers or nil, got {value!r}", field="accel_mps2", sender=sender)
    if not all(math.isfinite(x) for x in numbers):
        raise ProtocolError(f"not finite: {value!r}", field="accel_mps2", sender=sender)
    if limits is not None:
        low, high = limits[vehicle]
        if any(not low - 1e-9 <= x <= high + 1e-9 for x in numbers):
            raise ProtocolError(f"{value!r} is outside the vehicle's limits [{low:g}, {high:g}] m/s^2",
                                field="accel_mps2", sender=sender)
    accel = float(numbers[0]) if not isinstance(value, list) else tuple(float(x) for x in numbers)
    return Command(k, vehicle, accel)


class BridgeTimeout(TimeoutError):
    """The bridge said nothing for longer than the peer's timeout."""


class BridgeEnded(Exception):
    """The bridge published `end`: the run is over."""


class BridgePeer:
    """A peer's end of the bridge protocol (a vehicle process, the emulator): SUB for states, DEALER
    for ready/commands. Connects (never binds), so it may start before or after the bridge."""

    def __init__(self, state_address: str, command_address: str, routing_id: bytes, spin_s: float = 0.0):
        import zmq

        self._zmq = zmq
        self.routing_id = routing_id
        self.spin_s = spin_s  # radio.iq.spin_until_readable before each blocking wait
        self._context = zmq.Context()
        self._sub = self._context.socket(zmq.SUB)
        self._sub.setsockopt(zmq.LINGER, 0)
        self._sub.setsockopt(zmq.RCVHWM, 0)  # lockstep bounds the queue; never drop a state
        self._sub.setsockopt(zmq.MAXMSGSIZE, MAX_STATE_BYTES)
        self._sub.setsockopt(zmq.SUBSCRIBE, b"")
        self._sub.connect(state_address)
        self._dealer = self._context.socket(zmq.DEALER)
        self._dealer.setsockopt(zmq.LINGER, 1000)  # let the last command reach a bridge still running
        self._dealer.setsockopt(zmq.ROUTING_ID, routing_id)
        self._dealer.setsockopt(zmq.MAXMSGSIZE, MAX_PEER_MESSAGE_BYTES)  # the bridge's error replies
        self._dealer.connect(command_address)
        self._poller = zmq.Poller()
        self._poller.register(self._sub, zmq.POLLIN)
        self._poller.register(self._dealer, zmq.POLLIN)

    def _next(self, timeout_s: float) -> dict:
        """The next message from the bridge on either socket; an `error` reply raises ProtocolError."""
        deadline = time.monotonic() + timeout_s
        while True:
            for sock in (self._dealer, self._sub):  # a rejection first: it explains what follows
                try:
                    data = sock.recv(self._zmq.NOBLOCK)
                except self._zmq.Again:
                    continue
                message = decode(data, "the bridge")
                if message["type"] == "error":
                    raise ProtocolError(f"the bridge rejected our message: {message.get('message')}",
                                        field=message.get("field"), sender="the bridge")
                if message["type"] == "end":
                    raise BridgeEnded(f"the bridge ended the run at step {message.get('k')}: {message.get('reason')}")
                return message
            if spin_until_readable(self._poller, self.spin_s):
                continue
            left = deadline - time.monotonic()
            if left <= 0:
                raise BridgeTimeout(f"no message from the bridge within {timeout_s:g} s")
            self._poller.poll(max(1, int(min(left, 0.2) * 1000)))

    def handshake(self, timeout_s: float) -> None:
        """Wait for the bridge's `sync` (our subscription is live), then say `ready`."""
        while self._next(timeout_s)["type"] != "sync":
            pass
        self._dealer.send(encode_ready())

    def state(self, k: int, timeout_s: float) -> WorldState:
        """state_k (older states and syncs still queued are skipped)."""
        while True:
            message = self._next(timeout_s)
            if message["type"] != "state":
                continue
            state = state_from_message(message)
            if state.k == k:
                return state
            if state.k > k:
                raise ProtocolError(f"expected state {k}, the bridge is already at {state.k}", field="k",
                                    sender="the bridge")

    def command(self, k: int, vehicle: int, accel_mps2=None) -> None:
        """command_k: what this vehicle decided after state k (applied before step k+1)."""
        self._dealer.send(encode_command(Command(k, vehicle, accel_mps2)))

    def close(self) -> None:
        self._sub.close(0)
        self._dealer.close()
        self._context.term()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
