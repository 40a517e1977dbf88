"""`hil sweep`'s cost (issue 12): a small sweep of the system-level scenario (scenarios/highway_density.toml,
densities x seeds) on a Dask LocalCluster against the same runs done serially in this process (the
baseline: hil.launcher.run_scenario, the function every sweep point calls in its worker, after one
warm-up run that loads the numba caches).

Printed: the serial per-run time; the local cluster's start and stop with no work; per sweep (1 worker,
then one per core): the wall time (the cluster's start and stop included), per point, the overhead per
point (wall time x workers / points - the mean serial run: the cluster's start and stop shared by the
points, dispatch, result and sweep.csv, each worker's own imports and numba cache loads, and with 2+
workers the sharing of the machine's cores and memory bandwidth), split into the mean run time measured
inside the workers and what is outside the runs (without the cluster's start and stop).

    .venv/bin/python benchmarks/bench_sweep.py [--densities 25,50,100] [--seeds 4] [--duration-ms 2000]

--aoi: the paper's Fig. "aoi" sweep itself (issue 12's goal: within 30 minutes on this 2-core machine):
scenarios/multi_platoon.toml at --count platoons of 8, app.mode = "baseline", app.baseline_interval_ms
10:150:10 x --seeds, the whole 35 s speed profile, run.plots = false (a sweep's runs need metrics, not
figures), on a LocalCluster of one worker per core, into --out (kept: `hil aoi OUT` draws the figure).
Baseline in the same process: one point (40 ms) run serially first. Printed: the wall time, per run in
its worker, and the overhead per point (wall x workers / points - the serial run).

    .venv/bin/python benchmarks/bench_sweep.py --aoi [--count 2] [--seeds 5] [--out sweeps/aoi-baseline]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "highway_density.toml"
PLATOONS = ROOT / "scenarios" / "multi_platoon.toml"
AOI_INTERVALS = "app.baseline_interval_ms=10:150:10"


def aoi(count: int, seeds: int, out: Path) -> int:
    """The Fig. "aoi" sweep, timed (the module docstring's --aoi)."""
    from hil.launcher import run_scenario
    from hil.scenario import load
    from hil.sweep import parse_grid, plan, sweep

    cores = len(os.sched_getaffinity(0))
    sets = [f"fleet.count={count}", 'app.mode="baseline"', "run.plots=false"]
    axes = [parse_grid(AOI_INTERVALS)]
    points = plan(PLATOONS, axes, seeds, sets, out)
    print(f"{len(points)} points: {AOI_INTERVALS} x {seeds} seeds, {count} platoons of 8, "
          f"{load(PLATOONS, sets).run.duration_ms} ms each; {cores} cores")
    with tempfile.TemporaryDirectory() as tmp:
        one = plan(PLATOONS, [parse_grid("app.baseline_interval_ms=40")], 1, sets, Path(tmp))[0]
        t0 = time.monotonic()
        outcome = run_scenario(PLATOONS, one.overrides, load(PLATOONS, one.overrides), one.run_dir)
        t_run = time.monotonic() - t0
        assert outcome.exit_code == 0, outcome.message
    print(f"one run serially, in this process (baseline): {t_run:.1f} s")
    rows, counts = sweep(points, PLATOONS, [a.key for a in axes], out, None, cores, echo=lambda *_: None)
    ran = counts["ran"]
    if counts["failed"] or counts["interrupted"]:
        print(f"{counts['failed']} failed, interrupted {counts['interrupted']}: see {out / 'sweep.csv'}")
        return 1
    wall = counts["wall_s"]
    in_worker = counts["run_s"] / ran if ran else float("nan")
    print(f"sweep of {ran} runs ({counts['skipped']} finished before): {wall / 60:.1f} min (goal 30 min), "
          f"{wall / max(ran, 1):.1f} s per point; a run in its worker {in_worker:.1f} s "
          f"({in_worker / t_run:.2f} x the serial run: the cores shared); overhead per point "
          f"{wall * cores / max(ran, 1) - in_worker:+.1f} s beyond the run in its worker "
          f"(cluster start and stop, dispatch, sweep.csv)")
    print(f"figure: .venv/bin/python -m hil.cli aoi {out}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--densities", default="25,50,100", help="highway.density_veh_per_km values (veh/km)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per point (default 4; --aoi: 5)")
    parser.add_argument("--duration-ms", type=int, default=2000)
    parser.add_argument("--aoi", action="store_true", help="the Fig. \"aoi\" sweep (see the docstring)")
    parser.add_argument("--count", type=int, default=2, help="--aoi: platoons of 8 (the README's figure: 2)")
    parser.add_argument("--out", type=Path, default=ROOT / "sweeps" / "aoi-baseline", help="--aoi: the sweep directory")
    args = parser.parse_args()
    if args.aoi:
        return aoi(args.count, args.seeds or 5, args.out.resolve())
    args.seeds = args.seeds or 4

    from hil.launcher import run_scenario
    from hil.scenario import load
    from hil.sweep import _cluster, parse_grid, plan, sweep

    sets = [f"run.duration_ms={args.duration_ms}"]
    axes = [parse_grid(f"highway.density_veh_per_km={args.densities}")]
    cores = len(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        points = plan(SCENARIO, axes, args.seeds, sets, tmp / "serial")
        n = len(points)
        print(f"{n} points: densities {args.densities} veh/km x {args.seeds} seeds, {args.duration_ms} ms each; "
              f"{cores} cores")
        warm = points[0]
        run_scenario(SCENARIO, warm.overrides, load(SCENARIO, warm.overrides), tmp / "warm-up")
        serial = []
        for p in points:
            t0 = time.monotonic()
            outcome = run_scenario(SCENARIO, p.overrides, load(SCENARIO, p.overrides), p.run_dir)
            serial.append(time.monotonic() - t0)
            assert outcome.exit_code == 0, outcome.message
        t_run = statistics.mean(serial)
        print(f"serial, in this process (baseline): {sum(serial):6.1f} s, {t_run:.2f} s per run "
              f"(min {min(serial):.2f}, max {max(serial):.2f})")

        t0 = time.monotonic()
        client, cluster = _cluster(None, cores)
        started = time.monotonic() - t0
        t0 = time.monotonic()
        client.close()
        cluster.close()
        stopped = time.monotonic() - t0
        print(f"LocalCluster of {cores} workers, no work: start {started:.1f} s, stop {stopped:.1f} s")

        for workers in sorted({1, cores}):
            out = tmp / f"sweep-{workers}"
            timed = plan(SCENARIO, axes, args.seeds, sets, out)
            rows, counts = sweep(timed, SCENARIO, [a.key for a in axes], out, None, workers,
                                 echo=lambda *_: None)
            assert counts["ran"] == n and not counts["failed"], rows
            wall = counts["wall_s"]
            per_point = wall / n
            overhead = wall * workers / n - t_run
            in_worker = counts["run_s"] / n
            dispatch = (wall - started - stopped) * workers / n - in_worker
            print(f"sweep, {workers} worker{'s' if workers > 1 else ' '}: {wall:6.1f} s with the cluster's start and "
                  f"stop, {per_point:.2f} s per point ({sum(serial) / wall:.2f} x serial); overhead per point "
                  f"{overhead:+.2f} s ({overhead / t_run:+.0%} of a run); a run in its worker {in_worker:.2f} s "
                  f"({in_worker - t_run:+.2f} s: the worker's imports and numba cache loads on its first run, the "
                  f"cores shared), outside it {dispatch:+.2f} s per point (dispatch, result, sweep.csv)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
