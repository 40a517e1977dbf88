"""Source: the parallel transmitter of one follower (paper Sec. 2, "Parallel Transmitter" and "SDR
Implementation"; alignment mechanisms from "Issues and Solutions").

Every 1 ms slot k, `step(k, true_status)`:
  1. samples the status with white Gaussian sensor noise (s-bar(t) = s(t) + noise, paper: "Gaussian
     white noise is added to the velocity and distance observations");
  2. switches to a calibrated model if this is the agreed switch ms and the confirmation came in time;
  3. predicts the estimate the destination holds (eq. s-hat(t), through the shared `Track`);
  4. every T_correction sends a correction packet (model + observed status) and re-anchors on it;
     otherwise every check_every_ms runs the threshold test of eq. "Transmit", l1 norm over [d, v]:
     |d - d-hat| + |v - v-hat| > delta sends the observed status and re-anchors on it (in SMART the
     policy's decision on (observed, estimate) replaces the test: `step(..., decide)`, node.smart);
  5. every T_model estimates a new model by LMS over the last lms_window samples (eq. "lms") and sends
     it with its timestamp and the current status (model calibration).
`on_packet(k, data)` takes the confirmations (other packets on the shared medium are ignored).

Calibration with confirmation (on): the source adopts the model of the calibration with timestamp
k_c only if a confirmation echoing k_c arrives by ms k_c + timeout - 1, and both ends switch to it at the
agreed ms k_c + confirmation_timeout_ms (the paper's "agreed on the new model and the time to begin
using it"; the paper does not say which time, we take the end of the timeout, the first ms at which the
source knows the outcome). The destination switches at that ms whether or not its confirmation got
through; if every repeat is lost, the ends disagree until the next correction packet (unavoidable
with one-way confirmations; the repeats make it rare). Off: the source uses the new model from
k_c + 1 at once, the destination from the same ms on arrival.

No confirmation by the agreed ms (correct_unconfirmed, our addition): the destination may have
switched while we did not, so a correction packet (our model and status) goes at once instead of
leaving the two apart until the next periodic correction. `repair()` (the platoon application calls
it when the leader's echoed timestamp shows a status or correction was lost, node.app) does the same
in the next step: a correction re-aligns both the status and the model, whichever packet was lost.

The calibration carries the current status as the paper says, but re-anchoring is left to status and
correction packets: the destination may not adopt a status the source does not know it has. The
schedules (corrections at k % T_correction == 0, checks at k % check_every_ms == 0, calibrations at
k % T_model == 0 once lms_window + 1 samples exist) run on the subframe clock; before the first anchor
every slot is a check, so the first slot always transmits. A correction slot replaces that slot's
threshold test (the correction carries the status).

Per-ms contract: step(k) for consecutive k (it builds TX_k), then on_packet(k, p) for every packet
decoded in RX_k, then estimate(k).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from node.predictive.config import PredictiveConfig
from node.predictive.messages import (MAX_VEHICLE, CalibrationPacket, ConfirmationPacket, CorrectionPacket,
                                      StatusPacket, decode, encode)
from node.predictive.model import Model, Status, estimate_model
from node.predictive.track import Track

_NOISE_BLOCK = 128  # noise drawn in blocks: cheap per ms, no long stall


class Source:
    """Parallel transmitter of one follower: takes its status every ms and returns the packets to send."""

    def __init__(self, config: PredictiveConfig, vehicle_id: int, seed: int):
        if not isinstance(config, PredictiveConfig):
            raise ValueError(f"Source: config must be a PredictiveConfig, got {type(config).__name__}")
        if not (isinstance(vehicle_id, int) and not isinstance(vehicle_id, bool) and 0 <= vehicle_id <= MAX_VEHICLE):
            raise ValueError(f"Source: vehicle_id must be an integer in 0..{MAX_VEHICLE}, got {vehicle_id!r}")
        self.config = config
        self.vehicle_id = vehicle_id
        self._rng = np.random.default_rng(seed)
        self._std = np.asarray(config.sensor_noise_std, dtype=np.float64)
        self._noise: list[list[float]] = []
        self._noise_i = _NOISE_BLOCK
        self._samples: deque[Status] = deque(maxlen=config.lms_window + 1)
        self._track = Track()
        self._pending: list | None = None  # [calibration ms, model, confirmed]
        self._repair = False  # a correction is owed: the destination lost our last status or correction
        self._correct = False  # this ms sends a correction (observe decides, emit sends)
        self._k: int | None = None
        self.observed: Status | None = None  # the noisy status sampled this ms
        self.sent = {"status": 0, "calibration": 0, "correction": 0}
        self.switches = 0  # models adopted
        self.confirmed = 0  # calibrations confirmed in time
        self.repairs = 0  # corrections sent at once because a status or correction was lost

    @property
    def model(self) -> Model:
        """The model in force at the current ms."""
        return self._track.model

    def step(self, k: int, true_status, decide=None) -> list[bytes]:
        """The packets to send in ms k (status, correction, calibration; usually none) for the true status
        [d (m), v (m/s), a (m/s^2)] of ms k. decide(observed, estimate) -> bool makes the send decision of
        a check slot (None: the threshold test of eq. "Transmit"; SMART passes its policy, node.smart)."""
        check = self.observe(k, true_status)
        if check is None:
            return self.emit(False)
        observed, estimate = check
        return self.emit(estimate is None or (decide or self.exceeds_threshold)(observed, estimate))

    def exceeds_threshold(self, observed: Status, estimate: Status) -> bool:
        """Eq. "Transmit": the l1 error over [d, v] above delta."""
        return abs(observed[0] - estimate[0]) + abs(observed[1] - estimate[1]) > self.config.threshold

    def observe(self, k: int, true_status) -> tuple[Status, Status | None] | None:
        """Steps 1-3 of ms k (sample, switch, predict) and whether a send decision is due: (observed status,
        the estimate both ends hold) in a check slot (estimate None before the first anchor: the slot
        must send), None otherwise. `emit` must follow, once, before the next observe."""
        if self._k is not None and k != self._k + 1:
            raise ValueError(f"Source.step: ms {k} does not follow ms {self._k} (one step per 1 ms slot)")
        d, v, a = true_status
        if not (math.isfinite(d) and math.isfinite(v) and math.isfinite(a)):
            raise ValueError(f"Source.step: true_status must be finite, got {tuple(true_status)!r}")
        if self._noise_i == _NOISE_BLOCK:
            self._noise = (self._rng.standard_normal((_NOISE_BLOCK, 3)) * self._std).tolist()
            self._noise_i = 0
        n = self._noise[self._noise_i]
        self._noise_i += 1
        observed = (float(d) + n[0], float(v) + n[1], float(a) + n[2])
        self.observed = observed
        self._samples.append(observed)
        self._k = k
        cfg, track = self.config, self._track

        pending = self._pending
        unconfirmed = False
        if pending is not None and k == pending[0] + cfg.confirmation_timeout_ms:
            if pending[2]:
                track.switch(k, pending[1])
                self.switches += 1
                self.confirmed += 1
            else:
                unconfirmed = cfg.correct_unconfirmed
            self._pending = None
        track.advance(k)
        repair, self._repair = self._repair, False
        self.repairs += repair
        self._correct = (cfg.corrections and (k % cfg.t_correction_ms == 0 or unconfirmed)) or repair
        if not self._correct and (track.status is None or k % cfg.check_every_ms == 0):
            return observed, track.status
        return None

    def emit(self, send: bool) -> list[bytes]:
        """Steps 4-5 of the ms `observe` began: a correction if one is due, else the status if `send`
        (the check's decision), then a calibration every T_model."""
        k, observed, cfg, track, vehicle = self._k, self.observed, self.config, self._track, self.vehicle_id
        packets = []
        if self._correct:
            model = track.model
            track.anchor(k, observed, model)
            packets.append(encode(CorrectionPacket(vehicle, k, model, observed)))
            self.sent["correction"] += 1
        elif send:
            track.anchor(k, observed)
            packets.append(encode(StatusPacket(vehicle, k, observed)))
            self.sent["status"] += 1

        if (k % cfg.t_model_ms == 0 and self._pending is None
                and len(self._samples) == cfg.lms_window + 1):
            model = estimate_model(np.array(self._samples), self.config.lms_ridge)
            packets.append(encode(CalibrationPacket(vehicle, k, model, observed)))
            self.sent["calibration"] += 1
            if cfg.calibration_confirmation:
                self._pending = [k, model, False]
            else:
                track.switch(k + 1, model)
                self.switches += 1
        return packets

    def repair(self) -> None:
        """The destination lost our last status or correction: send a correction in the next step."""
        self._repair = True

    def on_packet(self, k: int, data: bytes) -> None:
        """Take a packet decoded in ms k (after step(k)): a confirmation of our pending calibration, in
        time, makes it switch at the agreed ms. Malformed bytes raise ValueError (messages.decode)."""
        if k != self._k:
            raise ValueError(f"Source.on_packet: ms {k} is not the ms last stepped ({self._k}); "
                             "call step(k) first")
        packet = decode(data)
        if not isinstance(packet, ConfirmationPacket) or packet.vehicle != self.vehicle_id:
            return
        pending = self._pending
        if (pending is not None and packet.timestamp_ms == pending[0]
                and k < pending[0] + self.config.confirmation_timeout_ms):
            pending[2] = True

    def estimate(self, k: int) -> Status | None:
        """What the source holds as the destination's estimate at ms k (the shared prediction s-hat(k));
        None before the first status is sent."""
        if k != self._k:
            raise ValueError(f"Source.estimate: ms {k} is not the ms last stepped ({self._k})")
        return self._track.status
