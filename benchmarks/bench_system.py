"""The system level's speed (issue 11): scenarios/highway_density.toml (2 km TR 36.885 freeway, 190 B
at 10 Hz, sensing-based SPS) at several densities, one core.

Per size: the subframe loop alone (SystemLevel.run in this process, the fastest of --repeats runs and
the slowest beside it: real-time factor, µs per subframe,
µs per decoded reception, i.e. per transmission x receiver in range) and the whole `hil run` command
(a child process: wall time with start-up, SUMO-free, metrics and plots; its peak RSS). Baseline in
the same process: the smallest size with batched=False (every vehicle through its stack every ms, as
the vehicle processes run), whose files the batched loop reproduces bit for bit.
Goals: 100 veh/km (200 vehicles) RTF <= 0.2; 300 veh/km (600 vehicles) RTF <= 1.

    .venv/bin/python benchmarks/bench_system.py [--densities 25,100,300] [--duration-ms 2000]
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "highway_density.toml"


def loop(density: float, duration_ms: int, batched: bool = True) -> dict:
    from hil.scenario import load
    from hil.system import SystemLevel

    scenario = load(SCENARIO, [f"highway.density_veh_per_km={density}", f"run.duration_ms={duration_ms}"])
    with tempfile.TemporaryDirectory() as tmp:
        system = SystemLevel(scenario, Path(tmp), batched)
        system.run()
        receptions = sum(1 for p in Path(tmp).glob("vehicle-*.csv") for line in p.open() if ",rx," in line)
    return {"vehicles": len(scenario.vehicles), "rtf": system.loop_s / (duration_ms * 1e-3),
            "us_per_subframe": system.loop_s / duration_ms * 1e6,
            "us_per_reception": system.loop_s / max(receptions, 1) * 1e6, "receptions": receptions}


def command(density: float, duration_ms: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.monotonic()
        result = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(SCENARIO), "--out", f"{tmp}/run",
                                 "--set", f"highway.density_veh_per_km={density}",
                                 "--set", f"run.duration_ms={duration_ms}"], capture_output=True, text=True)
        wall = time.monotonic() - start
        if result.returncode != 0:
            raise SystemExit(f"hil run failed: {result.stdout}{result.stderr}")
        system = json.loads((Path(tmp) / "run" / "system.json").read_text())
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # the largest child so far
    return {"wall_s": wall, "command_rtf": wall / (duration_ms * 1e-3), "loop_rtf": system["real_time_factor"],
            "peak_rss_mb": peak_mb}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--densities", default="25,100,300", help="vehicles/km, comma-separated")
    parser.add_argument("--duration-ms", type=int, default=2000)
    parser.add_argument("--no-command", action="store_true", help="skip the whole-command runs")
    parser.add_argument("--repeats", type=int, default=3,
                        help="loop runs per size; the fastest is reported, with the slowest (a shared VM varies)")
    args = parser.parse_args()
    densities = [float(d) for d in args.densities.split(",")]
    base = min((loop(densities[0], args.duration_ms, batched=False) for _ in range(args.repeats)),
               key=lambda r: r["rtf"])
    print(f"baseline, batched=False, {base['vehicles']} vehicles: RTF {base['rtf']:.3f}, "
          f"{base['us_per_reception']:.2f} us per reception")
    print(f"{'veh/km':>7} {'vehicles':>8} {'loop RTF':>9} {'(slowest)':>9} {'us/subframe':>12} {'receptions/s':>13} "
          f"{'us/reception':>13} {'x baseline':>10} {'command RTF':>12} {'peak RSS MB':>12}")
    for density in densities:
        runs = sorted((loop(density, args.duration_ms) for _ in range(args.repeats)), key=lambda r: r["rtf"])
        r = runs[0]
        c = {} if args.no_command else command(density, args.duration_ms)
        speedup = base["us_per_reception"] / r["us_per_reception"]
        print(f"{density:7g} {r['vehicles']:8d} {r['rtf']:9.3f} {runs[-1]['rtf']:9.3f} {r['us_per_subframe']:12.0f} "
              f"{r['receptions'] / (args.duration_ms * 1e-3):13.0f} {r['us_per_reception']:13.2f} {speedup:10.1f} "
              f"{c.get('command_rtf', float('nan')):12.3f} {c.get('peak_rss_mb', float('nan')):12.0f}", flush=True)


if __name__ == "__main__":
    main()
