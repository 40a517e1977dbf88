"""The bridge process: owns the road (a World: real SUMO, or the kinematic world), steps it 1 ms at a
time, publishes every vehicle's true state and applies the accelerations the vehicles command.

Lockstep (ARCHITECTURE.md, "the subframe cycle"): state_0 goes out once every peer is ready; then for
k = 0 .. duration-2 the bridge steps the world and publishes state_{k+1}, having first waited, on
every control step (k a multiple of `control_period_ms`), for every vehicle's command_k and applied
it. Between control steps each vehicle's last acceleration holds (zero-order hold, as a vehicle's
actuator interface at the paper's 10 ms control interval would); with a period of 1 every vehicle
commands every step. Waiting for 32 command messages costs more than the SUMO step itself, which is
why the period is a scenario setting rather than fixed at 1 ms. Paced: the same loop against the wall clock, 1 ms per step; a command that is
not there in time is not waited for (the vehicle's last one holds) and is counted late, as is a step
the bridge itself could not make on time.

Sockets (bound, loopback by default): a PUB for `sync`/`state`/`end` (one send reaches every peer),
a ROUTER for `ready`/`command` from DEALERs whose routing id is `node-<id>` or `emulator` (see
sumo_bridge.protocol). A command for a later step is kept until the bridge gets there. A rejected command (malformed, NaN, out of the vehicle's limits, unknown
vehicle, wrong version or step) is answered with an `error` naming the field and counted; lockstep
keeps waiting for a valid one, so a peer that only sends bad commands ends the run by timeout.

Files in out_dir, written as the run goes: `trajectory.csv` (every vehicle every
`trajectory_every_ms` steps), `bridge.json` (on every exit path: steps done, steps/s, collisions,
rejected commands, late steps, status). Exit codes: 0 done, 1 crashed (an unexpected exception:
status "crashed", its traceback on stderr), 3 a peer stopped answering, 4 the world
(SUMO) failed, 5 cannot bind, 130 SIGINT, 143 SIGTERM.
"""
from __future__ import annotations

import csv
import json
from itertools import compress
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from radio.iq.rejections import RejectionLog
from sumo_bridge.protocol import (MAX_PEER_MESSAGE_BYTES, ProtocolError, command_from_message, decode, encode_end,
                                  encode_error, encode_state, encode_sync)
from sumo_bridge.world import World, WorldSpec, make_world
from radio.iq.frontend import say

EXIT_OK, EXIT_CRASHED, EXIT_PEER_TIMEOUT, EXIT_WORLD_FAILED, EXIT_BIND_FAILED = 0, 1, 3, 4, 5
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143
STARTUP_TIMEOUT_S = 120.0  # vehicles compile numba kernels on a cold cache before they say ready
SYNC_EVERY_S = 0.02
MAX_EARLY_STEPS = 10_000
_NOBLOCK, _RCVMORE = 1, 13  # zmq.NOBLOCK, zmq.RCVMORE as plain ints: pyzmq's enum wrapping costs ~1 us a call  # a command this far ahead is kept for its step; further is an error
TRAJECTORY_FIELDS = ("k", "vehicle", "x_m", "y_m", "z_m", "speed_mps", "accel_mps2", "heading_rad", "lane",
                     "gap_m", "front")


class TrajectoryLog:
    """trajectory.csv: every vehicle's state every `every_ms` steps, of the vehicles on the road then
    (`present`), flushed every 100 steps (also the system level's, hil/system.py, so both levels write
    the same file)."""

    def __init__(self, path: Path, every_ms: int):
        self.every_ms = every_ms
        self._file = path.open("w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(TRAJECTORY_FIELDS)

    def write(self, state) -> None:
        if state.k % self.every_ms == 0:
            # Columns as Python numbers first: the csv module formats numpy scalars ~5x slower.
            x, y, z = state.position_m.T.tolist()
            rows = zip(
                [state.k] * len(x), state.ids.tolist(), x, y, z, state.speed_mps.tolist(), state.accel_mps2.tolist(),
                state.heading_rad.tolist(), state.lane.tolist(), state.gap_m.tolist(), state.front.tolist())
            if not state.present.all():  # rows only for the vehicles on the road: the others have no position
                rows = compress(rows, state.present.tolist())
            self._writer.writerows(rows)
        if state.k % 100 == 0:
            self._file.flush()

    def close(self) -> None:
        self._file.close()


@dataclass(frozen=True)
class BridgeSettings:
    """How the bridge process runs (from the scenario's [run] and [world])."""

    duration_ms: int
    state_address: str
    command_address: str
    mode: str = "lockstep"
    peer_timeout_s: float = 10.0
    trajectory_every_ms: int = 10
    control_period_ms: int = 10  # vehicles command on steps k % period == 0
    emulator: bool = True  # wait for the emulator's `ready` too


class _Stop(Exception):
    def __init__(self, code: int, status: str, message: str):
        super().__init__(message)
        self.code, self.status, self.message = code, status, message


class _BridgeProcess:
    def __init__(self, spec: WorldSpec, settings: BridgeSettings, out_dir: Path):
        import zmq

        self.zmq = zmq
        self.spec = spec
        self.settings = settings
        self.out_dir = out_dir
        self.vehicles = set(spec.ids)
        self.routing = {f"node-{v}".encode(): v for v in spec.ids}
        self.limits = {v.vehicle: v.accel_limits_mps2 for v in spec.vehicles}
        # Vehicles that take no acceleration: leaders on a profile, and SUMO's own (a route file's)
        self.profiled = {v.vehicle for v in spec.vehicles
                         if v.profile is not None or (spec.kind == "sumo" and v.placement is None)}
        self.peers = set(self.routing) | ({b"emulator"} if settings.emulator else set())
        self.signal_code: int | None = None
        self.completed = 0
        self._rejections = RejectionLog(self.log)
        self.rejected = self._rejections.counts  # {field: n}, exact; the log lines are rate-limited
        self.late_commands = 0
        self.late_steps = 0
        self.collisions: list[dict] = []
        self.early: dict[int, dict] = {}  # step -> {vehicle: acceleration} sent ahead of the bridge
        self.loop_s = 0.0
        self.t0: float | None = None  # the loop's start, once every peer is ready
        self.world: World | None = None
        self.context = zmq.Context()
        self.pub = self.context.socket(zmq.PUB)
        self.pub.setsockopt(zmq.SNDHWM, 0)  # never drop a state: lockstep bounds how far peers lag
        self.pub.setsockopt(zmq.LINGER, 0)
        self.router = self.context.socket(zmq.ROUTER)
        self.router.setsockopt(zmq.LINGER, 0)
        self.router.setsockopt(zmq.ROUTER_MANDATORY, 1)
        self.router.setsockopt(zmq.MAXMSGSIZE, MAX_PEER_MESSAGE_BYTES)  # peers send ready/command: tiny
        self._trajectory: TrajectoryLog | None = None

    @staticmethod
    def log(message: str) -> None:
        print(f"bridge: {message}", file=sys.stderr, flush=True)

    def bind(self) -> None:
        for sock, address in ((self.pub, self.settings.state_address), (self.router, self.settings.command_address)):
            try:
                sock.bind(address)
            except self.zmq.ZMQError as exc:
                raise _Stop(EXIT_BIND_FAILED, "bind_failed", f"cannot bind {address!r}: {exc}") from None
        say(f"listening {self.settings.state_address} {self.settings.command_address}")

    def check_stop(self) -> None:
        if self.signal_code is not None:
            name = "SIGINT" if self.signal_code == EXIT_INTERRUPTED else "SIGTERM"
            raise _Stop(self.signal_code, "interrupted", f"{name} at step {self.completed}")

    def reject(self, peer: bytes, field: str, message: str) -> None:
        self._rejections(field, f"rejected a message from {peer.decode(errors='replace')}: {message}")
        try:
            self.router.send_multipart([peer, encode_error(field, message)], self.zmq.NOBLOCK)
        except self.zmq.ZMQError:
            pass  # the peer is gone: its silence will end the run

    def receive(self, timeout_ms: int):
        """(routing id, decoded message) or None: a queued message first, else wait up to timeout_ms.
        A bad message is rejected here (and None returned)."""
        zmq = self.zmq
        router = self.router
        try:
            peer = router.recv(_NOBLOCK)
        except zmq.Again:
            if not router.poll(timeout_ms):
                return None
            peer = router.recv(_NOBLOCK)
        # Two plain recv calls: recv_multipart's per-frame option queries cost more than the message.
        frames = [peer, router.recv(_NOBLOCK)]
        while router.getsockopt(_RCVMORE):
            frames.append(router.recv(_NOBLOCK))
        if peer not in self.peers:
            self.reject(peer, "routing_id", f"routing id {peer!r} is no peer of this run "
                                            f"(expected node-<id> for ids {sorted(self.vehicles)}, or emulator)")
            return None
        try:
            if len(frames) != 2:
                raise ProtocolError(f"expected one frame, got {len(frames) - 1}", sender=peer.decode())
            return peer, decode(frames[1], peer.decode())
        except ProtocolError as exc:
            self.reject(peer, exc.field or "message", str(exc))
            return None

    def handshake(self) -> None:
        """Publish `sync` until every peer has answered `ready` (its subscription is then live)."""
        waiting = set(self.peers)
        deadline = time.monotonic() + max(STARTUP_TIMEOUT_S, self.settings.peer_timeout_s)
        next_sync = 0.0
        while waiting:
            self.check_stop()
            now = time.monotonic()
            if now > deadline:
                names = ", ".join(sorted(p.decode() for p in waiting))
                raise _Stop(EXIT_PEER_TIMEOUT, "peer_timeout", f"never ready: {names}")
            if now >= next_sync:
                self.pub.send(encode_sync())
                next_sync = now + SYNC_EVERY_S
            got = self.receive(int(SYNC_EVERY_S * 1000))
            if got is not None and got[1]["type"] == "ready":
                waiting.discard(got[0])

    def commands(self, k: int) -> dict:
        """{vehicle: acceleration or None}: every vehicle's command_k (lockstep), or what arrived by
        the step's deadline (paced)."""
        if k % self.settings.control_period_ms:
            return {}  # not a control step: everyone's acceleration holds
        paced = self.settings.mode == "paced"
        got: dict = self.early.pop(k, {})
        pending = self.vehicles - set(got)
        timeout = self.settings.peer_timeout_s
        deadline = (self.t0 + (k + 1) * 1e-3) if paced else time.monotonic() + timeout
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                if paced:
                    self.late_commands += len(pending)
                    break
                raise _Stop(EXIT_PEER_TIMEOUT, "peer_timeout",
                            f"no command for step {k} within {timeout:g} s from vehicle(s) "
                            f"{', '.join(str(v) for v in sorted(pending))}")
            received = self.receive(max(0, int(min(left, 0.2) * 1000)))
            if received is None:
                self.check_stop()
                continue
            peer, message = received
            if message["type"] == "ready":
                continue  # a repeated handshake answer
            try:
                command = command_from_message(message, peer.decode(), self.vehicles, self.limits)
            except ProtocolError as exc:
                self.reject(peer, exc.field or "message", str(exc))
                continue
            if command.vehicle != self.routing.get(peer):
                self.reject(peer, "vehicle", f"field 'vehicle' is {command.vehicle}, but the routing id says "
                                             f"{self.routing.get(peer)}")
                continue
            problem = self.unacceptable(command)
            if problem:  # the protocol's types, but not this vehicle's: the world would end the run
                self.reject(peer, "accel_mps2", problem)
                continue
            if command.k < k and paced:
                continue  # a late command for a step already taken
            if (k < command.k <= k + MAX_EARLY_STEPS and command.k % self.settings.control_period_ms == 0
                    and command.vehicle not in self.early.get(command.k, {})):
                self.early.setdefault(command.k, {})[command.vehicle] = command.accel_mps2  # a peer ahead of us
                continue
            if command.k != k or command.vehicle in got or command.k % self.settings.control_period_ms:
                self.reject(peer, "k", f"field 'k' is {command.k}, the bridge is at step {k} (control steps are "
                                       f"multiples of {self.settings.control_period_ms}"
                                       f"{'; a second command' if command.vehicle in got else ''})")
                continue
            got[command.vehicle] = command.accel_mps2
            pending.discard(command.vehicle)
        return got

    def unacceptable(self, command) -> str | None:
        """Why the world cannot take this command for this vehicle (None: it can): a leader on its
        profile takes none (nil), and SUMO takes one longitudinal number, not a vector."""
        accel = command.accel_mps2
        if accel is None:
            return None
        if command.vehicle in self.profiled:
            return (f"field 'accel_mps2' is {accel!r}, but vehicle {command.vehicle} follows its leader profile "
                    "(or SUMO drives it): it takes no acceleration (send nil)")
        if self.spec.kind == "sumo" and isinstance(accel, tuple):
            return (f"field 'accel_mps2' is {list(accel)!r}: SUMO takes one longitudinal acceleration, "
                    "not a vector")
        return None

    def publish(self, state) -> None:
        self.check_stop()
        self.pub.send(encode_state(state))  # a copy: cheaper than tracking a zero-copy frame this small
        for a, b in state.collisions:
            self.collisions.append({"k": state.k, "vehicles": [a, b]})
            self.log(f"collision at step {state.k}: vehicles {a} and {b}")
        self._trajectory.write(state)

    def run(self) -> None:
        settings = self.settings
        self._trajectory = TrajectoryLog(self.out_dir / "trajectory.csv", settings.trajectory_every_ms)
        self.bind()
        self.world = make_world(self.spec, self.out_dir / "sumo")
        state = self.world.start()
        self.handshake()
        self.t0 = time.monotonic()
        self.publish(state)
        self.completed = 1
        for k in range(settings.duration_ms - 1):
            commands = self.commands(k)
            try:
                state = self.world.step(commands)
            except ValueError as exc:  # a command the world refuses (e.g. a leader commanded)
                raise _Stop(EXIT_WORLD_FAILED, "world_failed", str(exc)) from None
            if settings.mode == "paced":
                due = self.t0 + (k + 1) * 1e-3
                now = time.monotonic()
                if now > due + 1e-3:
                    self.late_steps += 1
                elif now < due:
                    time.sleep(due - now)
            self.publish(state)
            self.completed = k + 2
            if self.completed % 1000 == 0:
                say(f"progress {self.completed}")
        self.loop_s = time.monotonic() - self.t0

    def finish(self, code: int, status: str, message: str) -> None:
        try:
            self.pub.send(encode_end(self.completed, status))
        except self.zmq.ZMQError:
            pass
        if self.world is not None:
            self.world.close()
        if self._trajectory is not None:
            self._trajectory.close()
        self.pub.close(linger=5000)  # the last state and `end` must reach the peers before we go
        self.router.close(0)
        self.context.term()
        if not self.loop_s and self.t0 is not None:
            self.loop_s = time.monotonic() - self.t0
        result = {
            "status": status, "exit_code": code, "message": message, "world": self.spec.kind,
            "interface": self.spec.interface if self.spec.kind == "sumo" else None, "mode": self.settings.mode,
            "steps_completed": self.completed,
            "steps_per_s": self.completed / self.loop_s if self.loop_s > 0 else None,
            "collisions": self.collisions, "rejected": self.rejected,
            "late_commands": self.late_commands, "late_steps": self.late_steps,
        }
        path = self.out_dir / "bridge.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result, indent=2))
        os.replace(tmp, path)


def run_bridge(spec: WorldSpec, settings: BridgeSettings, out_dir: str | Path) -> int:
    """Run the bridge process loop; the exit code (see the module docstring)."""
    from sumo_bridge.network import SumoToolError
    from sumo_bridge.sumo import SumoError

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    proc = _BridgeProcess(spec, settings, out)
    previous = {}
    import threading

    if threading.current_thread() is threading.main_thread():
        def on_signal(signum, _frame):
            proc.signal_code = EXIT_INTERRUPTED if signum == signal.SIGINT else EXIT_TERMINATED

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    # Success only where the loop returns: an unexpected exception is no completed run.
    code, status, message = EXIT_CRASHED, "crashed", "the bridge stopped before its loop ended"
    try:
        proc.run()
        code, status, message = EXIT_OK, "completed", f"completed {settings.duration_ms} steps"
    except _Stop as stop:
        code, status, message = stop.code, stop.status, stop.message
    except (SumoError, SumoToolError) as exc:
        code, status, message = EXIT_WORLD_FAILED, "world_failed", str(exc)
    except KeyboardInterrupt:
        code, status, message = EXIT_INTERRUPTED, "interrupted", f"SIGINT at step {proc.completed}"
    except Exception as exc:  # a bug or a resource failure: said, written, and the exit code says it
        import traceback

        traceback.print_exc()
        code, status, message = EXIT_CRASHED, "crashed", f"{type(exc).__name__} at step {proc.completed}: {exc}"
    finally:
        if code != EXIT_OK:
            proc.log(f"{status}: {message}")
        proc.finish(code, status, message)
        say(f"done {proc.completed}")
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code
