"""What the bridge drives: a world of vehicles advanced 1 ms per step, SUMO or kinematic, behind one
small interface (`World`), so the bridge's process loop cannot tell which it has; or a recorded trace
(sumo_bridge.trace), which moves vehicles but takes no commands.

A step applies one acceleration per vehicle (a leader's from its profile, a follower's from its last
command, held until the next one: zero-order hold), advances 1 ms, and returns the new state.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from sumo_bridge.profiles import LeaderProfile
from sumo_bridge.protocol import WorldState

STEP_S = 1e-3


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of the world. `profile` None: its own node commands it (a follower)."""

    vehicle: int
    accel_limits_mps2: tuple[float, float]
    profile: LeaderProfile | None = None
    front: int = -1  # the vehicle ahead in its platoon/formation (kinematic gaps)
    # SUMO: where it enters (sumo_bridge.network.Placement); None: the scenario's route file has it as
    # v<id>, and SUMO drives it (its own car-following and lane changes: the bridge only reads it)
    placement: object | None = None
    # kinematic world: initial position and velocity (m, m/s)
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class WorldSpec:
    """The whole world the bridge runs, derived from a scenario by the launcher."""

    kind: str  # "sumo", "kinematics" or "trace"
    vehicles: tuple[VehicleSpec, ...]
    seed: int = 1
    vehicle_length_m: float = 5.0
    interface: str = "libsumo"  # or "traci" (sumo-gui, a remote SUMO)
    gui: bool = False
    traci_host: str = ""  # non-empty: attach to a SUMO already running there
    traci_port: int = 0
    length_m: float = 1500.0
    lanes_per_direction: int = 2
    two_way: bool = True
    net_file: str = ""
    route_file: str = ""
    sumocfg_file: str = ""
    extra_sumo_args: tuple[str, ...] = field(default=())
    trace_file: str = ""  # kind "trace": the CSV of positions (sumo_bridge.trace)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(v.vehicle for v in self.vehicles)


class World(Protocol):
    """A world the bridge can step (SumoWorld, KinematicWorld, TraceWorld). Its states' `present` mask
    says which vehicles are on the road (protocol); one that does not move vehicles in and out keeps
    every vehicle present."""

    spec: WorldSpec

    def start(self) -> WorldState:
        """Load the world and return its state at subframe 0."""

    def step(self, commands: dict) -> WorldState:
        """Apply {vehicle: acceleration} to the followers (leaders use their profiles), advance 1 ms."""

    def close(self) -> None:
        """Release the simulator (idempotent)."""


def make_world(spec: WorldSpec, work_dir: Path) -> World:
    """The world a spec names; SUMO files it has to build go into work_dir."""
    if spec.kind == "sumo":
        from sumo_bridge.sumo import SumoWorld

        return SumoWorld(spec, work_dir)
    if spec.kind == "kinematics":
        from sumo_bridge.kinematics import KinematicWorld

        return KinematicWorld(spec)
    if spec.kind == "trace":
        from sumo_bridge.trace import TraceWorld

        return TraceWorld(spec)
    raise ValueError(f"world kind {spec.kind!r}: expected 'sumo', 'kinematics' or 'trace'")
