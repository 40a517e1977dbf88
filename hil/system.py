"""The system level: a whole scenario in one process, no IQ samples, no sockets (`[radio] phy = "abstract"`).

The same pieces as the testbed, called directly (ARCHITECTURE.md, "Two levels of detail, one vehicle"):
the world in-process (libsumo or the kinematic world, sumo_bridge.world), every vehicle's stack
(node.stack.VehicleStack: traffic, application, parallel communications, MAC, controller: the code the
vehicle processes run), the scene's channel (radio.channel.scene, as the emulator's) and, in place of
waveforms and receivers, the PHY abstraction (radio.abstraction.receptions: SINR per RB, MIESM, the
BLER tables our IQ receiver produced).

Each subframe k follows the testbed's order exactly, so the two levels differ only in the PHY:
1. the world steps to k+1 with the commands of step k (a control step) or none (the last ones hold);
   a vehicle whose presence on the road changes is told (VehicleStack.set_present: its enter/leave row);
2. RX_k of every vehicle from TX_k at the positions of state_k;
3. per vehicle (scenario order): TX_{k+1} from state_{k+1} (a vehicle builds it before it decodes RX_k,
   node.process), then RX_k heard (MAC sensing; the application gets its frames in ms k+1), its
   statuses of ms k+1 logged, and on a control step its command_{k+1}.

Many vehicles, one process (`batched`, the default): a vehicle with an application builds its TX
every ms, as in its process. The others (traffic generator, MAC) do nothing most ms, so their
`next_transmission` is called only at their `VehicleStack.wakeup` subframes (the traffic's next
packet, the MAC's next reserved subframe; the calls in between would change nothing). Every vehicle's
hearing is done at once: the subframe's sensing goes into one SensingBuffers array that their MACs
read (node.mac.record_sensing, the code SpsMac.observe runs), the CBR is their MAC's own, their log
rows are the ones VehicleStack.hear writes, formatted many at a time, and an application vehicle takes
the blocks it decoded and hears of its CRC failures (VehicleStack.deliver_block, crc_failure, as hear
does).
`batched=False` sends every vehicle through its stack every ms; a test checks both give the same files.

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
from pathlib import Path

import numpy as np
from numba import njit

from hil.launcher import RunOutcome, RunSignals, Terminated, write_results
from hil.lifetime import signal_behind
from hil.scenario import Scenario
from node.mac import SensingBuffers, channel_busy_ratios, record_sensing, warm_up as warm_up_mac
from node.eventlog import LOG_FIELDS, cbr_row, end_row, log_line, reception_rows, rsrps_to_dbm, tx_rows
from node.stack import CBR_EVERY_MS, STATUS_HEADER, VehicleStack, status_text
from radio.abstraction.receptions import SubframeAbstraction
from radio.channel.scene import ChannelScene
from radio.numerology import numerology_for_bandwidth

__all__ = ["SystemLevel", "run_system"]

FLUSH_EVERY_MS = 100
# What the batched hearing needs of a transmission on air (SystemLevel.built)
_SENT_FIELDS = ("sender_id", "seq", "subchannel", "created_subframe", "n_subchannels", "reservation_ms")
_NEVER = np.iinfo(np.int64).max


class _Logs:
    """Every vehicle's event log (vehicle-<id>.csv): rows gathered in memory in the order they happen,
    with the vehicle each is for, and written every FLUSH_EVERY_MS, each vehicle's rows in their order.
    Rows come as Python lines (`add`) or as a compiled pass's bytes (`add_rows`, node.eventlog)."""

    def __init__(self, run_dir: Path, ids):
        # Unbuffered: every flush writes each vehicle's new rows with one system call.
        self.handles = [(run_dir / f"vehicle-{v}.csv").open("wb", buffering=0) for v in ids]
        header = (",".join(LOG_FIELDS) + "\r\n").encode()
        for handle in self.handles:
            handle.write(header)
        self._lines: list[tuple[int, str]] = []  # (vehicle, line) not yet in a chunk
        self._chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (vehicle per row, bytes, row lengths)

    def add(self, vehicle: int, line: str) -> None:
        self._lines.append((vehicle, line))

    def add_rows(self, vehicles: np.ndarray, text: np.ndarray, lengths: np.ndarray) -> None:
        self._seal()
        self._chunks.append((vehicles, text, lengths))

    def _seal(self) -> None:
        if self._lines:
            vehicles, lines = zip(*self._lines)
            self._lines.clear()
            text = np.frombuffer("".join(lines).encode("ascii"), np.uint8)  # numbers and event names only
            self._chunks.append((np.array(vehicles, np.int64), text, np.array([len(x) for x in lines], np.int64)))

    def flush(self) -> None:
        self._seal()
        if self._chunks:
            vehicles, text, lengths = (np.concatenate(c) for c in zip(*self._chunks))
            self._chunks.clear()
            by_vehicle, end = _by_vehicle(vehicles, text, lengths, len(self.handles))
            by_vehicle = memoryview(by_vehicle)
            for i in np.flatnonzero(np.diff(end)).tolist():
                _write_all(self.handles[i], by_vehicle[end[i]:end[i + 1]])

    def close(self) -> None:
        self.flush()
        for handle in self.handles:
            handle.close()


def _write_all(handle, data: memoryview) -> None:
    """All of data to an unbuffered file (a raw write may take only part of it)."""
    while data:
        data = data[handle.write(data):]


@njit(cache=True, nogil=True)
def _by_vehicle(vehicles, text, lengths, n_vehicles):
    """The rows of `text` (row r: lengths[r] bytes, for vehicles[r]) grouped by vehicle, each vehicle's
    in their order (a counting sort), and where each vehicle's bytes end ([0] + cumulative sizes)."""
    end = np.zeros(n_vehicles + 1, np.int64)
    for r in range(vehicles.size):
        end[vehicles[r] + 1] += lengths[r]
    for v in range(n_vehicles):
        end[v + 1] += end[v]
    fill = end[:-1].copy()
    out = np.empty(text.size, np.uint8)
    start = 0
    for r in range(vehicles.size):
        v, n = vehicles[r], lengths[r]
        out[fill[v]:fill[v] + n] = text[start:start + n]
        fill[v] += n
        start += n
    return out, end


class SystemLevel:
    """One scenario's world, vehicle stacks, scene and PHY abstraction; `run` writes the run directory."""

    def __init__(self, scenario: Scenario, run_dir: Path, batched: bool = True):
        if scenario.radio.phy != "abstract":
            raise ValueError(f"radio.phy is {scenario.radio.phy!r}: the system level runs phy = \"abstract\"")
        self.scenario = scenario
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.ids = [v.id for v in scenario.vehicles]
        pool = scenario.radio.pool()
        self.buffers = SensingBuffers.empty(len(self.ids), scenario.mac.sensing_window_ms, pool.n_subchannels)
        self.stacks = [VehicleStack(scenario.node_config(v), (self.buffers, i)) for i, v in enumerate(self.ids)]
        self.scene = ChannelScene(scenario.channel_spec())
        self.phy = SubframeAbstraction(self.scene, pool, numerology_for_bandwidth(scenario.radio.bandwidth_mhz),
                                       scenario.radio.inband_emission, scenario.radio.tx_power_dbm)
        # Vehicles scheduled together (no application: batch) or each every ms (single). Batched, every
        # vehicle is heard together (sensing, CBR and log rows at once); an application vehicle then
        # takes its decoded blocks and CRC failures itself (VehicleStack.deliver_block, crc_failure).
        self.batch = np.array([i for i, s in enumerate(self.stacks) if batched and s.app is None], np.int64)
        self.single = [i for i, s in enumerate(self.stacks) if not (batched and s.app is None)]
        self.hear_together = batched
        self.hearing_mac = np.array([i for i, s in enumerate(self.stacks) if batched and s.mac is not None], np.int64)
        self._in_batch = np.zeros(len(self.ids), bool)  # scheduled together
        self._in_batch[self.batch] = True
        self._has_mac = np.zeros(len(self.ids), bool)
        self._has_mac[self.hearing_mac] = True
        self._everyone_has_mac = self.hearing_mac.size == len(self.ids)
        self._cbr_threshold_mw = np.array([self.stacks[i].mac.cbr_threshold_mw for i in self.hearing_mac])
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
        period = scenario.world.control_period_ms
        power = scenario.radio.tx_power_dbm
        world = trajectory = None
        code, message = 0, "completed"
        self.logs = _Logs(run_dir, self.ids)
        status_files = {}
        for i, stack in enumerate(self.stacks):
            if stack.app is not None:
                status_files[i] = handle = (run_dir / f"status-{self.ids[i]}.csv").open("w", newline="")
                handle.write(STATUS_HEADER)
        occupancy_file = (run_dir / "occupancy.csv").open("w", newline="")
        occupancy = csv.writer(occupancy_file)
        occupancy.writerow(("subframe", "transmitters", "n_on_air"))
        # The TX of the coming subframe: vehicle index -> (SidelinkTransmission, Packet), in index order.
        self.built: dict = {}
        self.wake = np.full(len(self.ids), _NEVER, np.int64)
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
                self._present = np.ones(len(self.ids), bool)
                self._tell_presence(0, state.present)
            commands = {}
            self._warm_up()
            self._build_all(0, state, np.arange(len(self.ids)))
            for i, handle in status_files.items():
                handle.write(status_text(self.stacks[i].status_rows(0)))
            if world is not None and last > 0:
                commands = {self.ids[i]: stack.command(state) for i, stack in enumerate(self.stacks)}
            started = time.monotonic()
            for k in range(duration):
                t0 = time.perf_counter()
                positions, velocities = self._positions(k, state)
                following = state
                if world is not None and k < last:
                    following = world.step(commands if k % period == 0 else {})
                    commands = {}
                    self._publish(following, trajectory)
                    if following.present is not state.present:  # a world keeps one mask while nobody enters or leaves
                        self._tell_presence(k + 1, following.present)
                sending = list(self.built)
                if sending:
                    occupancy.writerow([k, " ".join(str(self.ids[i]) for i in sending), len(sending)])
                outcome = self.phy.receptions(k, {self.ids[i]: (self.built[i][0], power) for i in sending},
                                              positions, velocities, state.present if state is not None else None)
                sent = {i: self.built[i][1] for i in sending}
                if k < last:  # TX_{k+1} before RX_k is heard, as in a vehicle process
                    self.built = {}
                    due = self.batch[self.wake[self.batch] == k + 1] if self.batch.size else self.batch
                    self._build_all(k + 1, following, np.concatenate([np.array(self.single, np.int64), due]))
                deliver_k = k + 1 if k < last else k
                deliveries = outcome.deliveries() if self.hear_together and self.single else None
                failures = outcome.crc_failures() if self.hear_together and self.single else None
                for i in self.single:
                    stack = self.stacks[i]
                    if self.hear_together:  # heard with the others below; its frames now, as hear() would
                        for block in deliveries.get(i, ()):
                            stack.deliver_block(deliver_k, block)
                        for _ in range(failures.get(i, 0)):
                            stack.crc_failure(k)
                    else:
                        for row in stack.hear(k, outcome.reception(i), deliver_k):
                            self.logs.add(i, log_line(row))
                    if i in status_files and k < last:
                        status_files[i].write(status_text(stack.status_rows(k + 1)))
                    if world is not None and k + 1 < last and (k + 1) % period == 0:
                        commands[self.ids[i]] = stack.command(following)
                if self.hear_together:
                    self._hear_batch(k, outcome, sent)
                if self.batch.size and world is not None and k + 1 < last and (k + 1) % period == 0:
                    commands.update({self.ids[i]: self.stacks[i].command(following) for i in self.batch})
                state = following
                self.cost_s += time.perf_counter() - t0
                self.completed = k + 1
                if self.completed % FLUSH_EVERY_MS == 0:
                    self._flush(status_files, occupancy_file)
                if progress is not None and self.completed % scenario.run.progress_every_ms == 0:
                    progress(self.completed)
        except KeyboardInterrupt:
            code, message = 130, f"interrupted at subframe {self.completed}"
        except Terminated:
            code, message = 143, f"terminated (SIGTERM) at subframe {self.completed}"
        except Exception as exc:  # a crash still leaves the results of what was done
            stop = signal_behind(exc, (KeyboardInterrupt, Terminated))
            if isinstance(stop, Terminated):
                code, message = 143, f"terminated (SIGTERM) at subframe {self.completed}"
            elif stop is not None:
                code, message = 130, f"interrupted at subframe {self.completed}"
            else:
                traceback.print_exc()
                code, message = 1, f"crashed at subframe {self.completed}: {exc!r}"
        finally:
            if signals is not None:
                signals.stopping()  # from here a signal no longer cuts the results off
            self.loop_s = time.monotonic() - started
            end = log_line(end_row(self.completed))
            for i in range(len(self.ids)):
                self.logs.add(i, end)
            self._flush(status_files, occupancy_file)
            self.logs.close()
            for handle in status_files.values():
                handle.close()
            occupancy_file.close()
            if trajectory is not None:
                trajectory.close()
            if world is not None:
                world.close()
        for i, stack in enumerate(self.stacks):
            summary = stack.summary(self.completed)
            if summary is not None:
                (run_dir / f"app-{self.ids[i]}.json").write_text(json.dumps(summary, indent=2))
        return code, message

    def _warm_up(self) -> None:
        """Load the compiled kernels before the loop (numba does it at a function's first call): the MAC's,
        the abstraction's and the scene's, and the logs'."""
        if any(stack.mac is not None for stack in self.stacks):
            warm_up_mac(self.scenario.mac, self.scenario.radio.pool().n_subchannels)
        self.phy.prepare()
        one = np.ones(1, np.int64)
        rsrps_to_dbm(np.ones(1))
        tx_rows(0, one, one, one, one)
        _by_vehicle(np.zeros(1, np.int64), *reception_rows(0, np.zeros(1, np.int64), [True], [-90.0], one, one, one,
                                                             one, one), 1)

    def _build_all(self, k: int, state, vehicles) -> None:
        """TX_k of these vehicles (scenario order), their tx rows logged, and the next subframe each of
        the batched ones needs building again."""
        for i in np.sort(vehicles).tolist():
            stack = self.stacks[i]
            tx, packet = stack.next_transmission(k, state)
            if packet is not None:
                self.built[i] = (tx, (self.ids[i], packet.seq, packet.subchannel, packet.created_subframe,
                                      packet.n_subchannels, tx.sci.reservation_ms))
            self._schedule(i, k + 1)
        if self.built:  # their tx rows (node.eventlog.tx_row), formatted together
            fields = np.array([f for _, f in self.built.values()], np.int64)
            self.logs.add_rows(np.array(list(self.built), np.int64), *tx_rows(k, *fields[:, 1:5].T))

    def _tell_presence(self, k: int, present: np.ndarray) -> None:
        """The vehicles whose presence on the road changed in subframe k (the world's mask against the
        last one) told so (VehicleStack.set_present: their enter/leave rows) before TX_k is built; a
        batched one that enters wakes when its stack next has something to do."""
        for i in np.flatnonzero(present != self._present).tolist():
            stack = self.stacks[i]
            row = stack.set_present(k, bool(present[i]))
            if row is not None:
                self.logs.add(i, log_line(row))
            if self._in_batch[i]:
                self._schedule(i, k)
        self._present = present

    def _schedule(self, i: int, k: int) -> None:
        """Vehicle i next needs building at its stack's wakeup from subframe k on (never: _NEVER)."""
        wake = self.stacks[i].wakeup(k)
        self.wake[i] = _NEVER if wake is None else wake

    def _hear_batch(self, k: int, outcome, sent: dict) -> None:
        """What VehicleStack.hear does, for every vehicle of subframe k at once: the CBR row, the MAC's
        sensing, a row per decoded SCI (an application vehicle's frames are delivered by the loop).
        sent: vehicle index -> its transmission's _SENT_FIELDS."""
        if k % CBR_EVERY_MS == 0 and k:  # over subframes k-100 .. k-1, before k's sensing
            on_road = np.array([self.stacks[i].on_road(k) for i in self.hearing_mac.tolist()], bool)
            vehicles = self.hearing_mac[on_road]
            ratios = channel_busy_ratios(self.buffers, vehicles, k, self._cbr_threshold_mw[on_road])
            for i, cbr in zip(vehicles.tolist(), ratios.tolist()):
                self.logs.add(i, log_line(cbr_row(k, cbr)))
        receivers, rx, tx, ok, rsrp = outcome.receivers, outcome.rx, outcome.tx, outcome.crc_ok, outcome.rsrp_mw
        rsrp_dbm = rsrps_to_dbm(rsrp)
        # Per transmission on air (scenario order): sender id, seq, subchannel, created, L_subCH, reservation.
        fields = np.array([sent[i] for i, _, _ in outcome.on_air], np.int64).reshape(-1, len(_SENT_FIELDS))
        rx_nodes = receivers[rx]
        if self.hearing_mac.size:
            # As sensing_report and SpsMac.observe_mw take it: S-RSSI in mW, SCIs by their first subchannel.
            listening = slice(None) if self._everyone_has_mac else self._has_mac[receivers]
            mine = slice(None) if self._everyone_has_mac else self._has_mac[rx_nodes]
            t = tx[mine]
            record_sensing(self.buffers, receivers[listening], k, outcome.s_rssi_mw[listening],
                           (rx_nodes[mine], fields[t, 2], fields[t, 4], fields[t, 5], rsrp_dbm[mine]))
        # The rows VehicleStack.hear writes (node.eventlog), all receivers' at once.
        self.logs.add_rows(rx_nodes, *reception_rows(k, tx, ok, rsrp_dbm, *fields[:, :5].T))

    def _flush(self, status_files, occupancy_file) -> None:
        self.logs.flush()
        for handle in status_files.values():
            handle.flush()
        occupancy_file.flush()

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


def run_system(scenario: Scenario, run_dir: Path, progress=None, batched: bool = True) -> RunOutcome:
    """`hil run` of a phy = "abstract" scenario: the run directory, metrics and plots."""
    system = SystemLevel(scenario, run_dir, batched)
    run_dir = system.run_dir
    (run_dir / "scenario.json").write_text(json.dumps(scenario.to_dict(), indent=2))
    with RunSignals() as signals:  # a signal after the loop no longer interrupts the writing of the results
        code, message = system.run(progress, signals)
        path = run_dir / "system.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(system.results(code, message), indent=2))
        os.replace(tmp, path)
        metrics = write_results(scenario, run_dir, code, system.completed,
                                system.collisions if scenario.world.kind != "none" else None)
    return RunOutcome(code, message, run_dir, metrics)
