"""Real SUMO as the bridge's world: libsumo in-process by default, TraCI to watch the run in sumo-gui or
to attach to a SUMO already running elsewhere. libsumo and TraCI expose the same API, so one code path
serves both (`self._sim` is the `libsumo` module or a TraCI connection).

SUMO runs at a 1 ms step with the ballistic update (positions advance by the mean of the old and new
speed, so a constant acceleration moves a vehicle exactly as the kinematics say) and never teleports
a vehicle. Every vehicle is driven only by the accelerations the bridge applies: speed mode 0 (no
car-following or safety checks of SUMO's own), lane-change mode 0, and each step its speed is set to
v + a*dt (a leader's `a` from its profile, a follower's the last commanded one, held: zero-order
hold; clipped to the vehicle's limits; a speed cannot go below zero, SUMO cannot reverse). Collisions
SUMO detects are reported in the state, never hidden (`--collision.action warn` keeps the vehicles).

Gaps are bumper to bumper along the lane (front vehicle's lane position minus its length minus ours),
between vehicles on the same edge and lane; across an edge boundary there is no gap (NaN): the built
highway is one edge per direction.
"""
from __future__ import annotations

import math
from itertools import chain
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from traci.constants import (VAR_ANGLE, VAR_LANE_ID, VAR_LANEPOSITION, VAR_POSITION3D,
                             VAR_SPEED)

from sumo_bridge.network import Placement, build_highway, sumo_binary, sumo_id, write_routes
from sumo_bridge.protocol import WorldState
from sumo_bridge.world import STEP_S, WorldSpec

_NO_ROWS = np.zeros(0, np.int64)
# What the bridge reads of each vehicle each step, in this order.
_READ = (VAR_POSITION3D, VAR_SPEED, VAR_ANGLE, VAR_LANE_ID, VAR_LANEPOSITION)


class SumoError(RuntimeError):
    """SUMO refused or failed; carries SUMO's own message."""


class SumoWorld:
    """The World of sumo_bridge.world over real SUMO."""

    def __init__(self, spec: WorldSpec, work_dir: Path):
        if spec.kind != "sumo":
            raise ValueError(f"SumoWorld needs a 'sumo' world spec, got {spec.kind!r}")
        self.spec = spec
        self.work_dir = Path(work_dir)
        self.ids = spec.ids
        self._sid = [sumo_id(v) for v in self.ids]
        self._row = {v: i for i, v in enumerate(self.ids)}
        self._profiles = [(i, v.profile) for i, v in enumerate(spec.vehicles) if v.profile is not None]
        self._commanded = {v.vehicle for v in spec.vehicles if v.profile is None and v.placement is not None}
        # Vehicles of the scenario's route file (no placement): SUMO drives them, they change lanes, and
        # their departures are SUMO's (asked for every step while any has yet to come).
        self._sumo_driven = np.array([v.placement is None for v in spec.vehicles])
        self._driven_sid = {sumo_id(v.vehicle) for v in spec.vehicles if v.placement is None}
        self._low = np.array([v.accel_limits_mps2[0] for v in spec.vehicles])
        self._high = np.array([v.accel_limits_mps2[1] for v in spec.vehicles])
        self._held = np.zeros(len(self.ids))
        self._speed = np.zeros(len(self.ids))
        self._sim = None
        self._getters = ()
        self._set_speed = None  # libsumo's compiled setSpeed, when the wheel exposes it
        self._ids = np.array(self.ids, dtype=np.int32)
        self._lane_index: dict[str, tuple[int, int]] = {}
        self._last_lanes: tuple[list, list] | None = None  # lane ids and positions of the last read
        self._label = None
        self.traci_port: int | None = None  # the TraCI port of a SUMO we started
        self.k = 0
        # Presence (protocol `present`): rows on the road now, in scenario order, and their SUMO ids.
        self._row_of_sid = {s: i for i, s in enumerate(self._sid)}
        self._depart_ms = [v.placement.depart_ms if isinstance(v.placement, Placement) else None
                           for v in spec.vehicles]
        self._present = np.zeros(len(self.ids), bool)
        self._rows = np.zeros(0, np.int64)
        self._present_sid: list[str] = []
        self._entered = _NO_ROWS  # rows that entered in the last step (their accel is 0)
        self._gone: set[int] = set()  # vehicles that arrived (SUMO removed them)
        self._departures = {d for d in self._depart_ms if d}  # steps at which vehicles of ours depart
        self._awaited = set(self._driven_sid)  # route-file vehicles not yet departed
        self._set_rows, self._set_sid = _NO_ROWS, []
        self._position = np.zeros((len(self.ids), 3))  # last known positions: an absent vehicle's placeholder
        self._heading = np.zeros(len(self.ids))

    # -- starting -----------------------------------------------------------------------------------
    def _inputs(self) -> list[str]:
        """SUMO's input options: the scenario's files, or the built highway, plus the platoons."""
        spec = self.spec
        placements = [v.placement for v in spec.vehicles if v.placement is not None]
        if any(not isinstance(p, Placement) for p in placements):
            raise ValueError("a vehicle's placement must be a sumo_bridge.network.Placement")
        if len(placements) < len(spec.vehicles) and not (spec.route_file or spec.sumocfg_file):
            raise ValueError("a vehicle without a placement comes from the scenario's route file: there is none")
        routes = str(write_routes(self.work_dir / "platoons.rou.xml", placements, spec.vehicle_length_m))
        if spec.sumocfg_file:
            # Our vehicles ride in as an additional file, keeping the configuration's own.
            cfg = Path(spec.sumocfg_file)
            try:
                node = ET.parse(cfg).find(".//additional-files")
            except (OSError, ET.ParseError) as exc:
                raise SumoError(f"{cfg}: cannot read the SUMO configuration: {exc}") from None
            extra = [] if node is None else [str((cfg.parent / f).resolve()) for f in node.get("value", "").split(",") if f]
            return ["-c", str(cfg), "--additional-files", ",".join(extra + [routes])]
        if spec.net_file:
            net = spec.net_file
        else:
            net = str(build_highway(self.work_dir, spec.length_m, spec.lanes_per_direction, spec.two_way))
        return ["-n", net, "-r", ",".join(([spec.route_file] if spec.route_file else []) + [routes])]

    def _options(self) -> list[str]:
        return [*self._inputs(), "--step-length", f"{STEP_S}", "--step-method.ballistic", "true",
                "--time-to-teleport", "-1", "--collision.action", "warn", "--collision.check-junctions", "true",
                "--seed", str(self.spec.seed), "--no-step-log", "true", *self.spec.extra_sumo_args]

    def start(self) -> WorldState:
        """Load SUMO, insert the vehicles departing at 0 (SUMO's first step), hand them to the bridge."""
        spec = self.spec
        for path in (self.work_dir.resolve(), spec.net_file, spec.route_file, spec.sumocfg_file):
            if "," in str(path):  # SUMO splits its file options at commas
                raise SumoError(f"SUMO cannot read a file whose path has a comma: {path} (rename the run directory)")
        self.work_dir.mkdir(parents=True, exist_ok=True)
        if (spec.net_file or spec.route_file or spec.sumocfg_file) and not spec.traci_host:
            self._preflight()
        try:
            if spec.interface == "libsumo" and not spec.gui:
                import libsumo

                libsumo.start([sumo_binary("sumo"), *self._options()])
                self._sim = libsumo
                self._getters = _libsumo_getters()
                self._set_speed = getattr(getattr(libsumo, "_libsumo", None), "vehicle_setSpeed", None)
            else:
                import traci

                self._label = f"bridge-{id(self)}"
                if spec.traci_host:
                    traci.init(spec.traci_port, host=spec.traci_host, label=self._label)
                else:
                    binary = sumo_binary("sumo-gui" if spec.gui else "sumo")
                    extra = ["--start", "--quit-on-end"] if spec.gui else []
                    self.traci_port = _free_loopback_port()
                    traci.start([binary, *self._options(), *extra], port=self.traci_port, label=self._label)
                self._sim = traci.getConnection(self._label)
                if not spec.traci_host:
                    self._check_not_listening()
            self._sim.simulationStep()  # inserts every vehicle departing at 0
        except SumoError:
            raise
        except Exception as exc:  # libsumo.TraCIException, traci.FatalTraCIError: SUMO's message
            self.close()
            raise SumoError(f"SUMO: {_message(exc)}") from None
        self._update_presence(set(self._sim.vehicle.getIDList()), ())
        return self._read()

    def _update_presence(self, departed, arrived) -> None:
        """Take the step's departed and arrived SUMO ids: a departed vehicle of ours gets speed mode and
        lane-change mode 0 (the bridge alone drives it from now on) and, over TraCI, its subscription; a
        vehicle due by now (its depart_ms) that SUMO did not insert is an error."""
        rows = self._row_of_sid
        entered = [rows[s] for s in departed if s in rows]
        left = [rows[s] for s in arrived if s in rows]
        for row in entered:
            s = self._sid[row]
            if s not in self._driven_sid:
                self._sim.vehicle.setSpeedMode(s, 0)
                self._sim.vehicle.setLaneChangeMode(s, 0)
            if not self._getters:  # TraCI
                # Over TraCI one subscription answer per step beats six round trips per vehicle; in
                # libsumo direct calls are cheaper than building the subscription maps.
                self._sim.vehicle.subscribe(s, _READ)
        if entered or left:
            present = self._present.copy()
            present[entered] = True
            present[left] = False
            present.flags.writeable = False
            self._present = present
            self._entered = np.array(entered, np.int64)
            self._rows = np.flatnonzero(present)
            self._present_sid = [self._sid[r] for r in self._rows.tolist()]
            commanded = ~self._sumo_driven[self._rows]
            self._set_rows = self._rows[commanded]  # the vehicles whose speed the bridge sets
            self._set_sid = [s for s, c in zip(self._present_sid, commanded.tolist()) if c]
            self._last_lanes = None  # a new set of vehicles: every lane id is read again
        self._gone.update(self.ids[r] for r in left)
        self._awaited.difference_update(self._sid[r] for r in entered)
        due = [v for v, d, here in zip(self.ids, self._depart_ms, self._present.tolist())
               if d is not None and d <= self.k and not here and v not in self._gone]
        if due:
            self.close()
            raise SumoError(f"SUMO did not insert vehicle(s) {due} at their departure: check the placements "
                            "against the network")

    def _check_not_listening(self) -> None:
        """SUMO's TraCI server binds every interface (INADDR_ANY is hard-coded in its
        src/foreign/tcpip/socket.cpp; no option names an address) from its start until the bridge
        connects, then stops listening (it takes one client, --num-clients 1). That window is what we
        cannot close; after it, nothing may listen, or anyone on the network could drive the run."""
        listening = listening_addresses(self.traci_port)
        if listening:
            self.close()
            raise SumoError(f"SUMO still listens for TraCI on {', '.join(listening)} after the bridge connected")

    def _preflight(self) -> None:
        """Load the scenario's own SUMO files once in a throw-away `sumo` process: SUMO's parser can
        crash on a malformed file (a segfault would take the bridge down with it in libsumo), and
        its error messages go to its stderr, which we capture here."""
        import subprocess

        result = subprocess.run([sumo_binary("sumo"), *self._options(), "--end", f"{STEP_S}"],
                                capture_output=True, text=True, timeout=120)
        if result.returncode != 0:
            said = (result.stderr or result.stdout).strip() or "no message"
            how = "crashed" if result.returncode < 0 or result.returncode > 128 else "failed"
            raise SumoError(f"SUMO {how} (exit code {result.returncode}) loading the scenario's files: {said}")

    # -- stepping -----------------------------------------------------------------------------------
    def step(self, commands: dict) -> WorldState:
        for vehicle, accel in commands.items():
            if accel is None:
                continue
            if vehicle not in self._commanded:
                raise ValueError(f"vehicle {vehicle} follows its profile (or SUMO drives it); it takes no "
                                 "commanded acceleration")
            if not isinstance(accel, (int, float)):
                raise ValueError(f"vehicle {vehicle}: SUMO takes one longitudinal acceleration, got {accel!r}")
            self._held[self._row[vehicle]] = accel
        accel = self._held.copy()
        t_mid_s = (self.k + 0.5) * STEP_S
        for row, profile in self._profiles:
            accel[row] = profile.accel(t_mid_s)
        np.clip(accel, self._low, self._high, out=accel)
        speeds = np.maximum(self._speed + accel * STEP_S, 0.0)
        set_speed = self._set_speed or self._sim.vehicle.setSpeed
        try:
            # Only vehicles on the road: one not yet departed or already arrived is unknown to SUMO.
            for s, v in zip(self._set_sid, speeds[self._set_rows].tolist() if self._set_rows.size < speeds.size
                            else speeds.tolist()):
                set_speed(s, v)
            self._sim.simulationStep()
            # Our departures are known (depart_ms): SUMO's list is asked for at those steps only, and
            # every step while a vehicle of the route file has yet to depart.
            departed = (self._sim.simulation.getDepartedIDList()
                        if self.k + 1 in self._departures or self._awaited else ())
        except Exception as exc:
            raise SumoError(f"SUMO at step {self.k + 1}: {_message(exc)}") from None
        self.k += 1
        if self._entered.size:
            self._entered = _NO_ROWS
        if departed:
            self._update_presence(departed, ())
        return self._read()

    def _fetch(self) -> list[list]:
        """Columns [positions, speeds, angles, lane ids, lane positions] of the vehicles on the road, in
        scenario order. A vehicle SUMO removed in the last step (it reached the end of its route) makes
        the read fail: it has left, and the read is done again without it (asking SUMO for its arrivals
        every step would cost more than the read: 25 % of the bridge's steps/s with 32 vehicles)."""
        try:
            return self._read_columns()
        except Exception as exc:  # KeyError (TraCI) or SUMO's own: a vehicle that left
            present = set(self._sim.vehicle.getIDList())
            gone = [s for s in self._present_sid if s not in present]
            if not gone:
                raise SumoError(f"SUMO at step {self.k}: {_message(exc)}") from None
        self._update_presence((), gone)
        try:
            return self._read_columns()
        except Exception as exc:
            raise SumoError(f"SUMO at step {self.k}: {_message(exc)}") from None

    def _read_columns(self) -> list[list]:
        """_fetch's columns, read from SUMO (an exception if a vehicle we read is gone)."""
        vehicle = self._sim.vehicle
        if self._getters:  # libsumo
            position, speed, angle, lane_id, lane_pos = self._getters
            sid = self._present_sid
            columns = [list(map(position, sid)), list(map(speed, sid)), list(map(angle, sid)), None,
                       list(map(lane_pos, sid))]
            # Lane changes are off, so a vehicle is on a new lane exactly when its lane position
            # went down (it starts the next lane near 0): only then is its lane id read again.
            last = self._last_lanes
            if last is None or self._driven_sid:  # SUMO's vehicles change lanes: read every step
                columns[3] = list(map(lane_id, sid))
            else:
                columns[3] = [lid if pos >= last_pos else lane_id(s)
                              for s, pos, lid, last_pos in zip(sid, columns[4], *last)]
            self._last_lanes = (columns[3], columns[4])
            return columns
        results = vehicle.getAllSubscriptionResults()
        return [[results[s][var] for s in self._present_sid] for var in _READ]

    def _read(self) -> WorldState:
        """The state of the vehicles on the road, in their rows; an absent vehicle's row keeps where it
        was last (zeros before it entered), at rest, lane -1, no gap, no front: placeholders nobody uses."""
        position, speed, angle, lane_ids, lane_pos = self._fetch()
        m = len(speed)
        n = len(self.ids)
        everyone = m == n
        ids = self._ids if everyone else self._ids[self._rows]
        position = np.fromiter(chain.from_iterable(position), float, 3 * m).reshape(m, 3)
        speed = np.array(speed, dtype=float)
        heading = np.radians(90.0 - np.array(angle, dtype=float))  # SUMO: 0 = north, clockwise
        lanes = self._lane_index
        for lane_id in lane_ids:
            if lane_id not in lanes:
                lanes[lane_id] = (len(lanes), int(lane_id.rpartition("_")[2]))  # (key, index within its edge)
        keys, lane = np.array([lanes[i] for i in lane_ids], dtype=np.int32).reshape(m, 2).T
        lane_pos = np.array(lane_pos, dtype=float)
        # Sort by (lane, position along it); each vehicle's front is the next one in its lane.
        order = np.lexsort((lane_pos, keys))
        behind, ahead = order[:-1], order[1:]
        same = keys[behind] == keys[ahead]
        behind, ahead = behind[same], ahead[same]
        gap = np.full(m, math.nan)
        gap[behind] = lane_pos[ahead] - self.spec.vehicle_length_m - lane_pos[behind]
        front = np.full(m, -1, dtype=np.int32)
        front[behind] = ids[ahead]
        if everyone:
            self._position, self._heading = position, heading  # the last known, should one leave
        else:  # the rows of the vehicles on the road, placeholders in the others (copies: states are shared)
            rows = self._rows
            self._position, self._heading = self._position.copy(), self._heading.copy()
            self._position[rows] = position
            self._heading[rows] = heading
            position, heading = self._position, self._heading
            full = np.zeros(n)
            full[rows] = speed
            speed = full
            lane, gap, front = _scatter(rows, n, lane, -1), _scatter(rows, n, gap, math.nan), _scatter(rows, n, front, -1)
        collisions = ()
        if self._sim.simulation.getCollidingVehiclesNumber():
            collisions = tuple((_vehicle(c.collider), _vehicle(c.victim)) for c in self._sim.simulation.getCollisions())
        # SUMO's own getAcceleration is this same difference of its speeds over the step (one read less)
        accel = (speed - self._speed) / STEP_S if self.k else np.zeros(n)
        if self._entered.size:
            accel[self._entered] = 0.0  # inserted this step at its depart speed: no step behind it
        if not everyone:
            accel[~self._present] = 0.0
        self._speed = speed
        velocity = np.zeros((n, 3))
        velocity[:, 0] = speed * np.cos(heading)
        velocity[:, 1] = speed * np.sin(heading)
        state = WorldState(
            k=self.k, ids=self._ids, position_m=position, velocity_mps=velocity,
            speed_mps=speed, accel_mps2=accel,
            heading_rad=heading, lane=lane, gap_m=gap, front=front, collisions=collisions,
            present=self._present,
        )
        return state

    def close(self) -> None:
        if self._sim is not None:
            try:
                self._sim.close()
            except Exception:  # SUMO already gone (killed, GUI closed): nothing left to release
                pass
            self._sim = None


def _scatter(rows: np.ndarray, n: int, values: np.ndarray, fill) -> np.ndarray:
    """values in `rows` of an n-long array of `fill`."""
    out = np.full(n, fill, dtype=values.dtype)
    out[rows] = values
    return out


def _free_loopback_port() -> int:
    """A TCP port free on loopback right now, for SUMO's --remote-port (traci.start connects to localhost)."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def listening_addresses(port: int) -> list[str]:
    """The local addresses with a TCP socket listening on `port` (Linux /proc/net/tcp, tcp6; [] elsewhere)."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, state = fields[1], fields[3]
            address, _, hex_port = local.rpartition(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A: TCP_LISTEN
                if len(address) == 8:  # IPv4, in the kernel's byte order
                    import socket

                    address = socket.inet_ntoa(bytes.fromhex(address)[::-1])
                found.append(f"{address}:{port}")
    return found


def _message(exc: Exception) -> str:
    """SUMO's text of an exception (libsumo's TraCIException prints as a SWIG proxy)."""
    return str(exc.args[0]) if exc.args else str(exc)


def _vehicle(sid: str) -> int:
    return int(sid[1:]) if sid.startswith("v") and sid[1:].isdigit() else -1


def _libsumo_getters():
    """libsumo's getters for _READ. The compiled functions themselves where the wheel exposes them:
    the Python wrappers around them double the cost of the 6 x 32 reads per step."""
    import libsumo

    names = ("getPosition3D", "getSpeed", "getAngle", "getLaneID", "getLanePosition")
    compiled = getattr(libsumo, "_libsumo", None)
    return tuple(getattr(compiled, f"vehicle_{n}", None) or getattr(libsumo.vehicle, n) for n in names)
