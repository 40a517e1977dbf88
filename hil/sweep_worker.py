"""What a Dask worker does for `hil sweep` (hil.sweep): run one point, and, in a local cluster, leave a
terminal's Ctrl-C to the sweep."""
from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

from distributed import WorkerPlugin


def run_point(scenario_path: str, overrides: list[str], run_dir: str) -> dict:
    """One point, in a Dask worker: `hil run`'s run function; its outcome (exit code, message, metrics,
    run time). An IQ point whose processes the host has no memory for is refused, as `hil run` does."""
    from hil.launcher import memory_shortfall, run_scenario
    from hil.scenario import load

    scenario = load(scenario_path, overrides)
    shortfall = memory_shortfall(scenario)
    if shortfall:
        return {"exit_code": 2, "message": f"refused on this worker: {shortfall}", "metrics": None, "run_s": 0.0}
    path = Path(run_dir)
    # A metrics.json left from an earlier run must not pass this run's as finished if this one is cut off.
    (path / "metrics.json").unlink(missing_ok=True)
    started = time.monotonic()
    outcome = run_scenario(Path(scenario_path), overrides, scenario, path)
    return {"exit_code": outcome.exit_code, "message": outcome.message, "metrics": outcome.metrics,
            "run_s": time.monotonic() - started}


class TerminalInterruptToClient(WorkerPlugin):
    """A local worker shares the terminal's process group, so Ctrl-C reaches it too; it leaves the stop
    to `hil sweep`, which closes the cluster (the worker and the point running in it end with it). A
    handler, not SIG_IGN: the processes an IQ point starts get the default back at exec and stop on
    Ctrl-C as under `hil run`."""

    name = "hil-sweep-terminal-interrupt"

    def setup(self, worker) -> None:
        if threading.current_thread() is threading.main_thread():  # the worker's event loop
            signal.signal(signal.SIGINT, _leave_to_client)


def _leave_to_client(signum, frame) -> None:
    pass
