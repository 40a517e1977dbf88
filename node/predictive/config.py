"""PredictiveConfig: the parameters of the parallel communications layer of one source/destination pair.

The defaults are the paper's SDR experiment (Sec. 2, "SDR Implementation"): a 1 ms sampling slot, an
LMS model over the last 100 samples recomputed every T_model = 100 ms (eq. "lms"), the threshold test
(eq. "Transmit") every 10 ms on the l1 norm of [d, v] with delta = 0.1 (0.15 in the three-vehicle
experiment), a 10 ms confirmation timeout, and correction packets every 1 s (Sec. 2, "Issues and
Solutions"). The confirmation is repeated (the paper repeats it "since it is vital"; the number of
repeats is ours: 3). Sensor noise is white Gaussian on distance and velocity (the paper adds it to
those two only), none on the acceleration; the standard deviations are ours (1 cm, 1 cm/s), the paper
gives none.

Each of the three alignment mechanisms of Sec. 2, "Issues and Solutions", can be switched off, to show
what it is for: `calibration_confirmation` (off: a new model is used at once by the source and on
arrival by the destination), `corrections` (off: no periodic model + status packets), `timestamps`
(off: the destination dates every packet by the ms it arrived in, as if no timestamp were carried).
A fourth, `repair_lost_status`, uses the timestamp the leader echoes in every acceleration frame
(Sec. 2, "SDR Implementation": the follower "can determine if the packet is missing according to the
timestamp"): a follower whose last status or correction the leader has not got sends a correction at
once (the repair is ours; node.app says when a status counts as lost).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PredictiveConfig:
    """Timing (integer ms), threshold, LMS window, sensor noise and the three alignment switches."""

    t_model_ms: int = 100
    check_every_ms: int = 10
    threshold: float = 0.1
    lms_window: int = 100
    lms_ridge: float = 0.0  # 0: the paper's eq. "lms" exactly; > 0: regularised toward KINEMATIC_MODEL (model.py)
    confirmation_timeout_ms: int = 10
    confirmation_repeats: int = 3
    t_correction_ms: int = 1000
    sensor_noise_std: tuple[float, float, float] = (0.01, 0.01, 0.0)  # d (m), v (m/s), a (m/s^2)
    calibration_confirmation: bool = True
    corrections: bool = True
    timestamps: bool = True
    correct_unconfirmed: bool = False  # True (ours, not the paper's): an unconfirmed calibration triggers a correction at once
    repair_lost_status: bool = True  # the leader's echoed timestamp shows a lost status: a correction at once

    def __post_init__(self) -> None:
        def whole(value) -> bool:
            return isinstance(value, int) and not isinstance(value, bool)

        noise = self.sensor_noise_std
        noise_ok = (isinstance(noise, tuple) and len(noise) == 3
                    and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0
                            for x in noise))
        threshold_ok = (isinstance(self.threshold, (int, float)) and not isinstance(self.threshold, bool)
                        and math.isfinite(self.threshold) and self.threshold > 0)
        timeout = self.confirmation_timeout_ms
        checks = (
            ("t_model_ms", whole(self.t_model_ms) and self.t_model_ms >= 1, "must be an integer >= 1"),
            ("check_every_ms", whole(self.check_every_ms) and self.check_every_ms >= 1, "must be an integer >= 1"),
            ("threshold", threshold_ok, "must be a finite number > 0"),
            ("lms_window", whole(self.lms_window) and self.lms_window >= 3,
             "must be an integer >= 3 (three unknowns per row of the model)"),
            ("lms_ridge", isinstance(self.lms_ridge, (int, float)) and not isinstance(self.lms_ridge, bool)
             and math.isfinite(self.lms_ridge) and self.lms_ridge >= 0, "must be a finite number >= 0"),
            ("confirmation_timeout_ms", whole(timeout) and 2 <= timeout < self.t_model_ms,
             "must be an integer >= 2 (a confirmation leaves 1 ms after the calibration arrives) and below "
             "t_model_ms (one calibration in flight at a time)"),
            ("confirmation_repeats", whole(self.confirmation_repeats) and self.confirmation_repeats >= 1,
             "must be an integer >= 1"),
            ("t_correction_ms", whole(self.t_correction_ms) and self.t_correction_ms >= 1, "must be an integer >= 1"),
            ("sensor_noise_std", noise_ok, "must be a tuple of three finite numbers >= 0 (d, v, a)"),
            ("calibration_confirmation", isinstance(self.calibration_confirmation, bool), "must be a bool"),
            ("corrections", isinstance(self.corrections, bool), "must be a bool"),
            ("timestamps", isinstance(self.timestamps, bool), "must be a bool"),
            ("correct_unconfirmed", isinstance(self.correct_unconfirmed, bool), "must be a bool"),
            ("repair_lost_status", isinstance(self.repair_lost_status, bool), "must be a bool"),
        )
        for name, ok, message in checks:
            if not ok:
                raise ValueError(f"PredictiveConfig.{name}: {message} (got {getattr(self, name)!r})")
