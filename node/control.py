"""Vehicle controllers: pure functions of the states they are given (as in Plexe), no sockets.

`GapKeeping` is the simple on-board controller a follower can run on its own sensors (the gap and the
vehicle ahead's speed, as a radar sees them): the constant-spacing law
    a = k_gap (gap - d_desired) + k_speed (v_front - v),
clipped to the vehicle's acceleration limits. With k_gap = 0.45 s^-2 and k_speed = 1.2 s^-1 the gap
error obeys e'' + 1.2 e' + 0.45 e = (the leader's acceleration): natural frequency 0.67 rad/s, damping
0.89, so a 2.44 m/s^2 leader ramp pulls the gap ~5.4 m short at worst (constant spacing is not
string stable over long platoons; the paper's CACC law, `Cacc` below, is).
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


@dataclass(frozen=True)
class Cacc:
    """The paper's CACC law (eq. "control"), run by the leader for each follower n:

        a_des,n = w1 (d_des - d_n) + w2 (v_n - v_{n-1}) + w3 (v_n - v_1) + w4 a_des,n-1 + w5 a_des,1

    on the recovered statuses (d_n: gap of n to the vehicle ahead; v: speeds; 1 is the leader).
    The weights are Rajamani's string-stable CACC as Plexe implements it (the controller of the
    paper's reference [vuk18]): with C1 = 0.5, xi = 1, omega_n = 0.2 rad/s,
        w1 = -omega_n^2 = -0.04, w2 = -(2 xi - C1 (xi + sqrt(xi^2 - 1))) omega_n = -0.3,
        w3 = -C1 (xi + sqrt(xi^2 - 1)) omega_n = -0.1, w4 = 1 - C1 = 0.5, w5 = C1 = 0.5.
    (Rajamani's spacing error is d_des - d_n, the paper's first term, so a gap too small brakes.)"""

    desired_gap_m: float
    accel_limits_mps2: tuple[float, float]
    c1: float = 0.5
    xi: float = 1.0
    omega_n: float = 0.2

    @property
    def weights(self) -> tuple[float, float, float, float, float]:
        root = self.xi + math.sqrt(self.xi**2 - 1)
        return (-self.omega_n**2, -(2 * self.xi - self.c1 * root) * self.omega_n, -self.c1 * root * self.omega_n,
                1 - self.c1, self.c1)

    def accel(self, gap_m: float, speed_mps: float, front_speed_mps: float, leader_speed_mps: float,
              front_accel_des_mps2: float, leader_accel_mps2: float) -> float:
        """a_des,n (m/s^2), clipped to the vehicle's limits."""
        w1, w2, w3, w4, w5 = self.weights
        a = (w1 * (self.desired_gap_m - gap_m) + w2 * (speed_mps - front_speed_mps) + w3 * (speed_mps - leader_speed_mps)
             + w4 * front_accel_des_mps2 + w5 * leader_accel_mps2)
        low, high = self.accel_limits_mps2
        return min(max(a, low), high)
