"""Leader motion profiles: the acceleration a platoon or formation leader follows, as a function of
time. The bridge applies a profile like any commanded acceleration, at the middle of each 1 ms step
(midpoint rule), so the leader's speed tracks the profile's integral to O(dt^2) per step.

Presets from the paper (../shared/paper, §3 and §4):

- `paper_highway` (§4, Fig. "sumoRes"): enter at 10 m/s, accelerate to 22.2 m/s in 5 s; from 15 s
  decelerate to 9.7 m/s in 5 s; then accelerate to 22.2 m/s in 15 s. Piecewise-constant accelerations
  2.44, -2.5 and 0.833 m/s^2, inside the paper's limits [-2.94, 4].
- `sdr2_pulse` (§3, eq. "acc"): a(t) = c (2478 - t)(t - 478) for 478 <= t <= 2478 ms. The paper prints
  c = 4 m/s^2 without normalising the parabola (its peak would be 4e6 m/s^2); we implement the evident
  intent, a parabolic pulse whose peak is 4 m/s^2: a(t) = 4 (2478 - t)(t - 478) / 1000^2.
- `hil3_pulse` (§3, eq. "acc2"): likewise 4 (4000 - t)(t - 2400) / 800^2 for 2400 <= t <= 4000 ms.

Benchmark profiles of Plexe (Segata et al., the platooning extension of Veins), so string stability
can be compared with its controllers' published runs:

- `sinusoid`: v(t) = 100 km/h + 10 km/h sin(2 pi 0.2 Hz t) (Plexe's sinusoidal scenario:
  leaderOscillationFrequency 0.2 Hz, oscillationAmplitude 10 km/h), i.e. a(t) = 2 pi 0.2 (10 / 3.6)
  cos(2 pi 0.2 t), peak 3.49 m/s^2. The platoon should enter at 100 km/h (its speed_mps 27.78). Under
  the paper's limits [-2.94, 4] the bridge clips the braking half-waves (`clipped`, said at `hil run`).
- `emergency_braking`: cruise until 5 s, then brake at 8 m/s^2 (Plexe's braking scenario) until
  stopped (the world holds a speed at zero). 8 m/s^2 is beyond the paper's -2.94 m/s^2 limit: the
  bridge clips it to the scenario's, and `hil run` says so.

Tables give a speed (or, in 3-D, a velocity) against time, linear in between; the acceleration is
each segment's slope. A profile never looks at the vehicle: it is a pure function of t.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PRESETS = ("constant", "paper_highway", "sdr2_pulse", "hil3_pulse", "sinusoid", "emergency_braking")

SINUSOID_HZ, SINUSOID_AMPLITUDE_MPS, SINUSOID_MEAN_MPS = 0.2, 10.0 / 3.6, 100.0 / 3.6
BRAKING_START_S, BRAKING_MPS2 = 5.0, 8.0


@dataclass(frozen=True)
class SpeedTable:
    """Piecewise-linear speed (or velocity, one column per axis) against time; constant outside."""

    times_s: np.ndarray
    values: np.ndarray  # (n,) or (n, 3)

    def accel(self, t_s: float):
        i = int(np.searchsorted(self.times_s, t_s, side="right")) - 1
        if i < 0 or i >= len(self.times_s) - 1:
            return np.zeros_like(self.values[0]) if self.values.ndim == 2 else 0.0
        slope = (self.values[i + 1] - self.values[i]) / (self.times_s[i + 1] - self.times_s[i])
        return slope if self.values.ndim == 2 else float(slope)


_PAPER_HIGHWAY = SpeedTable(np.array([0.0, 5.0, 15.0, 20.0, 35.0]), np.array([10.0, 22.2, 22.2, 9.7, 22.2]))


def _pulse(t_ms: float, start_ms: float, stop_ms: float, peak_mps2: float) -> float:
    if not start_ms <= t_ms <= stop_ms:
        return 0.0
    half = (stop_ms - start_ms) / 2
    return peak_mps2 * (stop_ms - t_ms) * (t_ms - start_ms) / half**2


@dataclass(frozen=True)
class LeaderProfile:
    """The leader's acceleration a(t) (m/s^2): a preset name, or a speed/velocity table."""

    name: str
    table: SpeedTable | None = None

    def accel(self, t_s: float):
        if self.table is not None:
            return self.table.accel(t_s)
        t_ms = t_s * 1e3
        if self.name == "constant":
            return 0.0
        if self.name == "paper_highway":
            return _PAPER_HIGHWAY.accel(t_s)
        if self.name == "sdr2_pulse":
            return _pulse(t_ms, 478.0, 2478.0, 4.0)
        if self.name == "hil3_pulse":
            return _pulse(t_ms, 2400.0, 4000.0, 4.0)
        if self.name == "sinusoid":
            omega = 2.0 * np.pi * SINUSOID_HZ
            return float(omega * SINUSOID_AMPLITUDE_MPS * np.cos(omega * t_s))
        if self.name == "emergency_braking":
            return -BRAKING_MPS2 if t_s >= BRAKING_START_S else 0.0
        raise ValueError(f"unknown leader profile {self.name!r} (presets: {', '.join(PRESETS)})")


    def extremes(self) -> tuple[float, float]:
        """(lowest, highest) acceleration the profile asks for (m/s^2; per axis for a velocity table)."""
        if self.table is not None:
            t = self.table.times_s
            slopes = np.diff(self.table.values, axis=0) / np.diff(t).reshape(-1, *[1] * (self.table.values.ndim - 1))
            return float(np.min(slopes, initial=0.0)), float(np.max(slopes, initial=0.0))
        if self.name == "sinusoid":
            peak = 2.0 * np.pi * SINUSOID_HZ * SINUSOID_AMPLITUDE_MPS
            return -peak, peak
        if self.name == "emergency_braking":
            return -BRAKING_MPS2, 0.0
        samples = [self.accel(t_ms * 1e-3) for t_ms in range(0, 60_000, 10)]
        return float(min(samples)), float(max(samples))


def clipping_notice(profile: LeaderProfile, accel_limits_mps2: tuple[float, float]) -> str | None:
    """What the bridge's clipping to the scenario's acceleration limits does to a profile, or None."""
    low, high = profile.extremes()
    lo_limit, hi_limit = accel_limits_mps2
    if low >= lo_limit and high <= hi_limit:
        return None
    return (f"leader profile {profile.name!r} asks for {low:.2f} .. {high:.2f} m/s^2; the world's limits "
            f"[{lo_limit:g}, {hi_limit:g}] clip it (world.accel_limits_mps2)")


def make_profile(name: str, table=()) -> LeaderProfile:
    """A profile from scenario fields: a preset, or "speed_table" with rows (t_s, speed) or (t_s, vx, vy, vz)."""
    if name == "speed_table":
        rows = np.asarray(table, dtype=float)
        if rows.ndim != 2 or rows.shape[0] < 2 or rows.shape[1] not in (2, 4):
            raise ValueError("profile_table: needs at least two rows of (t_s, speed) or (t_s, vx, vy, vz)")
        if np.any(np.diff(rows[:, 0]) <= 0):
            raise ValueError("profile_table: times must increase")
        values = rows[:, 1] if rows.shape[1] == 2 else rows[:, 1:]
        return LeaderProfile(name, SpeedTable(rows[:, 0], values))
    if name not in PRESETS:
        raise ValueError(f"leader_profile: unknown {name!r} (one of {', '.join(PRESETS)}, speed_table)")
    return LeaderProfile(name)
