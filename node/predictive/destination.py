"""Destination: the parallel receiver at the leader (paper Sec. 2, "Parallel Receiver" and "SDR
Implementation"; alignment mechanisms from "Issues and Solutions").

For every follower it keeps the same `Track` as that follower's `Source` and outputs, every 1 ms, the
recovered status s-hat'(t): the received status r(t) in the ms a status packet of time t arrives, the
model prediction s-bar(t) otherwise. With timestamps (on), a packet stamped t arriving at ms k > t
(processing latency) re-anchors the track at t and rolls the prediction forward to k, so it holds what
the source has held since t; with timestamps off it dates the packet by its arrival ms k, the paper's
"perceived sending time t1 + tau", and the two ends diverge.

Calibration with confirmation (on): a calibration stamped k_c that arrives at ms k schedules the switch
to its model at ms k_s = k_c + confirmation_timeout_ms and queues confirmations echoing k_c for the
next confirmation_repeats ms (the paper: sent 1 timeslot after reception, "to allow signals to be
processed", and repeated "since it is vital") -- if the first confirmation can reach the source before
k_s, i.e. k + 1 + (k - k_c) < k_s, taking the return latency equal to the one the calibration just
had (k - k_c; 0 with timestamps off). Otherwise it is ignored: the source will time out and keep its
model, and so does the destination (without this rule a latency above (timeout - 1) / 2 would make
the destination switch at every calibration and the source never). Off: the model is used from
k_c + 1 on arrival. A correction re-anchors at its status and model.

A Destination takes no seed: nothing at the destination is random.

Per-ms contract: step(k) (advances every track, returns the confirmations to send in ms k), then
on_packet(k, p) for every packet decoded in RX_k, then estimate(vehicle, k).
"""
from __future__ import annotations

from node.predictive.config import PredictiveConfig
from node.predictive.messages import (CalibrationPacket, ConfirmationPacket, CorrectionPacket, StatusPacket,
                                      decode, encode)
from node.predictive.model import Status
from node.predictive.track import Track


class Destination:
    """Parallel receiver: recovers every follower's status each ms from packets and model predictions."""

    def __init__(self, config: PredictiveConfig):
        if not isinstance(config, PredictiveConfig):
            raise ValueError(f"Destination: config must be a PredictiveConfig, got {type(config).__name__}")
        self.config = config
        self._tracks: dict[int, Track] = {}
        self._outbox: dict[int, list[bytes]] = {}
        self._k: int | None = None
        self.received = {"status": 0, "calibration": 0, "correction": 0, "late_calibration": 0, "stale": 0}

    @property
    def vehicles(self) -> list[int]:
        """The followers heard from so far."""
        return sorted(self._tracks)

    def step(self, k: int) -> list[bytes]:
        """Advance every follower's estimate to ms k; the confirmations to send in ms k."""
        if self._k is not None and k <= self._k:
            raise ValueError(f"Destination.step: ms {k} is not after ms {self._k}")
        self._k = k
        for track in self._tracks.values():
            track.advance(k)
        if not self._outbox:
            return []
        due = sorted(ms for ms in self._outbox if ms <= k)
        return [data for ms in due for data in self._outbox.pop(ms)]

    def on_packet(self, k: int, data: bytes) -> None:
        """Take a packet decoded in ms k (after step(k)). Malformed bytes, or a timestamp after k, raise
        ValueError naming the field; the state is left as it was."""
        if k != self._k:
            raise ValueError(f"Destination.on_packet: ms {k} is not the ms last stepped ({self._k}); "
                             "call step(k) first")
        packet = decode(data)
        if isinstance(packet, ConfirmationPacket):
            return  # another destination's
        cfg = self.config
        if cfg.timestamps:
            t = packet.timestamp_ms
            if t > k:
                raise ValueError(f"predictive message from vehicle {packet.vehicle}: field 'timestamp_ms' "
                                 f"{t} is after its arrival ms {k}")
        else:
            t = k
        track = self._tracks.get(packet.vehicle)
        if track is None:
            track = self._tracks[packet.vehicle] = Track()
            track.advance(k)
        if isinstance(packet, StatusPacket):
            ok = track.anchor(t, packet.status)
            self.received["status" if ok else "stale"] += 1
        elif isinstance(packet, CorrectionPacket):
            ok = track.anchor(t, packet.status, packet.model)
            self.received["correction" if ok else "stale"] += 1
        elif isinstance(packet, CalibrationPacket):
            if not cfg.calibration_confirmation:
                track.switch(t + 1, packet.model)
                self.received["calibration"] += 1
                return
            switch_ms = t + cfg.confirmation_timeout_ms
            if k + 1 + (k - t) >= switch_ms:
                self.received["late_calibration"] += 1
                return
            track.switch(switch_ms, packet.model)
            self.received["calibration"] += 1
            confirmation = encode(ConfirmationPacket(packet.vehicle, packet.timestamp_ms))
            for i in range(1, cfg.confirmation_repeats + 1):
                self._outbox.setdefault(k + i, []).append(confirmation)

    def estimate(self, vehicle: int, k: int) -> Status | None:
        """The recovered status s-hat'(k) of `vehicle` at ms k; None before anything arrived from it."""
        if k != self._k:
            raise ValueError(f"Destination.estimate: ms {k} is not the ms last stepped ({self._k})")
        track = self._tracks.get(vehicle)
        return None if track is None else track.status
