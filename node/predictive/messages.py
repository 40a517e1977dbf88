"""Wire formats of the parallel communications layer (paper Sec. 2): compact little-endian structs.

Every packet starts with the same 7-byte header: message type (uint8), source vehicle id (uint16: the
follower whose status it is; a confirmation carries the id of the follower it answers) and a timestamp
(uint32, integer ms, the subframe index: time is never a float). Then:

    STATUS        1  header + status [d, v, a] (3 float64)                31 bytes
    CALIBRATION   2  header + model A (6 float64, row-major) + status      79 bytes
    CONFIRMATION  3  header only; the timestamp echoes the calibration's    7 bytes
    CORRECTION    4  header + model A + status                            79 bytes

The timestamp of a status, calibration or correction packet is the ms of the status it carries (paper:
"piggybacking the timestamp of the status packet"); the confirmation echoes the timestamp of the
calibration it confirms, which is how the source matches it (paper: "compare the received timestamp
with the last timestamp it transmits"). `decode` rejects malformed bytes with a ValueError naming the
field (and the sender, once the header is readable), as ARCHITECTURE.md asks of every decoder.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from node.predictive.model import Model, Status

STATUS, CALIBRATION, CONFIRMATION, CORRECTION = 1, 2, 3, 4

_HEADER = struct.Struct("<BHI")
_STATUS = struct.Struct("<BHI3d")
_MODEL_STATUS = struct.Struct("<BHI6d3d")
_SIZES = {STATUS: _STATUS.size, CALIBRATION: _MODEL_STATUS.size, CONFIRMATION: _HEADER.size,
          CORRECTION: _MODEL_STATUS.size}
_NAMES = {STATUS: "status", CALIBRATION: "calibration", CONFIRMATION: "confirmation", CORRECTION: "correction"}
MAX_VEHICLE = 0xFFFF
MAX_TIMESTAMP_MS = 0xFFFFFFFF


@dataclass(frozen=True, slots=True)
class StatusPacket:
    """An over-the-air status update: the observed status at timestamp_ms (eq. "Transmit" was True)."""

    vehicle: int
    timestamp_ms: int
    status: Status


@dataclass(frozen=True, slots=True)
class CalibrationPacket:
    """A newly estimated model (eq. "lms") with its timestamp and the current status (model calibration)."""

    vehicle: int
    timestamp_ms: int
    model: Model
    status: Status


@dataclass(frozen=True, slots=True)
class ConfirmationPacket:
    """The destination's confirmation of the calibration of `vehicle` with timestamp timestamp_ms."""

    vehicle: int
    timestamp_ms: int


@dataclass(frozen=True, slots=True)
class CorrectionPacket:
    """The periodic model + current status that re-aligns both ends (correction packet)."""

    vehicle: int
    timestamp_ms: int
    model: Model
    status: Status


Packet = StatusPacket | CalibrationPacket | ConfirmationPacket | CorrectionPacket


def _check_header(vehicle, timestamp_ms, where: str) -> None:
    if not (isinstance(vehicle, int) and not isinstance(vehicle, bool) and 0 <= vehicle <= MAX_VEHICLE):
        raise ValueError(f"{where}: field 'vehicle' must be an integer in 0..{MAX_VEHICLE}, got {vehicle!r}")
    if not (isinstance(timestamp_ms, int) and not isinstance(timestamp_ms, bool)
            and 0 <= timestamp_ms <= MAX_TIMESTAMP_MS):
        raise ValueError(f"{where}: field 'timestamp_ms' must be an integer ms in 0..{MAX_TIMESTAMP_MS}, "
                         f"got {timestamp_ms!r}")


def _check_floats(values, field: str, n: int, where: str) -> tuple[float, ...]:
    values = tuple(values)
    if len(values) != n:
        raise ValueError(f"{where}: field '{field}' must hold {n} numbers, got {len(values)}")
    for i, x in enumerate(values):
        try:
            finite = math.isfinite(x)
        except TypeError:
            raise ValueError(f"{where}: field '{field}[{i}]' is not a number ({x!r})") from None
        if not finite:
            raise ValueError(f"{where}: field '{field}[{i}]' is not finite ({x!r})")
    return values


def encode(packet: Packet) -> bytes:
    """The bytes of one packet (layouts in the module docstring); ValueError naming a bad field."""
    kind = type(packet).__name__
    if not isinstance(packet, (StatusPacket, CalibrationPacket, ConfirmationPacket, CorrectionPacket)):
        raise ValueError(f"encode: not a predictive packet: {kind}")
    where = f"encode {kind}"
    _check_header(packet.vehicle, packet.timestamp_ms, where)
    if isinstance(packet, ConfirmationPacket):
        return _HEADER.pack(CONFIRMATION, packet.vehicle, packet.timestamp_ms)
    status = _check_floats(packet.status, "status", 3, where)
    if isinstance(packet, StatusPacket):
        return _STATUS.pack(STATUS, packet.vehicle, packet.timestamp_ms, *status)
    model = _check_floats(packet.model, "model", 6, where)
    code = CALIBRATION if isinstance(packet, CalibrationPacket) else CORRECTION
    return _MODEL_STATUS.pack(code, packet.vehicle, packet.timestamp_ms, *model, *status)


def decode(data: bytes) -> Packet:
    """The packet in `data`; ValueError naming the field (type, length, model[i], status[i]) if malformed."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError(f"predictive message: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < _HEADER.size:
        raise ValueError(f"predictive message: field 'length' is {len(data)} bytes, shorter than the "
                         f"{_HEADER.size}-byte header")
    code, vehicle, timestamp_ms = _HEADER.unpack_from(data)
    if code not in _SIZES:
        raise ValueError(f"predictive message from vehicle {vehicle}: field 'type' {code} is not one of "
                         f"{sorted(_SIZES)} ({', '.join(_NAMES[c] for c in sorted(_NAMES))})")
    where = f"predictive {_NAMES[code]} message from vehicle {vehicle}"
    if len(data) != _SIZES[code]:
        raise ValueError(f"{where}: field 'length' is {len(data)} bytes, a {_NAMES[code]} message has "
                         f"{_SIZES[code]}")
    if code == CONFIRMATION:
        return ConfirmationPacket(vehicle, timestamp_ms)
    if code == STATUS:
        values = _STATUS.unpack(data)[3:]
        _check_floats(values, "status", 3, where)
        return StatusPacket(vehicle, timestamp_ms, values)
    values = _MODEL_STATUS.unpack(data)[3:]
    _check_floats(values[:6], "model", 6, where)
    _check_floats(values[6:], "status", 3, where)
    cls = CalibrationPacket if code == CALIBRATION else CorrectionPacket
    return cls(vehicle, timestamp_ms, values[:6], values[6:])
