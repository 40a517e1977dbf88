"""Helpers shared by the tests that drive the `hil` command as a user would, in real OS processes.

Tests that spawn processes (emulator, vehicles, bridge, SUMO, GNU Radio, link-level workers) carry the
`processes` marker; `pytest -m "not processes"` runs the fast, in-process part alone.
"""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HIL = [sys.executable, "-m", "hil.cli"]


def hil(*args, timeout: float = 600, **kwargs) -> subprocess.CompletedProcess:
    """Runs `hil ARGS...` to the end and returns its result, output captured as text."""
    return subprocess.run([*HIL, *map(str, args)], capture_output=True, text=True, timeout=timeout, **kwargs)


def hil_popen(*args, **kwargs) -> subprocess.Popen:
    """Starts `hil ARGS...` in the background, stdout and stderr piped as text."""
    return subprocess.Popen([*HIL, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **kwargs)


def hil_run(path, out, *extra, timeout: float = 600):
    """`hil run PATH --out OUT EXTRA...`: the result and the run's metrics.json (None if it wrote none)."""
    result = hil("run", path, "--out", out, *extra, timeout=timeout)
    metrics_path = Path(out) / "metrics.json"
    return result, json.loads(metrics_path.read_text()) if metrics_path.exists() else None


def live_processes(*pgrep_args: str) -> list[int]:
    """Pids that `pgrep PGREP_ARGS` finds (e.g. "-f", text in the command line; "-g", a process group),
    this test process excluded."""
    found = subprocess.run(["pgrep", *pgrep_args], capture_output=True, text=True).stdout.split()
    return [int(pid) for pid in found if int(pid) != os.getpid()]


def wait_until_gone(*pgrep_args: str, timeout_s: float = 15.0) -> list[int]:
    """Waits (bounded) for every process `pgrep PGREP_ARGS` finds to end; returns the pids left.

    Polling instead of one fixed sleep: on a loaded machine a process needs a variable time to exit,
    and the test must judge "it never exits", not "it was slow"."""
    deadline = time.monotonic() + timeout_s
    while (left := live_processes(*pgrep_args)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def vehicle_pid(run_dir: Path, vid: int) -> int:
    """The pid of vehicle `vid`'s process of the run writing to `run_dir`; fails the test if none."""
    for pid in live_processes("-f", "--", f"--id {vid} --emulator"):
        try:
            if str(run_dir) in Path(f"/proc/{pid}/cmdline").read_text(errors="ignore").replace("\0", " "):
                return pid
        except FileNotFoundError:
            continue
    raise AssertionError(f"vehicle {vid}'s process of {run_dir} not found")


def wait_for_file(path: Path, min_bytes: int = 1, timeout_s: float = 120.0) -> None:
    """Waits (bounded) until `path` exists with at least `min_bytes`; fails the test naming it if not."""
    deadline = time.monotonic() + timeout_s
    while not (path.exists() and path.stat().st_size >= min_bytes):
        assert time.monotonic() < deadline, f"{path} did not reach {min_bytes} bytes in {timeout_s} s"
        time.sleep(0.1)
