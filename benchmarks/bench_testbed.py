"""Real-time factor (wall time / simulated time) of the lockstep testbed, `hil run` end to end.

3, 8 and 32 vehicles, with idle air (traffic off) and with every vehicle sending a 300-byte packet
every 10 ms on its own resource. Distinct resources for 32 vehicles need more than the paper's 2
subchannels x 10 subframes, so this uses a 5 x 20-RB pool (18-PRB PSSCH, MCS 10) for every size.
Goal: RTF <= 1.0 for 3 vehicles with the 10 ms traffic.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def scenario_text(n: int, traffic: bool, duration_ms: int) -> str:
    lines = [f'name = "rtf{n}"', "[run]", f"duration_ms = {duration_ms}", "peer_timeout_s = 60.0",
             "[radio]", "n_subchannels = 5", "subchannel_size_rb = 20",
             "[channel]", 'fading = "none"', "[traffic]", "period_ms = 10", "payload_bytes = 300", "mcs = 10",
             f"enabled = {'true' if traffic else 'false'}"]
    for i in range(n):
        lines += ["[[vehicles]]", f"id = {i + 1}", f"position_m = [{20.0 * i}, 0.0, 1.5]",
                  "[vehicles.traffic]", "period_ms = 10", "payload_bytes = 300", "mcs = 10",
                  f"offset_ms = {i % 10}", f"subchannel = {(i // 10) % 5}", f"enabled = {'true' if traffic else 'false'}"]
    return "\n".join(lines) + "\n"


def run(n: int, traffic: bool, duration_ms: int) -> tuple[float, dict]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.toml"
        path.write_text(scenario_text(n, traffic, duration_ms))
        start = time.monotonic()
        result = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(path), "--out", f"{tmp}/run"],
                                capture_output=True, text=True)
        wall = time.monotonic() - start
        if result.returncode != 0:
            raise SystemExit(f"run failed: {result.stdout}{result.stderr}")
        metrics = json.loads((Path(tmp) / "run" / "metrics.json").read_text())
        emulator = json.loads((Path(tmp) / "run" / "emulator.json").read_text())
    return wall, {"metrics": metrics, "emulator": emulator}


def main() -> None:
    sizes = [int(a) for a in sys.argv[1:]] or [3, 8, 32]
    print(f"{'vehicles':>8} {'traffic':>8} {'sim ms':>7} {'wall s':>7} {'RTF':>6} {'RTF run':>8} {'PRR':>6}")
    for n in sizes:
        duration = 1000 if n <= 8 else 300
        for traffic in (False, True):
            wall, info = run(n, traffic, duration)
            prr = info["metrics"]["prr"]  # null (None) with nothing on air
            loop_rtf = info["emulator"]["real_time_factor"]
            print(f"{n:8d} {'10 ms' if traffic else 'idle':>8} {duration:7d} {wall:7.2f} {wall / (duration / 1000):6.2f} "
                  f"{loop_rtf:8.2f} {'-' if prr is None else f'{prr:.3f}':>6}", flush=True)
    print("RTF: whole command, process start-up included; RTF run: from the first subframe on")


if __name__ == "__main__":
    main()
