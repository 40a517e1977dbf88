"""What one vehicle process is told to do: the launcher derives it from the scenario."""
from __future__ import annotations

from dataclasses import dataclass, field

from node.app import AppConfig
from node.control import GapKeeping
from node.formation import FormationConfig
from node.mac import MacConfig
from node.traffic import TrafficConfig
from radio.sidelink.pool import SubchannelConfig


@dataclass(frozen=True)
class NodeConfig:
    """One vehicle's run: identity, duration, radio settings, traffic."""

    node_id: int
    duration_ms: int
    seed: int
    bandwidth_mhz: int
    pool: SubchannelConfig
    tx_power_dbm: float
    peer_timeout_s: float
    traffic: TrafficConfig
    processing_latency_ms: int = 0
    controller: GapKeeping | None = None  # None: this vehicle commands nothing (or there is no bridge)
    world_kind: str = "none"  # what moves the vehicle: none, sumo (lane-bound), kinematics (free 3-D)
    control_period_ms: int = 10  # the bridge takes a command on steps k % period == 0
    app: AppConfig | FormationConfig | None = None  # the platoon (SUMO) or UAV formation (kinematics) application; None: the traffic generator
    mac: MacConfig = field(default_factory=MacConfig)  # used when the application or traffic.scheduler needs a MAC
