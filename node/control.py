"""Vehicle controllers: pure functions of the states they are given (as in Plexe), no sockets.

`GapKeeping` is the simple on-board controller a follower can run on its own sensors (the gap and the
vehicle ahead's speed, as a radar sees them): the constant-spacing law
    a = k_gap (gap - d_desired) + k_speed (v_front - v),
clipped to the vehicle's acceleration limits. With k_gap = 0.45 s^-2 and k_speed = 1.2 s^-1 the gap
error obeys e'' + 1.2 e' + 0.45 e = (the leader's acceleration): natural frequency 0.67 rad/s, damping
0.89, so a 2.44 m/s^2 leader ramp pulls the gap ~5.4 m short at worst (constant spacing is not
string stable over long platoons; the paper's CACC law comes with the predictive layer).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GapKeeping:
    """Constant-spacing gap keeping on the vehicle's own sensing (gap, speed, speed of the vehicle ahead)."""

    desired_gap_m: float
    gap_gain: float
    speed_gain: float
    accel_limits_mps2: tuple[float, float]

    def accel(self, gap_m: float, speed_mps: float, front_speed_mps: float) -> float:
        """Commanded acceleration (m/s^2); 0 without a vehicle ahead (NaN gap)."""
        if math.isnan(gap_m):
            return 0.0
        a = self.gap_gain * (gap_m - self.desired_gap_m) + self.speed_gain * (front_speed_mps - speed_mps)
        low, high = self.accel_limits_mps2
        return min(max(a, low), high)

    def accel_vector(self, gap_m: float, toward_front: np.ndarray, velocity_mps: np.ndarray,
                     front_velocity_mps: np.ndarray) -> tuple[float, float, float]:
        """The same law in 3-D (the UAV formation): the gap term pulls along the unit vector toward
        the vehicle ahead, the speed term matches its velocity vector; each axis clipped to the limits."""
        norm = float(np.linalg.norm(toward_front))
        if math.isnan(gap_m) or norm == 0.0:
            return (0.0, 0.0, 0.0)
        a = self.gap_gain * (gap_m - self.desired_gap_m) * toward_front / norm + self.speed_gain * (
            front_velocity_mps - velocity_mps)
        low, high = self.accel_limits_mps2
        return tuple(float(x) for x in np.clip(a, low, high))
