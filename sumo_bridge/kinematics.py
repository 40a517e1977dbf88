"""The SUMO-free world of ARCHITECTURE.md: N point masses in 3-D, stepped 1 ms at a time (the paper's
UAV formation: 10 UAVs, accelerations in [-4, 4] m/s^2 per axis, a leader on a velocity profile).

Each step applies one acceleration per vehicle, constant over the step:

- a follower (no profile): its last commanded 3-vector, held until the next command (zero-order hold,
  initially zero; None keeps it). A scalar command is an acceleration along the vehicle's direction of
  travel when the command arrives (the zero vector at rest), held from then on as that 3-vector.
- a leader: its profile at the middle of the step, a(t_mid), t_mid = (k + 1/2) STEP_S (midpoint rule);
  a scalar acts along the leader's current direction of travel, a 3-vector per axis.

Each axis is clipped to the vehicle's accel_limits_mps2 (a safety layer: the protocol already rejects
out-of-limit commands), then the step is integrated exactly for constant acceleration:

    p <- p + v dt + a dt^2 / 2,    v <- v + a dt,    dt = STEP_S

The gap to the vehicle in front (VehicleSpec.front) is the centre distance minus the vehicle length;
a gap <= 0 is reported as a collision in that step (vehicles pass through each other: nothing stops).
"""
from __future__ import annotations

import math

import numpy as np

from sumo_bridge.protocol import WorldState
from sumo_bridge.world import STEP_S, WorldSpec


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows' norms and unit vectors of v (N, 3), zero rows where a row is zero."""
    speed = np.sqrt(np.einsum("ij,ij->i", v, v))
    return speed, np.divide(v, speed[:, None], out=np.zeros_like(v), where=speed[:, None] > 0)


class KinematicWorld:
    """3-D point masses under held commands (followers) and profiles (leaders), 1 ms per step."""

    def __init__(self, spec: WorldSpec):
        """Check the spec (ValueError naming the vehicle and field) and prepare the arrays."""
        if spec.kind != "kinematics":
            raise ValueError(f"world kind {spec.kind!r}: KinematicWorld runs 'kinematics'")
        self.spec = spec
        ids = [v.vehicle for v in spec.vehicles]
        if len(set(ids)) != len(ids):
            raise ValueError(f"vehicle: duplicate ids in {ids}")
        self._row = {vehicle: row for row, vehicle in enumerate(ids)}
        for v in spec.vehicles:
            if v.front != -1 and (v.front not in self._row or v.front == v.vehicle):
                raise ValueError(f"vehicle {v.vehicle}: field 'front': {v.front} is not another vehicle of {ids}")
            for name in ("position_m", "velocity_mps"):
                value = np.asarray(getattr(v, name), dtype=float)
                if value.shape != (3,) or not np.all(np.isfinite(value)):
                    raise ValueError(f"vehicle {v.vehicle}: field '{name}': expected 3 finite numbers, got {value}")
            low, high = v.accel_limits_mps2
            if not low <= high:
                raise ValueError(f"vehicle {v.vehicle}: field 'accel_limits_mps2': low {low} > high {high}")
        self._ids = np.array(ids, dtype=np.int32)
        self._front = np.array([v.front for v in spec.vehicles], dtype=np.int32)
        self._front_row = np.array([self._row.get(f, r) for r, f in enumerate(self._front.tolist())])
        self._no_front = self._front == -1
        limits = np.array([v.accel_limits_mps2 for v in spec.vehicles], dtype=float).reshape(-1, 2)
        self._low, self._high = limits[:, :1], limits[:, 1:]
        self._leaders = [(row, v.profile) for row, v in enumerate(spec.vehicles) if v.profile is not None]
        self._lane = np.full(len(ids), -1, dtype=np.int32)
        for array in (self._ids, self._front, self._lane):
            array.flags.writeable = False  # shared by every state
        self._k = None

    def start(self) -> WorldState:
        """Place every vehicle at its spec's position and velocity; the state at k = 0."""
        self._k = 0
        self._p = np.array([v.position_m for v in self.spec.vehicles], dtype=float).reshape(-1, 3)
        self._v = np.array([v.velocity_mps for v in self.spec.vehicles], dtype=float).reshape(-1, 3)
        self._held = np.zeros_like(self._v)  # followers' zero-order-hold accelerations
        return self._state(np.zeros_like(self._v))

    def step(self, commands: dict) -> WorldState:
        """Apply {vehicle: 3-vector | scalar | None} to the followers, advance 1 ms, return state k + 1."""
        if self._k is None:
            raise RuntimeError("KinematicWorld.step before start")
        heading = self._heading  # direction of travel at k
        for vehicle, command in commands.items():
            if command is None:
                continue
            row = self._row.get(vehicle)
            if row is None:
                raise ValueError(f"vehicle {vehicle}: field 'vehicle': not in this world")
            if self.spec.vehicles[row].profile is not None:
                raise ValueError(f"vehicle {vehicle}: field 'accel_mps2': a leader follows its profile, "
                                 f"it takes no command (got {command!r})")
            a = np.asarray(command, dtype=float)
            if a.shape not in ((), (3,)) or not all(map(math.isfinite, a.reshape(-1).tolist())):
                raise ValueError(f"vehicle {vehicle}: field 'accel_mps2': expected a finite number or three, "
                                 f"got {command!r}")
            self._held[row] = heading[row] * a if a.ndim == 0 else a
        a = self._held.copy()
        t_mid = (self._k + 0.5) * STEP_S
        for row, profile in self._leaders:
            value = profile.accel(t_mid)
            a[row] = heading[row] * value if np.ndim(value) == 0 else value
        np.clip(a, self._low, self._high, out=a)
        self._p = self._p + self._v * STEP_S + (0.5 * STEP_S**2) * a
        self._v = self._v + a * STEP_S
        self._k += 1
        return self._state(a)

    def close(self) -> None:
        """Nothing to release (idempotent)."""

    def _state(self, a: np.ndarray) -> WorldState:
        """The WorldState of the current k, with `a` the acceleration applied over the last step."""
        speed, self._heading = _unit(self._v)
        self._p.flags.writeable = self._v.flags.writeable = False  # shared with the world: read-only
        gap = np.sqrt(np.sum((self._p[self._front_row] - self._p) ** 2, axis=1)) - self.spec.vehicle_length_m
        gap[self._no_front] = np.nan
        hit = np.flatnonzero(gap <= 0)
        return WorldState(
            k=self._k, ids=self._ids, position_m=self._p, velocity_mps=self._v, speed_mps=speed,
            accel_mps2=np.einsum("ij,ij->i", a, self._heading), heading_rad=np.arctan2(self._v[:, 1], self._v[:, 0]),
            lane=self._lane, gap_m=gap, front=self._front,
            collisions=tuple((int(self._ids[i]), int(self._front[i])) for i in hit))
