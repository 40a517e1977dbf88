"""Scenarios: TOML files into validated, frozen dataclasses.

Every key is checked: an unknown key, a wrong type or an impossible value raises ScenarioError naming
the key by its dotted path (for example `vehicles[2].position_m`). `--set key=value` overrides use the
same paths, so a sweep can change any field from the command line.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import re
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from node.mac import MacConfig
from node.predictive import PredictiveConfig
from node.smart import SmartConfig
from node.traffic import TrafficConfig

# A spinning wait (run.wait) polls for up to this long before it blocks: longer than a lockstep
# subframe's usual reply time with traffic (~2 ms), short enough that a stalled peer costs little CPU.
SPIN_WAIT_S = 0.002
# Bounds of what a run can take (issue 10): beyond them a process would crash or stall later, so the
# loader refuses them, naming the key. Positions within 100 km of the origin (the longest road), speeds
# up to 100 m/s (360 km/h, 720 km/h relative), timeouts up to an hour, seeds a numpy SeedSequence
# takes, vehicle processes up to MAX_VEHICLES (`hil run` also checks the machine's memory).
MAX_COORDINATE_M = 100_000.0
MAX_SPEED_MPS = 100.0
MAX_PEER_TIMEOUT_S = 3600.0
MAX_SEED = 2**63 - 1
MAX_VEHICLES = 1024
MAX_NAME_CHARS = 100
PHY_LEVELS = ("iq", "abstract")
MIN_HEADWAY_M = 5.0  # a vehicle's length plus nothing: the densest a lane can be
HIGHWAY_STREAM = 0x484957  # SeedSequence tag of the highway's placement


class ScenarioError(ValueError):
    """A scenario that cannot run, with the dotted path of the offending key."""


@dataclass(frozen=True)
class RunConfig:
    """How long, how timed, and how patient the run is."""

    duration_ms: int = 1000
    seed: int = 1
    mode: str = "lockstep"  # lockstep: as fast as the processes go; paced: against the wall clock
    peer_timeout_s: float = 10.0  # a process silent this long ends the run
    progress_every_ms: int = 100
    # How the processes wait for each other: spin (poll + sched_yield for up to SPIN_WAIT_S, then block),
    # block, or auto = spin when the testbed has at most 3 processes per CPU (`spin_wait_s`).
    wait: str = "auto"
    plots: bool = True  # the run's figures (*.png); a sweep's many runs may leave them out (run.plots=false)

    def _validate(self, at: str) -> None:
        _require(self.duration_ms >= 1, f"{at}.duration_ms", "must be at least 1")
        _require(self.mode in ("lockstep", "paced"), f"{at}.mode", "must be 'lockstep' or 'paced'")
        _require(self.wait in ("auto", "spin", "block"), f"{at}.wait", "must be 'auto', 'spin' or 'block'")
        _require(0 < self.peer_timeout_s <= MAX_PEER_TIMEOUT_S, f"{at}.peer_timeout_s",
                 f"must be positive and at most {MAX_PEER_TIMEOUT_S:g} s")
        _require(0 <= self.seed <= MAX_SEED, f"{at}.seed", f"must be in 0..{MAX_SEED} (2^63 - 1)")
        _require(self.duration_ms <= 2**40, f"{at}.duration_ms", "must be at most 2^40 ms")
        _require(self.progress_every_ms >= 1, f"{at}.progress_every_ms", "must be at least 1")


@dataclass(frozen=True)
class RadioConfig:
    """The carrier and pool every vehicle shares (36.213 §14.1.5 pool, paper Table 1 defaults)."""

    bandwidth_mhz: int = 20
    carrier_hz: float = 5.9e9
    n_subchannels: int = 2
    subchannel_size_rb: int = 26
    tx_power_dbm: float = 23.0
    noise_figure_db: float = 9.0
    # "iq": the testbed (emulator and vehicle processes, waveforms); "abstract": the system level
    # (hil/system.py: one process, the PHY abstraction's SINR and BLER tables in place of waveforms).
    phy: str = "iq"
    # The abstraction's interference sum with every transmitter's in-band emission into the RBs it
    # does not occupy (radio/abstraction/inband_emission.py: 36.101's model as the 3GPP V2X
    # evaluations use it); the IQ level's transmitters are ideal, so it needs phy = "abstract".
    inband_emission: bool = False

    def _validate(self, at: str) -> None:
        _require(self.phy in PHY_LEVELS, f"{at}.phy", f"must be one of {PHY_LEVELS}")
        _require(not self.inband_emission or self.phy == "abstract", f"{at}.inband_emission",
                 'the 36.101 emission model is the PHY abstraction\'s: it needs phy = "abstract" (the IQ '
                 "level's transmitters are ideal)")
        _require(self.bandwidth_mhz in (10, 20), f"{at}.bandwidth_mhz", "must be 10 or 20")
        _require(1e8 <= self.carrier_hz <= 1e11, f"{at}.carrier_hz", "must be between 100 MHz and 100 GHz")
        _require(-30 <= self.tx_power_dbm <= 33, f"{at}.tx_power_dbm", "must be between -30 and 33 dBm")
        _require(0 <= self.noise_figure_db <= 30, f"{at}.noise_figure_db", "must be between 0 and 30 dB")
        try:
            self.pool()
        except ValueError as error:
            raise ScenarioError(f"{at}: {error}") from None

    def pool(self):
        from radio.sidelink.pool import SubchannelConfig

        n_rb = 100 if self.bandwidth_mhz == 20 else 50
        return SubchannelConfig(n_subchannels=self.n_subchannels, subchannel_size_rb=self.subchannel_size_rb, n_rb=n_rb)


@dataclass(frozen=True)
class ChannelConfig:
    """Per-link propagation: path loss model, shadowing, small-scale fading (see radio/channel)."""

    path_loss: str = "tr36885_highway"
    shadowing: bool = True
    fading: str = "none"  # none, rayleigh, rician, epa, eva, etu
    doppler_spectrum: str = "clarke"  # clarke (one end moving) or v2v (both, Akki & Haber; radio/channel/fading.py)
    k_factor_db: float = 10.0
    propagation_delay: bool = True
    cfo: bool = True

    def _validate(self, at: str) -> None:
        from radio.channel.pathloss import PATH_LOSS_MODELS

        _require(self.path_loss in PATH_LOSS_MODELS, f"{at}.path_loss", f"must be one of {sorted(PATH_LOSS_MODELS)}")
        from radio.channel.fading import DOPPLER_SPECTRA, FADING_MODELS

        fadings = ("none", *FADING_MODELS)
        _require(self.fading in fadings, f"{at}.fading", f"must be one of {fadings}")
        _require(self.doppler_spectrum in DOPPLER_SPECTRA, f"{at}.doppler_spectrum", f"must be one of {DOPPLER_SPECTRA}")


@dataclass(frozen=True)
class WorldConfig:
    """What moves the vehicles (sumo_bridge): nothing (constant velocity from [[vehicles]]), real SUMO,
    or the SUMO-free 3-D kinematic world. Paper §4 defaults: 1500 m two-way highway, two lanes per
    direction, 5 m vehicles, accelerations in [-2.94, 4] m/s^2."""

    kind: str = "none"  # none, sumo, kinematics, trace
    interface: str = "libsumo"  # libsumo (in-process) or traci (sumo-gui, a remote SUMO)
    gui: bool = False  # sumo-gui through TraCI (needs a display)
    traci_host: str = ""  # attach to a SUMO already running there (started with --remote-port)
    traci_port: int = 8813
    length_m: float = 1500.0
    lanes_per_direction: int = 2
    two_way: bool = True
    net_file: str = ""  # an existing network instead of the built highway (relative to the scenario)
    route_file: str = ""  # more SUMO traffic to load with it
    sumocfg_file: str = ""  # or a whole SUMO configuration
    vehicle_length_m: float = 5.0
    accel_limits_mps2: tuple[float, float] = (-2.94, 4.0)
    trajectory_every_ms: int = 10
    control_period_ms: int = 10  # vehicles command an acceleration every this many steps (held between)
    trace_file: str = ""  # kind "trace": t_ms,vehicle,x_m,y_m,z_m rows (sumo_bridge.trace; relative to the scenario)

    def _validate(self, at: str) -> None:
        _require(1 <= self.control_period_ms <= 1000, f"{at}.control_period_ms", "must be in 1..1000")
        _require(self.kind in ("none", "sumo", "kinematics", "trace"), f"{at}.kind",
                 "must be 'none', 'sumo', 'kinematics' or 'trace'")
        _require(bool(self.trace_file) == (self.kind == "trace"), f"{at}.trace_file",
                 "a trace world needs its trace_file" if self.kind == "trace" else "only a trace world reads a trace_file")
        _require(self.interface in ("libsumo", "traci"), f"{at}.interface", "must be 'libsumo' or 'traci'")
        _require(not self.traci_host or self.interface == "traci", f"{at}.traci_host", "needs interface = 'traci'")
        _require(0 < self.traci_port < 65536, f"{at}.traci_port", "must be a TCP port")
        _require(10 <= self.length_m <= 100_000, f"{at}.length_m", "must be between 10 m and 100 km")
        _require(1 <= self.lanes_per_direction <= 8, f"{at}.lanes_per_direction", "must be in 1..8")
        _require(0 <= self.vehicle_length_m <= 30, f"{at}.vehicle_length_m", "must be in 0..30 m")
        low, high = self.accel_limits_mps2
        _require(low < 0 < high, f"{at}.accel_limits_mps2", "must be [low, high] with low < 0 < high")
        _require(self.trajectory_every_ms >= 1, f"{at}.trajectory_every_ms", "must be at least 1")
        for name in ("net_file", "route_file", "sumocfg_file", "trace_file"):
            path = getattr(self, name)
            _require(not path or Path(path).is_file(), f"{at}.{name}", f"no such file: {path}")
        _require(not (self.sumocfg_file and self.net_file), f"{at}.sumocfg_file", "give a sumocfg_file or a net_file, not both")


@dataclass(frozen=True)
class HighwayConfig:
    """A road filled by density (TR 36.885 Annex A.1.2 freeway: 3 lanes per direction, 4 m lanes, vehicles
    dropped per lane uniformly at random, i.e. a Poisson process conditioned on the count; a straight
    road of length_m whose ends wrap around, so nobody leaves and interference is the same everywhere).
    With density_veh_per_km > 0 the loader makes the [[vehicles]] (ids 1..N) moving at their lane's
    speed in x (+x one way, -x the other), at constant velocity (no world)."""

    density_veh_per_km: float = 0.0  # over all lanes of both directions; 0: no generated road
    length_m: float = 2000.0
    lanes_per_direction: int = 3
    lane_width_m: float = 4.0
    two_way: bool = True
    lane_speeds_kmh: tuple[float, ...] = (70.0, 70.0, 70.0)  # per lane, slowest lane first; both directions
    wrap_around: bool = True

    def _validate(self, at: str) -> None:
        _require(0 <= self.density_veh_per_km <= 1000, f"{at}.density_veh_per_km", "must be in 0..1000 vehicles/km")
        _require(100 <= self.length_m <= 100_000, f"{at}.length_m", "must be between 100 m and 100 km")
        _require(1 <= self.lanes_per_direction <= 8, f"{at}.lanes_per_direction", "must be in 1..8")
        _require(2 <= self.lane_width_m <= 6, f"{at}.lane_width_m", "must be in 2..6 m")
        _require(len(self.lane_speeds_kmh) == self.lanes_per_direction, f"{at}.lane_speeds_kmh",
                 f"needs one speed per lane ({self.lanes_per_direction}), got {len(self.lane_speeds_kmh)}")
        _require(all(0 <= v <= MAX_SPEED_MPS * 3.6 for v in self.lane_speeds_kmh), f"{at}.lane_speeds_kmh",
                 f"speeds must be in 0..{MAX_SPEED_MPS * 3.6:g} km/h")
        if self.density_veh_per_km > 0:
            n = self.vehicle_count()
            _require(2 <= n <= MAX_VEHICLES, f"{at}.density_veh_per_km",
                     f"{self.density_veh_per_km:g} vehicles/km on {self.length_m:g} m make {n} vehicles; "
                     f"the road holds 2..{MAX_VEHICLES}")
            per_lane_m = self.length_m / -(-n // self.n_lanes)
            _require(per_lane_m >= MIN_HEADWAY_M, f"{at}.density_veh_per_km",
                     f"{self.density_veh_per_km:g} vehicles/km leave {per_lane_m:.1f} m per vehicle in a lane, "
                     f"less than the {MIN_HEADWAY_M:g} m a vehicle needs: the density does not fit the road")

    @property
    def n_lanes(self) -> int:
        return self.lanes_per_direction * (2 if self.two_way else 1)

    def vehicle_count(self) -> int:
        return round(self.density_veh_per_km * self.length_m / 1000.0)

    def vehicles(self, seed: int) -> list[dict]:
        """The [[vehicles]] tables of the road: lane by lane (lane 0 the slowest, the +x direction
        first), positions uniform on the lane, seeded by run.seed."""
        import numpy as np

        n = self.vehicle_count()
        rng = np.random.default_rng(np.random.SeedSequence((seed, HIGHWAY_STREAM)))
        lanes = np.arange(n) % self.n_lanes  # as even a share per lane as the count allows
        out = []
        for lane in range(self.n_lanes):
            direction = 1.0 if lane < self.lanes_per_direction else -1.0
            index = lane % self.lanes_per_direction
            # +x lanes from y = lane_width / 2 outwards, -x lanes mirrored on the other side of the median
            y = direction * (index + 0.5) * self.lane_width_m
            speed = self.lane_speeds_kmh[index] / 3.6
            for x in np.sort(rng.uniform(0.0, self.length_m, int(np.sum(lanes == lane)))):
                out.append({"id": len(out) + 1, "position_m": [float(x), float(y), 1.5],
                            "velocity_mps": [direction * speed, 0.0, 0.0]})
        return out


@dataclass(frozen=True)
class PlatoonConfig:
    """A platoon (SUMO) or formation (kinematic world): leader first. In SUMO the vehicles enter one
    lane at `leader_start_m` (the leader's front bumper, along its first edge), each `gaps_m` (bumper to
    bumper) behind the one ahead, at `speed_mps`. In the kinematic world they start where [[vehicles]]
    puts them; the order gives each vehicle its vehicle in front."""

    vehicles: tuple[int, ...]
    gaps_m: tuple[float, ...] = ()  # one per follower; default 10 m each
    speed_mps: float = 10.0
    lane: int = 0
    direction: str = "forward"  # forward (+x) or backward, on the built highway
    leader_start_m: float = 200.0
    edges: tuple[str, ...] = ()  # the route on a given network (default: the built highway's direction)
    leader_profile: str = "constant"  # sumo_bridge.profiles.PRESETS, speed_table, or commanded
    profile_table: tuple[tuple[float, ...], ...] = ()  # speed_table rows: (t_s, speed) or (t_s, vx, vy, vz)

    def gaps(self) -> tuple[float, ...]:
        return self.gaps_m or (10.0,) * (len(self.vehicles) - 1)

    def _validate(self, at: str) -> None:
        from sumo_bridge.profiles import make_profile

        _require(len(self.vehicles) >= 1, f"{at}.vehicles", "needs at least one vehicle")
        _require(not self.gaps_m or len(self.gaps_m) == len(self.vehicles) - 1, f"{at}.gaps_m",
                 f"needs one gap per follower ({len(self.vehicles) - 1})")
        _require(all(g >= 0 for g in self.gaps()), f"{at}.gaps_m", "must not be negative")
        _require(0 <= self.speed_mps <= 70, f"{at}.speed_mps", "must be in 0..70 m/s")
        _require(self.direction in ("forward", "backward"), f"{at}.direction", "must be 'forward' or 'backward'")
        if self.leader_profile != "commanded":
            try:
                make_profile(self.leader_profile, self.profile_table)
            except ValueError as error:
                raise ScenarioError(f"{at}.{error}") from None


@dataclass(frozen=True)
class FleetConfig:
    """Identical platoons on the built two-way highway (the paper's §4 multi-platoon road): with
    count > 0 the loader makes the [[vehicles]] (ids 1..count x size) and the [[platoons]] itself.
    Platoon p drives in slot p mod (2 x lanes): forward lane 0, backward lane 0, forward lane 1, ...;
    the platoons of one slot follow each other spacing_m apart (last bumper to the next leader), the
    first leader at first_leader_m. `background` vehicles (ids after the platoons') carry the
    generator's traffic ([traffic]; scheduler = "mac" for the Mode 4 MAC) and no application: each
    drives alone on the leaders' profile, so it keeps its distance to the platoons, ahead of the first
    leader of its slot (background vehicle b in slot b mod slots), spacing_m apart."""

    count: int = 0  # platoons; 0: none generated
    size: int = 8  # vehicles per platoon, leader included
    gap_m: float = 5.0  # bumper to bumper at the start
    spacing_m: float = 50.0
    speed_mps: float = 10.0
    first_leader_m: float = 0.0  # 0: as far along the road as the slot's platoons fit
    leader_profile: str = "constant"
    profile_table: tuple[tuple[float, ...], ...] = ()
    background: int = 0  # vehicles with the generator's traffic beside the platoons

    def _validate(self, at: str) -> None:
        _require(0 <= self.count <= MAX_VEHICLES, f"{at}.count", f"must be in 0..{MAX_VEHICLES}")
        _require(1 <= self.size <= MAX_VEHICLES, f"{at}.size", f"must be in 1..{MAX_VEHICLES}")
        _require(self.background >= 0, f"{at}.background", "must not be negative")
        _require(self.count > 0 or not self.background, f"{at}.background",
                 "drives beside the platoons: needs fleet.count > 0 (a road of generator traffic alone is [highway])")
        _require(self.count * self.size + self.background <= MAX_VEHICLES, f"{at}.count",
                 f"{self.count} platoons of {self.size} and {self.background} background vehicles make more "
                 f"than {MAX_VEHICLES} vehicles")
        _require(self.gap_m >= 0 and self.spacing_m >= 0, f"{at}.gap_m", "gaps must not be negative")
        _require(self.first_leader_m >= 0, f"{at}.first_leader_m", "must not be negative")

    def documents(self, world: "WorldConfig") -> tuple[list[dict], list[dict]]:
        """The ([[vehicles]], [[platoons]]) tables of the fleet on the world's built highway."""
        slots = world.lanes_per_direction * (2 if world.two_way else 1)
        length = self.size * world.vehicle_length_m + (self.size - 1) * self.gap_m  # one platoon, end to end
        per_slot = -(-self.count // slots)
        first = self.first_leader_m or per_slot * (length + self.spacing_m) - self.spacing_m
        ahead = -(-self.background // slots) * (world.vehicle_length_m + self.spacing_m)  # the background's rows
        _require(not self.background or first + ahead <= world.length_m, "fleet.background",
                 f"{self.background} vehicles in {slots} lanes reach {first + ahead:g} m: beyond the "
                 f"{world.length_m:g} m road")
        vehicles, platoons = [], []
        for p in range(self.count):
            slot, row = p % slots, p // slots
            ids = list(range(p * self.size + 1, (p + 1) * self.size + 1))
            vehicles += [{"id": i} for i in ids]
            platoons.append(self._platoon(world, ids, slot, first - row * (length + self.spacing_m)))
        for b in range(self.background):  # a platoon of one: no application (AppSection.platoons)
            slot, row = b % slots, b // slots
            vehicles.append({"id": self.count * self.size + b + 1})
            platoons.append(self._platoon(world, [vehicles[-1]["id"]], slot,
                                          first + (row + 1) * (world.vehicle_length_m + self.spacing_m)))
        return vehicles, platoons

    def _platoon(self, world: "WorldConfig", ids: list[int], slot: int, leader_start_m: float) -> dict:
        """The [[platoons]] table of these vehicles in a slot, its leader at leader_start_m."""
        return {"vehicles": ids, "gaps_m": [self.gap_m] * (len(ids) - 1), "speed_mps": self.speed_mps,
                "lane": slot // 2 if world.two_way else slot,
                "direction": "backward" if world.two_way and slot % 2 else "forward",
                "leader_start_m": leader_start_m, "leader_profile": self.leader_profile,
                "profile_table": self.profile_table}


@dataclass(frozen=True)
class ControlConfig:
    """The simple gap-keeping controller of `controller = "gap_keeping"` vehicles (node/control.py)."""

    desired_gap_m: float = 10.0
    gap_gain: float = 0.45
    speed_gain: float = 1.2

    def _validate(self, at: str) -> None:
        _require(self.desired_gap_m >= 0, f"{at}.desired_gap_m", "must not be negative")
        _require(self.gap_gain > 0 and self.speed_gain > 0, f"{at}.gap_gain", "gains must be positive")


@dataclass(frozen=True)
class AppSection:
    """The platoon application (node/app.py): off, the paper's parallel communications, or the
    status-unaware baseline; the leader is the destination, every other vehicle of its platoon a source."""

    mode: str = "none"  # none, predictive, smart (predictive, SMART's policies deciding: [smart]), baseline
    leader: int = -1  # -1: the first vehicle of the first platoon
    platoons: str = "first"  # first: the platoon `leader` leads; all: every [[platoons]] entry of 2+ vehicles runs it
    baseline_interval_ms: int = 10
    control_every_ms: int = 10  # the leader's CACC period (paper: 10 ms)

    def _validate(self, at: str) -> None:
        _require(self.mode in ("none", "predictive", "smart", "baseline"), f"{at}.mode",
                 "must be 'none', 'predictive', 'smart' or 'baseline'")
        _require(self.platoons in ("first", "all"), f"{at}.platoons", "must be 'first' or 'all'")
        _require(self.platoons == "first" or self.leader == -1, f"{at}.leader",
                 "with platoons = 'all' every platoon's first vehicle leads it: leave leader unset")
        _require(1 <= self.baseline_interval_ms <= 1000, f"{at}.baseline_interval_ms", "must be in 1..1000")
        _require(1 <= self.control_every_ms <= 1000, f"{at}.control_every_ms", "must be in 1..1000")


@dataclass(frozen=True)
class FormationSection:
    """The UAV formation application (node/formation.py, paper §5) that [app] runs in the kinematic world:
    each follower's desired offset from the leader per axis and the leader's PD formation law
    (node.formation.FormationControl: its docstring says why these gains are stable)."""

    offsets_m: tuple[tuple[float, ...], ...] = ()  # one [dx, dy, dz] per follower, in formation order; (): the initial ones
    position_gain: float = 4.0  # k_p (1/s^2)
    velocity_gain: float = 4.0  # k_d (1/s)

    def _validate(self, at: str) -> None:
        for i, offset in enumerate(self.offsets_m):
            _require(len(offset) == 3, f"{at}.offsets_m[{i}]", f"must be 3 numbers [dx, dy, dz] (m), got {len(offset)}")
        _require(self.position_gain > 0, f"{at}.position_gain", "must be > 0 (the PD law is stable for positive gains)")
        _require(self.velocity_gain > 0, f"{at}.velocity_gain", "must be > 0 (the PD law is stable for positive gains)")


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle: where it is, how it moves (until a SUMO bridge drives it), its radio impairments."""

    id: int
    position_m: tuple[float, float, float] = (0.0, 0.0, 1.5)
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cfo_ppm: float = 0.0
    processing_latency_ms: int = 0  # the paper's timing misalignment: packets built this late
    traffic: TrafficConfig | None = None  # None: the scenario's [traffic]
    controller: str = "none"  # none, or gap_keeping ([control]) when a world moves the vehicles
    depart_ms: int = 0  # SUMO: enters the road at this subframe (its platoon placement), absent before
    # (a SUMO vehicle in no platoon is the scenario route file's vehicle "v<id>": SUMO drives it, from its
    # departure there to its arrival)

    def position_at(self, subframe: int) -> tuple[float, float, float]:
        """Position (m) at the start of a subframe, moving at constant velocity (no bridge)."""
        t_s = subframe * 1e-3
        return tuple(p + v * t_s for p, v in zip(self.position_m, self.velocity_mps))

    def _validate(self, at: str) -> None:
        _require(0 <= self.id < 65536, f"{at}.id", "must be in 0..65535")
        for name in ("position_m", "velocity_mps"):
            value = getattr(self, name)
            _require(len(value) == 3 and all(math.isfinite(v) for v in value), f"{at}.{name}", "must be 3 finite numbers")
        _require(all(abs(p) <= MAX_COORDINATE_M for p in self.position_m), f"{at}.position_m",
                 f"every coordinate must be within +-{MAX_COORDINATE_M:g} m")
        _require(math.hypot(*self.velocity_mps) <= MAX_SPEED_MPS, f"{at}.velocity_mps",
                 f"the speed must be at most {MAX_SPEED_MPS:g} m/s")
        _require(abs(self.cfo_ppm) <= 10, f"{at}.cfo_ppm", "must be within +-10 ppm")
        _require(0 <= self.processing_latency_ms <= 100, f"{at}.processing_latency_ms", "must be in 0..100")
        _require(self.controller in ("none", "gap_keeping"), f"{at}.controller", "must be 'none' or 'gap_keeping'")
        _require(0 <= self.depart_ms <= 86_400_000, f"{at}.depart_ms", "must be in 0..86400000 (a day)")


@dataclass(frozen=True)
class Scenario:
    """A whole testbed run."""

    name: str = "scenario"
    run: RunConfig = field(default_factory=RunConfig)
    radio: RadioConfig = field(default_factory=RadioConfig)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    vehicles: tuple[VehicleConfig, ...] = ()
    world: WorldConfig = field(default_factory=WorldConfig)
    platoons: tuple[PlatoonConfig, ...] = ()
    control: ControlConfig = field(default_factory=ControlConfig)
    app: AppSection = field(default_factory=AppSection)
    predictive: PredictiveConfig = field(default_factory=PredictiveConfig)
    mac: MacConfig = field(default_factory=MacConfig)
    highway: HighwayConfig = field(default_factory=HighwayConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    smart: SmartConfig = field(default_factory=SmartConfig)
    formation: FormationSection = field(default_factory=FormationSection)

    def _validate(self, at: str) -> None:
        _require(bool(_NAME.fullmatch(self.name)) and len(self.name) <= MAX_NAME_CHARS, "name",
                 f"must be 1-{MAX_NAME_CHARS} letters, digits, '.', '_' or '-', not starting with '.' "
                 f"(it names the run directory), got {self.name!r}")
        _require(2 <= len(self.vehicles) <= MAX_VEHICLES, "vehicles",
                 f"needs 2..{MAX_VEHICLES} vehicles, got {len(self.vehicles)}")
        ids = [v.id for v in self.vehicles]
        _require(len(set(ids)) == len(ids), "vehicles", f"ids must be unique, got {ids}")
        self._validate_traffic()
        world = self.world
        _require(self.highway.density_veh_per_km == 0 or world.kind == "none", "highway.density_veh_per_km",
                 "the generated road moves its vehicles at constant velocity: world.kind must be 'none'")
        for i, v in enumerate(self.vehicles):
            _require(v.depart_ms == 0 or world.kind == "sumo", f"vehicles[{i}].depart_ms",
                     "a later departure needs world.kind = 'sumo' (a trace gives its own presence)")
        if world.kind == "trace":
            self._validate_trace()
            return
        if world.kind == "none":
            _require(not self.platoons, "platoons", "need a world (world.kind = 'sumo' or 'kinematics')")
            for i, v in enumerate(self.vehicles):
                _require(v.controller == "none", f"vehicles[{i}].controller", "needs a world to move the vehicle")
            return
        placed = [v for p in self.platoons for v in p.vehicles]
        for i, p in enumerate(self.platoons):
            for v in p.vehicles:
                _require(v in ids, f"platoons[{i}].vehicles", f"no vehicle {v} (ids {ids})")
        _require(len(placed) == len(set(placed)), "platoons", "a vehicle is in two platoons")
        missing = sorted(set(ids) - set(placed))
        from_files = world.kind == "sumo" and bool(world.route_file or world.sumocfg_file)
        _require(not missing or from_files, "platoons", f"vehicle(s) {missing} are in no platoon: a world places every "
                 "vehicle (in SUMO, a vehicle of no platoon is the route file's vehicle v<id>: give a route_file)")
        for i, v in enumerate(self.vehicles):
            if v.id in missing:  # SUMO's own: it drives it, from the departure its route file gives
                _require(v.depart_ms == 0, f"vehicles[{i}].depart_ms", "the route file gives this vehicle's departure")
                _require(v.controller == "none", f"vehicles[{i}].controller",
                         "SUMO drives a route file's vehicle: it takes no commands")
        if self.app.mode != "none":
            _require(world.kind in ("sumo", "kinematics"), "app.mode",
                     "the platoon application needs world.kind = 'sumo' (the UAV formation's: 'kinematics')")
            if self.app.mode == "smart":
                _require(world.kind == "sumo", "app.mode", "SMART runs the platoon application: world.kind = 'sumo'")
                self._validate_policies()
            platoons = self.app_platoons()
            _require(bool(platoons), "app.leader", f"vehicle {self.app.leader} leads no platoon")
            for platoon in platoons:
                _require(self.platoons[[p.vehicles for p in self.platoons].index(platoon)].leader_profile != "commanded",
                         "app.leader", f"leader {platoon[0]} drives its platoon's leader_profile, not 'commanded'")
            in_app = {v for platoon in platoons for v in platoon}
            for i, v in enumerate(self.vehicles):
                _require(v.id not in in_app or v.controller == "none", f"vehicles[{i}].controller",
                         "a platoon vehicle of the application takes the leader's commands: must be 'none'")
        if world.kind == "kinematics" and self.app.mode != "none":
            self._validate_formation()
        if world.kind == "sumo":
            for i, p in enumerate(self.platoons):
                at_p = f"platoons[{i}]"
                _require(p.lane < world.lanes_per_direction or bool(world.net_file or world.sumocfg_file),
                         f"{at_p}.lane", f"the highway has {world.lanes_per_direction} lane(s) per direction")
                _require(p.direction == "forward" or world.two_way, f"{at_p}.direction", "the highway is one-way")
                _require(bool(p.edges) or not (world.net_file or world.sumocfg_file), f"{at_p}.edges",
                         "name the route's edges on a given network")
                tail = p.leader_start_m - sum(p.gaps()) - world.vehicle_length_m * len(p.vehicles)
                _require(p.leader_start_m <= world.length_m or bool(p.edges), f"{at_p}.leader_start_m",
                         f"beyond the {world.length_m:g} m road")
                _require(tail >= 0, f"{at_p}.leader_start_m",
                         f"too small: the platoon's last vehicle would start {-tail:.1f} m before the road begins")

    def _validate_policies(self) -> None:
        """app.mode = "smart" needs a trained policy for every m of the grid (node.smart.policy)."""
        from node.smart.policy import policy_file

        smart = self.smart
        _require(bool(smart.policy_dir), "smart.policy_dir",
                 "app.mode = 'smart' needs the directory of the trained policies (a scenario file's default is "
                 "<file stem>.smart next to it)")
        missing = [m for m in smart.grid if not policy_file(Path(smart.policy_dir), m).exists()]
        _require(not missing, "smart.policy_dir",
                 f"no SMART policy for m = {', '.join(f'{m:g}' for m in missing)} in {smart.policy_dir} "
                 "(`hil smart train SCENARIO` trains them)")

    def _validate_formation(self) -> None:
        """The UAV formation (node.formation): one formation (app.platoons = "first"), an offset per
        follower if offsets are given, symmetric limits; the core's own checks name their key."""
        _require(self.app.platoons == "first", "app.platoons",
                 "the UAV formation runs one formation (the one app.leader leads): must be 'first'")
        followers = len(self.app_platoons()[0]) - 1
        offsets = self.formation.offsets_m
        _require(not offsets or len(offsets) == followers, "formation.offsets_m",
                 f"needs one [dx, dy, dz] per follower ({followers}), got {len(offsets)}")
        self._formation_config(self.app_platoons()[0])  # the core's checks, as a ScenarioError naming the key

    def _validate_trace(self) -> None:
        """A trace moves every vehicle itself: no platoons, controllers or application, and a file that
        reads as a trace of these vehicles (sumo_bridge.trace names the line and column)."""
        from sumo_bridge.trace import Trace

        _require(not self.platoons, "platoons", "a trace world moves the vehicles itself: no platoons")
        for i, v in enumerate(self.vehicles):
            _require(v.controller == "none", f"vehicles[{i}].controller", "a trace vehicle is not commanded")
        _require(self.app.mode == "none", "app.mode", "the platoon application needs world.kind = 'sumo'")
        try:
            Trace(self.world.trace_file, [v.id for v in self.vehicles])
        except ValueError as error:
            raise ScenarioError(f"world.trace_file: {error}") from None

    def _validate_traffic(self) -> None:
        """Every vehicle's traffic fits the pool: its subchannel exists and its payload (every size of
        its pattern) fits the transport block of its MCS (36.213 §14.1.1: TBS of the PSSCH's PRBs), or
        the vehicle process would fail at its first packet of that size."""
        from radio.sidelink import pssch

        pool = self.radio.pool()
        for i, v in enumerate(self.vehicles):
            traffic = self.traffic_of(v)
            if not traffic.enabled:
                continue
            at = f"vehicles[{i}].traffic" if v.traffic is not None else "traffic"
            width = self.mac.subchannels_per_tx if traffic.scheduler == "mac" else 1
            _require(width <= pool.n_subchannels, "mac.subchannels_per_tx",
                     f"{width} subchannels, the pool has {pool.n_subchannels}")
            _require(traffic.subchannel + width <= pool.n_subchannels, f"{at}.subchannel",
                     f"{traffic.subchannel} is outside the pool's subchannels 0..{pool.n_subchannels - width}")
            fmt = pssch.PsschFormat.from_mcs(traffic.mcs, pool.pssch_n_prb(width), traffic.transmission_format)
            # Every size of a pattern must fit the one layout: MCS and L_subCH are fixed per vehicle, and
            # the MAC does not reselect for a packet too large for its grant (node.mac, simplifications).
            pattern = traffic.payload_pattern_bytes
            for j, size in enumerate(traffic.payload_sizes):
                key = f"{at}.payload_pattern_bytes[{j}]" if pattern else f"{at}.payload_bytes"
                _require(size * 8 <= fmt.tbs, key,
                         f"{size} bytes do not fit the transport block of MCS {traffic.mcs} on "
                         f"{pool.pssch_n_prb(width)} PRB ({fmt.tbs // 8} bytes)")
        if self.radio.phy == "abstract":
            self._validate_tables(pool)

    def _validate_tables(self, pool) -> None:
        """The system level decodes from BLER tables: every format a vehicle can send needs one (the
        error names the `hil link` command that makes it), before the run rather than at its first packet."""
        from radio.abstraction.tables import MissingTableError, default_tables

        tables = default_tables()
        try:
            tables.pscch_levels()
        except MissingTableError as error:
            raise ScenarioError(f"radio.phy: {error}") from None
        for i, v in enumerate(self.vehicles):
            traffic = self.traffic_of(v)
            with_mac = traffic.scheduler == "mac" or self._app_config(v) is not None
            if not (traffic.enabled or with_mac):
                continue
            n_prb = pool.pssch_n_prb(self.mac.subchannels_per_tx if with_mac else 1)
            try:
                tables.pssch_levels(traffic.mcs, n_prb, traffic.transmission_format)
            except MissingTableError as error:
                at = f"vehicles[{i}].traffic" if v.traffic is not None else "traffic"
                raise ScenarioError(f"{at}.mcs: {error}") from None

    def app_platoons(self) -> tuple[tuple[int, ...], ...]:
        """The platoons (leader first) that run the application: every one with followers (app.platoons =
        "all"; a vehicle alone is no platoon of it), or the one app.leader leads (default the first); ()
        if that leader leads none."""
        if self.app.platoons == "all":
            return tuple(p.vehicles for p in self.platoons if len(p.vehicles) > 1)
        leader = self.app.leader if self.app.leader >= 0 else (self.platoons[0].vehicles[0] if self.platoons else -1)
        return tuple(p.vehicles for p in self.platoons if p.vehicles[0] == leader)[:1]

    @property
    def wrap_x_m(self) -> float:
        """The road length whose ends wrap around in x (TR 36.885 A.1.2), 0 if none."""
        h = self.highway
        return h.length_m if h.density_veh_per_km > 0 and h.wrap_around else 0.0

    def positions_at(self, subframe: int):
        """(N, 3) positions (m) of the vehicles (scenario order) at a subframe at constant velocity (no
        world). On a wrapping road they are not folded: distances are taken round it
        (radio.channel.scene.separation), and the shadowing sees the distance truly travelled."""
        start, velocity = self._start_kinematics
        return start + velocity * (subframe * 1e-3)

    @functools.cached_property
    def _start_kinematics(self):
        """(positions, velocities) (N, 3) of [[vehicles]], read-only, computed once."""
        import numpy as np

        arrays = (np.array([v.position_m for v in self.vehicles], float),
                  np.array([v.velocity_mps for v in self.vehicles], float))
        for a in arrays:
            a.setflags(write=False)
        return arrays

    def channel_spec(self):
        """The radio.channel.scene ChannelSpec of this scenario (nodes in scenario order)."""
        from radio.channel.scene import ChannelSpec
        from radio.numerology import numerology_for_bandwidth

        ch = self.channel
        return ChannelSpec(
            node_ids=tuple(v.id for v in self.vehicles), seed=self.run.seed, carrier_hz=self.radio.carrier_hz,
            sample_rate_hz=numerology_for_bandwidth(self.radio.bandwidth_mhz).sample_rate_hz,
            noise_figure_db=self.radio.noise_figure_db, path_loss=ch.path_loss, shadowing=ch.shadowing,
            fading=ch.fading, doppler_spectrum=ch.doppler_spectrum, k_factor_db=ch.k_factor_db,
            propagation_delay=ch.propagation_delay, cfo=ch.cfo, cfo_ppm=tuple(v.cfo_ppm for v in self.vehicles),
            velocities_mps=tuple(v.velocity_mps for v in self.vehicles), wrap_x_m=self.wrap_x_m)

    def world_spec(self):
        """The sumo_bridge WorldSpec of this scenario (vehicles in scenario order)."""
        from sumo_bridge.network import BACKWARD_EDGE, FORWARD_EDGE, Placement
        from sumo_bridge.profiles import make_profile
        from sumo_bridge.world import VehicleSpec, WorldSpec

        world = self.world
        by_id = {}
        for p in self.platoons:
            front, position = -1, p.leader_start_m
            edges = p.edges or ((FORWARD_EDGE,) if p.direction == "forward" else (BACKWARD_EDGE,))
            for n, v in enumerate(p.vehicles):
                if n:
                    position -= world.vehicle_length_m + p.gaps()[n - 1]
                profile = None
                if n == 0 and p.leader_profile != "commanded":
                    profile = make_profile(p.leader_profile, p.profile_table)
                by_id[v] = (front, profile, Placement(v, tuple(edges), position, p.lane, p.speed_mps))
                front = v
        vehicles = []
        for v in self.vehicles:
            front, profile, placement = by_id.get(v.id, (-1, None, None))  # a trace: no platoons
            if v.depart_ms:
                placement = dataclasses.replace(placement, depart_ms=v.depart_ms)
            vehicles.append(VehicleSpec(vehicle=v.id, accel_limits_mps2=world.accel_limits_mps2, profile=profile,
                                        front=front, placement=placement, position_m=v.position_m,
                                        velocity_mps=v.velocity_mps))
        return WorldSpec(kind=world.kind, vehicles=tuple(vehicles), seed=self.run.seed,
                         vehicle_length_m=world.vehicle_length_m, interface="traci" if world.gui else world.interface,
                         gui=world.gui, traci_host=world.traci_host, traci_port=world.traci_port,
                         length_m=world.length_m, lanes_per_direction=world.lanes_per_direction,
                         two_way=world.two_way, net_file=world.net_file, route_file=world.route_file,
                         sumocfg_file=world.sumocfg_file, trace_file=world.trace_file)

    def spin_wait_s(self) -> float:
        """How long a process spins (radio.iq.spin_until_readable) before it blocks: run.wait resolved.

        auto spins when the testbed (emulator, vehicles, bridge) has at most 3 processes per CPU: then
        spinning keeps the CPUs warm (on the 2-core VM, 10 ms traffic: 3 vehicles RTF 1.07 -> 0.95,
        5 vehicles 2.23 -> 2.01, hil3.toml with its bridge 0.96 -> 0.90); with more, the spinners take
        CPU from the processes that have work (6 vehicles: even, 8 vehicles: 5.3 -> 5.8).
        """
        wait = self.run.wait
        if wait == "auto":
            processes = len(self.vehicles) + 1 + (self.world.kind != "none")
            wait = "spin" if processes <= 3 * len(os.sched_getaffinity(0)) else "block"
        return SPIN_WAIT_S if wait == "spin" else 0.0

    def traffic_of(self, vehicle: VehicleConfig) -> TrafficConfig:
        return vehicle.traffic or self.traffic

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def node_config(self, node_id: int):
        """What one vehicle process needs of the scenario (node/ never reads scenarios itself)."""
        from node.config import NodeConfig

        vehicle = next((v for v in self.vehicles if v.id == node_id), None)
        if vehicle is None:
            raise ScenarioError(f"--id {node_id}: no such vehicle (ids: {[v.id for v in self.vehicles]})")
        return NodeConfig(
            node_id=node_id,
            duration_ms=self.run.duration_ms,
            seed=self.run.seed,
            bandwidth_mhz=self.radio.bandwidth_mhz,
            pool=self.radio.pool(),
            tx_power_dbm=self.radio.tx_power_dbm,
            peer_timeout_s=self.run.peer_timeout_s,
            traffic=self.traffic_of(vehicle),
            processing_latency_ms=vehicle.processing_latency_ms,
            controller=self._controller(vehicle),
            control_period_ms=self.world.control_period_ms,
            world_kind=self.world.kind,
            app=self._app_config(vehicle),
            mac=self.mac,
        )

    def _app_config(self, vehicle: VehicleConfig):
        platoons = self.app_platoons() if self.app.mode != "none" else ()
        platoon = next((p for p in platoons if vehicle.id in p), None)
        if platoon is None:
            return None
        if self.world.kind == "kinematics":
            return self._formation_config(platoon)
        from node.app import AppConfig
        from node.control import Cacc

        return AppConfig(mode=self.app.mode, leader=platoon[0], platoon=platoon, predictive=self.predictive,
                         baseline_interval_ms=self.app.baseline_interval_ms, control_every_ms=self.app.control_every_ms,
                         cacc=Cacc(self.control.desired_gap_m, self.world.accel_limits_mps2),
                         accel_limits_mps2=self.world.accel_limits_mps2, smart=self.smart)

    def _formation_config(self, formation: tuple[int, ...]):
        """node.formation.FormationConfig of the formation (offsets default to the initial ones)."""
        from node.formation import FormationConfig, FormationControl

        start = {v.id: v.position_m for v in self.vehicles}
        offsets = self.formation.offsets_m or tuple(
            tuple(float(a - b) for a, b in zip(start[f], start[formation[0]])) for f in formation[1:])
        f = self.formation
        try:
            return FormationConfig(mode=self.app.mode, leader=formation[0], formation=formation, offsets_m=offsets,
                                   predictive=self.predictive, baseline_interval_ms=self.app.baseline_interval_ms,
                                   control_every_ms=self.app.control_every_ms,
                                   control=FormationControl(f.position_gain, f.velocity_gain,
                                                            self.world.accel_limits_mps2))
        except ValueError as error:  # "field: message" of the core: the scenario's key for it
            key = str(error).partition(":")[0]
            where = {"accel_limits_mps2": "world.", "position_gain": "formation.",
                     "velocity_gain": "formation.", "offsets_m": "formation."}
            raise ScenarioError(f"{where.get(key, 'app.')}{error}") from None

    def _controller(self, vehicle: VehicleConfig):
        if vehicle.controller == "none":
            return None
        from node.control import GapKeeping

        c = self.control
        return GapKeeping(desired_gap_m=c.desired_gap_m, gap_gain=c.gap_gain, speed_gain=c.speed_gain,
                          accel_limits_mps2=self.world.accel_limits_mps2)


_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")
# One `--set` path segment: a key, then any number of [index] (a non-negative integer).
_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[[0-9]+\])*)")


def _require(condition: bool, key: str, message: str) -> None:
    if not condition:
        raise ScenarioError(f"{key}: {message}")


def _convert(value, annotation, at: str):
    """`value` checked against a field annotation, converted to the frozen form (tuples, dataclasses)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Union or (origin is not None and type(None) in args):
        if value is None:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(value, inner, at)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ScenarioError(f"{at}: expected a table, got {type(value).__name__}")
        return _build(annotation, value, at)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ScenarioError(f"{at}: expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{at}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{at}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{at}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{at}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{at}: must be finite, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{at}: expected an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{at}: expected true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{at}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported annotation {annotation!r} at {at}")


def _build(cls, mapping: dict, at: str):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ScenarioError(f"{_join(at, unknown[0])}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, spec in fields.items():
        key = _join(at, name)
        if name in mapping:
            kwargs[name] = _convert(mapping[name], hints[name], key)
        elif spec.default is dataclasses.MISSING and spec.default_factory is dataclasses.MISSING:
            raise ScenarioError(f"{key}: required")
    try:
        obj = cls(**kwargs)
    except ValueError as error:  # a core's own check, "field: message"
        raise ScenarioError(_join(at, str(error))) from None
    if hasattr(obj, "_validate"):
        obj._validate(at or cls.__name__.lower())
    return obj


def _join(at: str, name: str) -> str:
    return f"{at}.{name}" if at else name


def _set_path(document: dict, path: str, value) -> None:
    """Apply one `--set a.b[2].c=value` override to a parsed TOML document."""
    parts: list = []
    for chunk in path.split("."):
        match = _SEGMENT.fullmatch(chunk)
        if match is None:
            raise ScenarioError(f"--set {path}: {chunk!r} is not a key or key[index] (indices are integers >= 0, "
                                "e.g. vehicles[1].cfo_ppm)")
        parts.append(match.group(1))
        parts.extend(int(i) for i in re.findall(r"\[([0-9]+)\]", match.group(2)))
    target = document
    for part in parts[:-1]:
        try:
            target = target[part] if isinstance(part, int) else target.setdefault(part, {})
        except (IndexError, KeyError, TypeError, AttributeError):
            raise ScenarioError(f"--set {path}: no such key to set") from None
    try:
        if isinstance(parts[-1], int) and not isinstance(target, list):
            raise TypeError
        target[parts[-1]] = value
    except (IndexError, KeyError, TypeError, AttributeError):
        raise ScenarioError(f"--set {path}: no such key to set") from None


def parse_override(text: str) -> tuple[str, object]:
    """'key=value' with a TOML value ('run.duration_ms=500', 'channel.fading="eva"'); bare words are strings."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ScenarioError(f"--set {text!r}: expected KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def load(source: str | Path | dict, overrides: list[str] = ()) -> Scenario:
    """A validated Scenario from a TOML file (or an already parsed mapping), with `--set` overrides."""
    if isinstance(source, dict):
        document = source
    else:
        path = Path(source)
        try:
            document = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ScenarioError(f"{path}: no such scenario file") from None
        except IsADirectoryError:
            raise ScenarioError(f"{path}: is a directory, not a scenario file") from None
        except UnicodeDecodeError as error:
            raise ScenarioError(f"{path}: not UTF-8 text (TOML is UTF-8): byte {error.start}") from None
        except OSError as error:
            raise ScenarioError(f"{path}: cannot read the scenario: {error.strerror or error}") from None
        except tomllib.TOMLDecodeError as error:
            raise ScenarioError(f"{path}: not valid TOML: {error}") from None
        # The default name is the file's, made a safe directory name (an explicit one is validated).
        document.setdefault("name", re.sub(r"[^A-Za-z0-9._-]", "_", path.stem).lstrip(".")[:MAX_NAME_CHARS] or "scenario")
        world = document.get("world")
        if isinstance(world, dict):  # SUMO files are named relative to the scenario file
            for name in ("net_file", "route_file", "sumocfg_file", "trace_file"):
                if isinstance(world.get(name), str) and world[name] and not Path(world[name]).is_absolute():
                    world[name] = str(path.parent / world[name])
        smart = document.setdefault("smart", {})
        if isinstance(smart, dict):  # SMART's policies: <file stem>.smart/ beside the scenario, or named relative to it
            where = smart.get("policy_dir") or path.with_suffix(".smart").name
            if isinstance(where, str) and not Path(where).is_absolute():
                # absolute: a run's scenario.json (in another directory) must load again and find them
                smart["policy_dir"] = os.path.abspath(path.parent / where)
    for text in overrides:
        _set_path(document, *parse_override(text))
    fleet = document.get("fleet")
    if isinstance(fleet, dict) and (fleet.get("count", 0) or fleet.get("background", 0)):
        world = document.get("world")
        vehicles, platoons = _build(FleetConfig, fleet, "fleet").documents(
            _build(WorldConfig, world if isinstance(world, dict) else {}, "world"))
        document = _generated(document, {"vehicles": vehicles, "platoons": platoons}, "fleet",
                              "a [fleet] places its vehicles and platoons itself: no [[vehicles]] or [[platoons]] beside it")
    highway = document.get("highway")
    if isinstance(highway, dict) and highway.get("density_veh_per_km", 0):
        road = _build(HighwayConfig, highway, "highway")
        run = document.get("run")
        seed = run.get("seed", RunConfig.seed) if isinstance(run, dict) else RunConfig.seed
        _require(isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0, "run.seed", "must be an integer >= 0")
        document = _generated(document, {"vehicles": road.vehicles(seed)}, "vehicles",
                              "a [highway] with a density places the vehicles itself")
    return _build(Scenario, document, "")


def _generated(document: dict, made: dict, key: str, message: str) -> dict:
    """The document with the tables a generator made ({"vehicles": [...], ...}). Tables already there
    must be those very ones, as in a run's resolved scenario.json (which loads again); else the error."""
    kinds = {"vehicles": VehicleConfig, "platoons": PlatoonConfig}
    for name, tables in made.items():
        if name in document:
            given = document[name]
            same = isinstance(given, list) and len(given) == len(tables) and all(
                isinstance(a, dict) and _build(kinds[name], a, name) == _build(kinds[name], b, name)
                for a, b in zip(given, tables))
            _require(same, key, message)
    return {**document, **made}
