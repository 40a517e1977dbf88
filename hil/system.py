"""The system level: a whole scenario in one process, no IQ samples, no sockets (`[radio] phy = "abstract"`).

The same pieces as the testbed, called directly (ARCHITECTURE.md, "Two levels of detail, one vehicle"):
the world in-process (libsumo or the kinematic world, sumo_bridge.world), every vehicle's stack
(node.stack.VehicleStack: traffic, application, parallel communications, MAC, controller: the code the
vehicle processes run), the scene's channel (radio.channel.scene, as the emulator's) and, in place of
waveforms and receivers, the PHY abstraction (radio.abstraction.receptions: SINR per RB, MIESM, the
BLER tables our IQ receiver produced).

Each subframe k follows the testbed's order exactly, so the two levels differ only in the PHY:
1. the world steps to k+1 with the commands of step k (a control step) or none (the last ones hold);
2. RX_k of every vehicle from TX_k at the positions of state_k;
3. per vehicle (scenario order): TX_{k+1} from state_{k+1} (a vehicle builds it before it decodes RX_k,
   node.process), then RX_k heard (MAC sensing; the application gets its frames in ms k+1), its
   statuses of ms k+1 logged, and on a control step its command_{k+1}.

The run directory is the testbed's: scenario.json, vehicle-<id>.csv, status-<id>.csv and app-<id>.json,
occupancy.csv, trajectory.csv (with a world), metrics.json and the plots, plus system.json (status,
subframes completed, real-time factor, cost per subframe; emulator.json's counterpart). Logs are
written as the run goes; Ctrl-C (or SIGTERM) stops at a subframe boundary and the results of what was
done are written. The same scenario and seed give the same files, bit for bit.
"""
from __future__ import annotations

import csv
import json
import os
import time
import traceback
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from hil.launcher import RunOutcome, RunSignals, Terminated, write_results
from hil.scenario import Scenario
from node.stack import LOG_FIELDS, STATUS_FIELDS, VehicleStack, end_row, tx_row
from radio.abstraction.receptions import SubframeAbstraction
from radio.channel.scene import ChannelScene
from radio.numerology import numerology_for_bandwidth

__all__ = ["SystemLevel", "run_system"]

FLUSH_EVERY_MS = 100


class SystemLevel:
    """One scenario's world, vehicle stacks, scene and PHY abstraction; `run` writes the run directory."""

    def __init__(self, scenario: Scenario, run_dir: Path):
        if scenario.radio.phy != "abstract":
            raise ValueError(f"radio.phy is {scenario.radio.phy!r}: the system level runs phy = \"abstract\"")
        self.scenario = scenario
        self.run_dir = Path(run_dir)
        self.ids = [v.id for v in scenario.vehicles]
        self.stacks = {v: VehicleStack(scenario.node_config(v)) for v in self.ids}
        self.scene = ChannelScene(scenario.channel_spec())
        self.phy = SubframeAbstraction(self.scene, scenario.radio.pool(),
                                       numerology_for_bandwidth(scenario.radio.bandwidth_mhz))
        self._velocities = np.array([v.velocity_mps for v in scenario.vehicles], float)
        self.completed = 0
        self.cost_s = 0.0
        self.loop_s = 0.0
        self.collisions: list[dict] = []

    def _positions(self, k: int, state):
        """(positions, velocities) (N, 3) at subframe k: the world's, or constant velocity."""
        if state is not None:
            return state.position_m, state.velocity_mps
        return self.scenario.positions_at(k), self._velocities

    def run(self, progress=None, signals=None) -> tuple[int, str]:
        """(exit code, message): 0 completed, 1 crashed, 130 interrupted, 143 terminated (signals: the
        launcher's RunSignals, told when the loop is over)."""
        scenario = self.scenario
        run_dir = self.run_dir
        duration = scenario.run.duration_ms
        last = duration - 1
        power = scenario.radio.tx_power_dbm
        period = scenario.world.control_period_ms
        world = None
        code, message = 0, "completed"
        with ExitStack() as files:
            def open_csv(name: str, fields, dict_rows: bool):
                handle = files.enter_context((run_dir / name).open("w", newline=""))
                writer = csv.DictWriter(handle, fieldnames=fields) if dict_rows else csv.writer(handle)
                writer.writeheader() if dict_rows else writer.writerow(fields)
                handles.append(handle)
                return writer

            handles: list = []
            logs = {v: open_csv(f"vehicle-{v}.csv", LOG_FIELDS, True) for v in self.ids}
            status_logs = {v: open_csv(f"status-{v}.csv", STATUS_FIELDS, False)
                           for v, stack in self.stacks.items() if stack.app is not None}
            occupancy = open_csv("occupancy.csv", ("subframe", "transmitters", "n_on_air"), False)
            trajectory = None
            started = time.monotonic()
            try:
                state = None
                if scenario.world.kind != "none":
                    from sumo_bridge.bridge import TrajectoryLog
                    from sumo_bridge.world import make_world

                    world = make_world(scenario.world_spec(), run_dir / "sumo")
                    trajectory = TrajectoryLog(run_dir / "trajectory.csv", scenario.world.trajectory_every_ms)
                    state = world.start()
                    self._publish(state, trajectory)
                commands = {}
                built = {}
                for v, stack in self.stacks.items():
                    built[v] = self._build(v, 0, state, logs[v])
                    if v in status_logs:
                        status_logs[v].writerows(stack.app.log_rows(0))
                    if world is not None and last > 0:
                        commands[v] = stack.command(state)
                started = time.monotonic()
                for k in range(duration):
                    t0 = time.perf_counter()
                    positions, velocities = self._positions(k, state)
                    following = state
                    if world is not None and k < last:
                        following = world.step(commands if k % period == 0 else {})
                        commands = {}
                        self._publish(following, trajectory)
                    transmissions = {v: (tx, power) for v, tx in built.items() if tx is not None}
                    if transmissions:
                        occupancy.writerow([k, " ".join(str(v) for v in sorted(transmissions)), len(transmissions)])
                    receptions = self.phy.receptions(k, transmissions, positions, velocities)
                    deliver_k = k + 1 if k < last else k
                    for v, stack in self.stacks.items():
                        if k < last:
                            built[v] = self._build(v, k + 1, following, logs[v])
                        logs[v].writerows(stack.hear(k, receptions[v], deliver_k))
                        if v in status_logs and k < last:
                            status_logs[v].writerows(stack.app.log_rows(k + 1))
                        if world is not None and k + 1 < last and (k + 1) % period == 0:
                            commands[v] = stack.command(following)
                    state = following
                    self.cost_s += time.perf_counter() - t0
                    self.completed = k + 1
                    if self.completed % FLUSH_EVERY_MS == 0:
                        for handle in handles:
                            handle.flush()
                    if progress is not None and self.completed % scenario.run.progress_every_ms == 0:
                        progress(self.completed)
            except KeyboardInterrupt:
                code, message = 130, f"interrupted at subframe {self.completed}"
            except Terminated:
                code, message = 143, f"terminated (SIGTERM) at subframe {self.completed}"
            except Exception as exc:  # a crash still leaves the results of what was done
                traceback.print_exc()
                code, message = 1, f"crashed at subframe {self.completed}: {exc!r}"
            finally:
                if signals is not None:
                    signals.stopping()  # from here a signal no longer cuts the results off
                self.loop_s = time.monotonic() - started
                for v in self.ids:
                    logs[v].writerow(end_row(self.completed))
                if trajectory is not None:
                    trajectory.close()
                if world is not None:
                    world.close()
        for v, stack in self.stacks.items():
            summary = stack.summary(self.completed)
            if summary is not None:
                (run_dir / f"app-{v}.json").write_text(json.dumps(summary, indent=2))
        return code, message

    def _build(self, v: int, k: int, state, log):
        """Vehicle v's TX_k (a SidelinkTransmission or None), its tx row logged."""
        tx, packet = self.stacks[v].next_transmission(k, state)
        if packet is not None:
            log.writerow(tx_row(k, packet))
        return tx

    def _publish(self, state, trajectory) -> None:
        trajectory.write(state)
        for a, b in state.collisions:
            self.collisions.append({"k": state.k, "vehicles": [a, b]})

    def results(self, code: int, message: str) -> dict:
        return {
            "scenario": self.scenario.name, "phy": "abstract", "status": "completed" if code == 0 else message,
            "exit_code": code, "duration_ms": self.scenario.run.duration_ms, "subframes_completed": self.completed,
            "real_time_factor": self.loop_s / (self.completed * 1e-3) if self.completed else None,
            "cost": {"mean_us_per_subframe": self.cost_s / self.completed * 1e6 if self.completed else None},
            "collisions": self.collisions,
        }


def run_system(scenario: Scenario, run_dir: Path, progress=None):
    """`hil run` of a phy = "abstract" scenario: the run directory, metrics and plots; a launcher.RunOutcome."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "scenario.json").write_text(json.dumps(scenario.to_dict(), indent=2))
    system = SystemLevel(scenario, run_dir)

    with RunSignals() as signals:  # a signal after the loop no longer interrupts the writing of the results
        code, message = system.run(progress, signals)
        path = run_dir / "system.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(system.results(code, message), indent=2))
        os.replace(tmp, path)
        metrics = write_results(scenario, run_dir, code, system.completed,
                                system.collisions if scenario.world.kind != "none" else None)
    return RunOutcome(code, message, run_dir, metrics)
