"""`hil run`: spawn the channel emulator and every vehicle as separate OS processes, supervise them,
show progress, and write the run directory (resolved scenario, per-vehicle event logs, occupancy,
metrics.json, plots), and, when the scenario has a world, the bridge (SUMO or the kinematic world:
trajectory.csv, bridge.json).

Processes start each other by command line (`python -m hil.cli emulator|node ...`), each loading the
same scenario file with the same overrides. If any process fails, or the user presses Ctrl-C (or the
launcher gets SIGTERM: exit 143), every process is stopped (SIGINT, then SIGKILL after a grace period,
at once on a second Ctrl-C), and the metrics of what was logged so far are still written. Each child
also stops by itself when the launcher dies, however it dies (hil.lifetime). Nothing is left running
and no port stays bound.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from hil.lifetime import PARENT_PID_ENV
from hil.scenario import Scenario

GRACE_S = 5.0
# Resident memory of one testbed process (a vehicle: numpy, numba, the sidelink stack, measured 250-275 MB
# on the development VM; the emulator ~250 MB with its noise bank). `hil run` refuses a scenario whose
# processes would need more than the machine has available, unless told --yes.
PROCESS_MEMORY_MB = 270


def available_memory_mb() -> float | None:
    """MemAvailable of /proc/meminfo in MB (None where there is no such file)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def memory_shortfall(scenario: Scenario) -> str | None:
    """Why the machine cannot hold this scenario's processes (None if it can, or cannot tell; the
    system level is one process)."""
    if scenario.radio.phy == "abstract":
        return None
    processes = len(scenario.vehicles) + 1 + (scenario.world.kind != "none")
    need = processes * PROCESS_MEMORY_MB
    have = available_memory_mb()
    if have is None or need <= have:
        return None
    return (f"vehicles: {len(scenario.vehicles)} vehicles make {processes} processes, about {need / 1024:.1f} GB "
            f"at {PROCESS_MEMORY_MB} MB each, and this machine has {have / 1024:.1f} GB available")


def free_tcp_address(host: str = "127.0.0.1") -> str:
    """A tcp:// address on a port the OS says is free right now (loopback by default)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp://{host}:{s.getsockname()[1]}"


@dataclass
class RunOutcome:
    """How a run ended."""

    exit_code: int
    message: str
    run_dir: Path
    metrics: dict | None


def _spawn(args: list[str], log_path: Path, pipe_stdout: bool = False) -> subprocess.Popen:
    """A child `python -m hil.cli ...`; stderr (and stdout unless piped to us) goes to its log file."""
    with log_path.open("w") as log:
        # One BLAS thread per process: idle OpenBLAS threads otherwise spin on the other core.
        env = dict(os.environ, PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                   **{PARENT_PID_ENV: str(os.getpid())})  # the child stops when we die (hil.lifetime)
        return subprocess.Popen([sys.executable, "-m", "hil.cli", *args], stdout=subprocess.PIPE if pipe_stdout else log,
                                stderr=log, text=True, env=env)


class Terminated(Exception):
    """SIGTERM reached the launcher: stop like Ctrl-C, exit 143."""


class RunSignals:
    """The launcher's signal handling. While the run goes, SIGINT is KeyboardInterrupt and SIGTERM
    raises Terminated; from the first of them on (and once the run is `stopping()`), further signals
    no longer interrupt the writing of the results: they set `hurry`, and the children still running
    are killed at once instead of after their grace period."""

    def __init__(self) -> None:
        self.hurry = threading.Event()
        self._previous: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous[signal.SIGTERM] = signal.signal(signal.SIGTERM, self._first)
            previous = signal.getsignal(signal.SIGINT)
            self._previous[signal.SIGINT] = previous
            if previous is signal.default_int_handler:
                signal.signal(signal.SIGINT, self._first)
        return self

    def _first(self, signum, _frame):
        # A second signal may already be pending (both arrive while a compiled kernel holds the
        # interpreter): it must not interrupt the except/finally that handles this one.
        self.stopping()
        raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    def _again(self, *_):
        self.hurry.set()

    def stopping(self) -> None:
        if self._previous:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._again)

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _stop_all(processes: dict[str, subprocess.Popen], already_signalled: bool = False,
              hurry: threading.Event | None = None) -> None:
    """Stop every child: SIGINT (unless a terminal's Ctrl-C already reached them), then SIGKILL after
    GRACE_S, or at once when `hurry` is set (a second Ctrl-C)."""
    hurry = hurry or threading.Event()

    def wait_all(seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (time.monotonic() < deadline and not hurry.is_set()
               and any(p.poll() is None for p in processes.values())):
            time.sleep(0.02)

    if already_signalled:
        wait_all(1.0)
    for proc in processes.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    wait_all(GRACE_S)
    for proc in processes.values():
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def launch(scenario_path: Path, overrides: list[str], scenario: Scenario, run_dir: Path, progress=None) -> RunOutcome:
    """Run the testbed; `progress(subframes_done)` is called as the emulator reports."""
    from node.process import WARM_DONE, WARM_LOCK

    run_dir.mkdir(parents=True, exist_ok=True)
    warm_files = [run_dir / WARM_LOCK, run_dir / WARM_DONE]  # the vehicles' warm-up turn (node.process)
    for path in warm_files:  # a reused run directory: this run's first vehicle warms up first again
        path.unlink(missing_ok=True)
    (run_dir / "scenario.json").write_text(json.dumps(scenario.to_dict(), indent=2))
    address = free_tcp_address()
    common = [str(scenario_path), *[f"--set={o}" for o in overrides], "--out", str(run_dir)]
    processes = {}
    if scenario.world.kind != "none":  # the bridge first: it builds the road and starts SUMO
        state_address = free_tcp_address()
        command_address = free_tcp_address()
        while command_address == state_address:
            command_address = free_tcp_address()
        common += ["--bridge-state", state_address, "--bridge-command", command_address]
        processes["bridge"] = _spawn(["bridge", *common], run_dir / "bridge.log")
    processes["emulator"] = _spawn(["emulator", *common, "--address", address], run_dir / "emulator.log", True)
    for v in scenario.vehicles:
        processes[f"vehicle {v.id}"] = _spawn(["node", *common, "--id", str(v.id), "--emulator", address],
                                              run_dir / f"vehicle-{v.id}.log")
    done = [0]

    def follow_emulator() -> None:
        for line in processes["emulator"].stdout:
            word, _, value = line.partition(" ")
            if word in ("progress", "done") and value.strip().isdigit():
                done[0] = int(value)
                if progress:
                    progress(done[0])

    reader = threading.Thread(target=follow_emulator, daemon=True)
    reader.start()
    with RunSignals() as signals:
        return _supervise(processes, reader, signals, scenario, run_dir, done, warm_files)


def run_scenario(scenario_path: Path, overrides: list[str], scenario: Scenario, run_dir: Path,
                 progress=None) -> RunOutcome:
    """One run of `hil run` (and of each point of `hil sweep`): phy = "abstract" in this process
    (hil.system), phy = "iq" as the multi-process testbed (`launch`)."""
    if scenario.radio.phy == "abstract":
        from hil.system import run_system

        return run_system(scenario, run_dir, progress)
    return launch(scenario_path, overrides, scenario, run_dir, progress)


def _supervise(processes, reader, signals, scenario, run_dir, done, warm_files) -> RunOutcome:
    code, message = 0, "completed"
    interrupted = False
    try:
        while True:
            states = {name: proc.poll() for name, proc in processes.items()}
            failed = {name: rc for name, rc in states.items() if rc not in (None, 0)}
            if failed:
                name, rc = next(iter(failed.items()))
                code, message = 1, f"{name} exited with code {rc} at subframe {done[0]}; see {run_dir}/*.log"
                break
            if all(rc == 0 for rc in states.values()):
                break
            time.sleep(0.05)
    except KeyboardInterrupt:
        code, message, interrupted = 130, f"interrupted at subframe {done[0]}", True
    except Terminated:
        code, message = 143, f"terminated (SIGTERM) at subframe {done[0]}"
    finally:
        signals.stopping()  # from here a signal hurries the stop; it never cuts the results off
        _stop_all(processes, already_signalled=interrupted, hurry=signals.hurry)
        # Every child is gone, so the emulator's pipe is at EOF and the reader ends; closing the pipe
        # while the reader still blocks in it would deadlock on the file's lock.
        reader.join()
        processes["emulator"].stdout.close()
        for path in warm_files:
            path.unlink(missing_ok=True)
    completed = scenario.run.duration_ms
    if code:
        try:  # the emulator's own count is exact; the progress lines may lag it
            completed = json.loads((run_dir / "emulator.json").read_text())["subframes_completed"]
        except (OSError, ValueError, KeyError):
            completed = done[0]
    collisions = None
    bridge = run_dir / "bridge.json"
    if bridge.exists():
        try:
            collisions = json.loads(bridge.read_text())["collisions"]
        except (ValueError, KeyError):
            collisions = "unreadable"
    metrics = write_results(scenario, run_dir, code, completed, collisions)
    return RunOutcome(code, message, run_dir, metrics)


def write_results(scenario: Scenario, run_dir: Path, code: int, completed: int, collisions=None,
                  link_range_m: float | None = None) -> dict:
    """metrics.json, the metric tables (prr_by_distance.csv, packet_delay.csv, update_delay.csv,
    data_age.csv, cbr.csv) and the plots (prr_by_distance.png, cdf.png, ...) of a run directory whose
    logs cover `completed` subframes (either level of detail writes the same logs); collisions: the
    world's list, None without a world, "unreadable" when its file was; link_range_m: the range of the
    links whose update delay and data age count (None: hil.results.LINK_RANGE_M). The figures only
    with scenario.run.plots."""
    from hil.plots import plot_cdfs, plot_prr_by_distance, plot_status, plot_trajectory
    from hil.results import LINK_RANGE_M, analyse_run, compute_status_metrics, json_safe, write_tables

    analysis = analyse_run(scenario, run_dir, completed, LINK_RANGE_M if link_range_m is None else link_range_m)
    metrics = analysis.metrics
    metrics["complete"] = code == 0
    metrics["subframes_done"] = completed
    # The UAV formation (node.formation, kinematic world) has its own figures (hil.uav); the platoon's
    # gap and d/v recovery figures do not apply to it.
    formation = scenario.world.kind == "kinematics" and scenario.app.mode != "none"
    status = None if formation else compute_status_metrics(scenario, run_dir)
    if formation:
        from hil.uav import compute_formation_metrics

        metrics["formation"] = compute_formation_metrics(scenario, run_dir)
    if status is not None:
        metrics["status"] = status
        followers = status["platoons"][str(status["leader"])]["followers"]  # the first platoon's view
        if followers and scenario.run.plots:
            plot_status(run_dir, status["leader"], followers, run_dir / "status.png", scenario.name)
    if collisions is not None:
        metrics["collisions"] = None if collisions == "unreadable" else collisions
        # A scalar for sweeps: the vehicle pairs that collided (SUMO reports a pair every step they overlap).
        metrics["collided_pairs"] = (None if collisions == "unreadable"
                                     else len({tuple(sorted(c["vehicles"])) for c in collisions}))
    (run_dir / "metrics.json").write_text(json.dumps(json_safe(metrics), indent=2, allow_nan=False))
    write_tables(analysis, run_dir)
    if not scenario.run.plots:
        return metrics
    if metrics["attempts"]:
        plot_prr_by_distance(metrics, run_dir / "prr_by_distance.png", scenario.name, analysis.prr_rows)
    if any(h.sum() for h in analysis.histograms.values()) or analysis.cbr.size:
        plot_cdfs(analysis.histograms, analysis.cbr[:, 2], run_dir / "cdf.png", scenario.name)
    if (run_dir / "trajectory.csv").exists():
        plot_trajectory(run_dir / "trajectory.csv", run_dir / "trajectory.png", scenario.name)
    from hil.plots_platoons import platoons_for_run

    platoons_for_run(scenario, run_dir)  # the paper's Fig. "sumoRes", one column (app.platoons = "all")
    if formation:
        from hil.uav import uav_for_run

        uav_for_run(scenario, run_dir)  # the paper's Fig. "UAV", the rows this run has
    return metrics
