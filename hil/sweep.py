"""`hil sweep`: every point of a parameter grid x seeds as its own run directory, on Dask distributed.

A point is one combination of the grid's values and one seed (run.seed): the scenario loaded with the
sweep's `--set` overrides, then the point's. Every point is loaded (validated) before anything runs, so
a key the scenario does not have or a value it refuses is an error naming them. The points run as
Dask tasks, each in a worker process through the same function as `hil run` (hil.launcher.run_scenario;
an IQ point launches its processes from the worker, which stop with it: hil.lifetime): on a LocalCluster
of one single-threaded worker process per core on loopback by default, or on an existing cluster
(`--scheduler tcp://HOST:8786`), whose workers must see the scenario file and the output directory at
the same paths (a shared file system) and have the project installed.

Resuming: a point is finished when its run directory holds a metrics.json of a complete run (exit code
0) and a scenario.json equal to the point's resolved scenario; a rerun skips it (a point whose scenario
changed runs again). sweep.csv (one row per point: swept keys, seed, status, error, run directory and
every scalar of metrics.json, flattened with dotted names) is rewritten, atomically, as each point
finishes, so an interrupted sweep keeps its rows; sweep.png (hil.sweep_plot) at the end.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

CONNECT_TIMEOUT_S = 10.0  # how long to try an existing scheduler before giving up
DEFAULT_METRIC = "prr"


class SweepError(Exception):
    """Bad sweep input (a grid key, a range, the seeds, the scheduler): the message names it."""


@dataclass(frozen=True)
class Axis:
    """One swept scenario key and its values (in the order given)."""

    key: str
    values: tuple


@dataclass
class Point:
    """One run of the sweep."""

    values: dict  # swept key -> value
    seed: int
    overrides: list[str]  # the sweep's --set, then this point's keys and seed
    run_dir: Path
    resolved: dict = field(repr=False)  # the scenario as the run writes it to scenario.json


def _toml_value(value) -> str:
    """A grid value as the TOML text of a `--set` override (hil.scenario.parse_override reads it back)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(value)  # a TOML basic string


def parse_grid(text: str) -> Axis:
    """'KEY=START:STOP:STEP' (inclusive, as `hil link --snr-db`; integers when all three are) or
    'KEY=v1,v2,...' (TOML values; bare words are strings)."""
    from hil.cli import parse_snr_list
    from hil.scenario import ScenarioError, parse_override

    key, sep, spec = text.partition("=")
    key = key.strip()
    if not sep or not key or not spec.strip():
        raise SweepError(f"--grid {text!r}: expected KEY=START:STOP:STEP or KEY=v1,v2,...")
    if ":" in spec:
        try:
            values = parse_snr_list(spec)
        except argparse.ArgumentTypeError as error:
            raise SweepError(f"--grid {key}: {error} (START <= STOP, STEP > 0)") from None
        if all(re.fullmatch(r"\s*[+-]?[0-9]+\s*", part) for part in spec.split(":")):
            values = [int(round(v)) for v in values]
    else:
        items = [item.strip() for item in spec.split(",")]
        if not all(items):
            raise SweepError(f"--grid {key}: an empty value in {spec!r}")
        try:
            values = [parse_override(f"{key}={item}")[1] for item in items]
        except ScenarioError as error:
            raise SweepError(f"--grid {key}: {error}") from None
    if len(set(map(_toml_value, values))) != len(values):
        raise SweepError(f"--grid {key}: a value is given twice in {spec!r}")
    return Axis(key, tuple(values))


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]", "_", text)


def plan(scenario_path: Path, axes: list[Axis], seeds: int, sets: list[str], out: Path) -> list[Point]:
    """Every point, loaded and validated (SweepError naming the key or value the scenario refuses)."""
    from hil.scenario import ScenarioError, load, parse_override

    if seeds < 1:
        raise SweepError(f"--seeds {seeds}: need at least one seed")
    if not axes:
        raise SweepError("--grid: give at least one KEY=VALUES to sweep")
    keys = [a.key for a in axes]
    for i, key in enumerate(keys):
        if key in keys[:i]:
            raise SweepError(f"--grid {key}: the key is swept twice")
        if key == "run.seed":
            raise SweepError("--grid run.seed: the seed is swept by --seeds (run.seed + 0 .. N-1)")
    try:
        set_keys = [parse_override(text)[0] for text in sets]
        base = load(scenario_path, sets)
    except ScenarioError as error:
        raise SweepError(str(error)) from None
    for key in keys:
        if key in set_keys:
            raise SweepError(f"--grid {key}: also given by --set; sweep it or set it, not both")
    points = []
    for combination in itertools.product(*(a.values for a in axes)):
        values = dict(zip(keys, combination))
        grid_sets = [f"{k}={_toml_value(v)}" for k, v in values.items()]
        for seed in range(base.run.seed, base.run.seed + seeds):
            overrides = [*sets, *grid_sets, f"run.seed={seed}"]
            try:
                scenario = load(scenario_path, overrides)
            except ScenarioError as error:
                raise SweepError(f"--grid {', '.join(grid_sets)}: {error}") from None
            # No commas: SUMO reads a comma in a file name as a list separator.
            name = "__".join(f"{k}={_safe(_toml_value(v).strip(chr(34)))}" for k, v in values.items())
            points.append(Point(values, seed, overrides, out / "runs" / f"{name}__seed={seed}",
                                json.loads(json.dumps(scenario.to_dict()))))
    if len({p.run_dir for p in points}) != len(points):
        raise SweepError("--grid: two points would share a run directory (values that differ only in "
                         "characters a directory name cannot hold)")
    return points


def finished_metrics(point: Point) -> dict | None:
    """The metrics of the point's run directory if it holds a complete run of the same resolved
    scenario, else None (never run, failed, interrupted, or run with other settings)."""
    try:
        metrics = json.loads((point.run_dir / "metrics.json").read_text())
        scenario = json.loads((point.run_dir / "scenario.json").read_text())
    except (OSError, ValueError):
        return None
    return metrics if metrics.get("complete") is True and scenario == point.resolved else None


def flatten(metrics: dict, prefix: str = "") -> dict:
    """The scalars of a metrics document with dotted names (lists, e.g. prr_by_distance, are left out)."""
    flat = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            flat.update(flatten(value, f"{prefix}{key}."))
        elif not isinstance(value, list):
            flat[f"{prefix}{key}"] = value
    return flat


def row_of(point: Point, out: Path, status: str, error: str = "", metrics: dict | None = None) -> dict:
    row = {**point.values, "seed": point.seed, "status": status, "error": error,
           "run_dir": os.path.relpath(point.run_dir, out)}
    for key, value in flatten(metrics or {}).items():
        row.setdefault(key, value)
    return row


def write_csv(rows: list[dict], path: Path) -> None:
    """sweep.csv, replaced atomically: an interrupted sweep leaves the last complete file."""
    columns = list(dict.fromkeys(c for row in rows for c in row))
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def _cluster(scheduler: str | None, workers: int | None):
    """(client, cluster or None): a Client of the existing scheduler, or of a new LocalCluster."""
    from distributed import Client, LocalCluster

    from hil.sweep_worker import TerminalInterruptToClient

    if scheduler:
        try:
            return Client(scheduler, timeout=CONNECT_TIMEOUT_S), None
        except (OSError, TimeoutError, ValueError) as error:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({error})") from None
    n = workers or len(os.sched_getaffinity(0))
    # One single-threaded worker process per core on loopback: the system level runs a point in one
    # thread; no memory limit, since an IQ point's processes are the worker's children and a nanny
    # that restarted a worker over a large highway would kill its point, not save memory.
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, memory_limit=0)
    client = Client(cluster)
    client.register_plugin(TerminalInterruptToClient())
    return client, cluster


def _error_text(error: BaseException) -> str:
    return f"{type(error).__name__}: {error}".strip()


def sweep(points: list[Point], scenario_path: Path, keys: list[str], out: Path, scheduler: str | None,
          workers: int | None, echo=print) -> tuple[list[dict], dict]:
    """Run the points not finished yet; (rows of every point, counts: skipped, ran, failed, interrupted
    (0, or 130 for Ctrl-C, 143 for SIGTERM), run_s (sum of the successful runs' own times), wall_s)."""
    from tqdm import tqdm

    started = time.monotonic()
    csv_path = out / "sweep.csv"
    rows: dict[int, dict] = {}
    todo = []
    for i, point in enumerate(points):
        metrics = finished_metrics(point)
        if metrics is None:
            todo.append(i)
        else:
            rows[i] = row_of(point, out, "ok", metrics=metrics)
    counts = {"skipped": len(rows), "ran": 0, "failed": 0, "interrupted": 0, "run_s": 0.0}

    def ordered() -> list[dict]:
        return [rows[i] for i in sorted(rows)]

    echo(f"{len(points)} points: {len(rows)} finished before, {len(todo)} to run")
    client, cluster = _cluster(scheduler, workers) if todo else (None, None)  # a bad --scheduler: nothing written
    out.mkdir(parents=True, exist_ok=True)
    write_csv(ordered(), csv_path)
    if not todo:
        counts["wall_s"] = time.monotonic() - started
        return ordered(), counts
    from hil.launcher import RunSignals, Terminated

    bar = tqdm(total=len(points), initial=len(rows), unit="point", file=sys.stderr, dynamic_ncols=True)
    futures = {}
    signals = RunSignals().__enter__()  # Ctrl-C is KeyboardInterrupt, SIGTERM Terminated, then neither
    try:
        from distributed import as_completed

        from hil.sweep_worker import run_point

        echo(f"Dask: {len(client.scheduler_info(n_workers=-1)['workers'])} workers at {client.scheduler.address}")
        for i in todo:
            p = points[i]
            future = client.submit(run_point, str(scenario_path), p.overrides, str(p.run_dir), pure=False,
                                   key=f"hil-sweep-{p.run_dir.name}-{os.urandom(4).hex()}")
            futures[future] = i
        for future in as_completed(futures):
            i = futures[future]
            point = points[i]
            try:
                result = future.result()
            except Exception as error:  # the point raised (or its worker died): report it, go on
                result = {"exit_code": None, "message": _error_text(error), "metrics": None, "run_s": 0.0}
            if result["exit_code"] == 0:
                counts["ran"] += 1
                counts["run_s"] += result["run_s"]
                rows[i] = row_of(point, out, "ok", metrics=result["metrics"])
            else:
                counts["failed"] += 1
                rows[i] = row_of(point, out, "failed", result["message"], result["metrics"])
                bar.write(f"failed: {point.run_dir.name}: {result['message']}", file=sys.stderr)
            write_csv(ordered(), csv_path)
            bar.update(1)
    except (KeyboardInterrupt, Terminated) as stop:
        counts["interrupted"] = 143 if isinstance(stop, Terminated) else 130
        bar.write(f"{'terminated' if counts['interrupted'] == 143 else 'interrupted'}: stopping the sweep; "
                  "sweep.csv keeps the points finished so far", file=sys.stderr)
    finally:
        signals.stopping()  # a second signal must not cut the cluster's stop short
        try:
            bar.close()
            if futures:
                client.cancel(list(futures))
            client.close()
            if cluster is not None:
                cluster.close()  # its worker processes end, and with them any point still running
        finally:
            signals.__exit__(None, None, None)
    counts["wall_s"] = time.monotonic() - started
    return ordered(), counts


def add_sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a scenario over a parameter grid x seeds on Dask (one or many hosts)",
                       description="Run every combination of the --grid values and every seed as its own run "
                                   "directory, on a local Dask cluster or an existing one; resumable; writes "
                                   "sweep.csv and sweep.png.")
    p.add_argument("scenario", type=Path)
    p.add_argument("--grid", action="append", default=[], metavar="KEY=START:STOP:STEP|v1,v2,...",
                   help="a scenario key and its values (repeatable; START:STOP:STEP is inclusive)")
    p.add_argument("--seeds", type=int, default=1, help="seeds per grid point: run.seed, run.seed + 1, ...")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (repeatable)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="an existing Dask scheduler (default: a local cluster, one worker per core)")
    p.add_argument("--workers", type=int, default=None, help="local cluster worker processes (default: every core)")
    p.add_argument("--out", type=Path, default=None, help="sweep directory (default sweeps/<scenario name>)")
    p.add_argument("--metric", default=DEFAULT_METRIC,
                   help=f"sweep.png's metric, a sweep.csv column (default {DEFAULT_METRIC})")
    p.set_defaults(func=run_sweep_command)


def run_sweep_command(args) -> int:
    from hil.sweep_plot import plot_sweep

    try:
        if args.workers is not None and args.workers < 1:
            raise SweepError(f"--workers {args.workers}: need at least one worker")
        if args.workers is not None and args.scheduler:
            raise SweepError("--workers: the local cluster's size; an existing cluster (--scheduler) has its own")
        axes = [parse_grid(text) for text in args.grid]
        scenario_path = args.scenario.resolve()
        from hil.scenario import ScenarioError, load

        try:
            name = load(scenario_path, args.set).name
        except ScenarioError as error:
            raise SweepError(str(error)) from None
        out = (args.out or Path("sweeps") / name).resolve()
        points = plan(scenario_path, axes, args.seeds, args.set, out)
    except SweepError as error:
        print(f"hil sweep: {error}", file=sys.stderr)
        return 2
    keys = [a.key for a in axes]
    try:
        rows, counts = sweep(points, scenario_path, keys, out, args.scheduler, args.workers)
    except SweepError as error:
        print(f"hil sweep: {error}", file=sys.stderr)
        return 2
    ran = counts["ran"]
    print(f"{ran} ran, {counts['failed']} failed, {counts['skipped']} finished before, "
          f"{len(points) - len(rows)} not run; {counts['wall_s']:.1f} s"
          + (f" ({counts['run_s'] / ran:.2f} s per run in its worker)" if ran else ""))
    for row in rows:
        if row["status"] == "failed":
            print(f"failed: {row['run_dir']}: {row['error']}")
    png = out / "sweep.png"
    if plot_sweep(rows, keys, args.metric, png, name) is not None:
        print(f"wrote {out / 'sweep.csv'}, {png} ({args.metric})")
    else:
        numeric = sorted({k for r in rows if r["status"] == "ok" for k, v in r.items()
                          if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in keys})
        print(f"wrote {out / 'sweep.csv'}; no sweep.png: no finished run has a numeric {args.metric!r}"
              + (f" (numeric columns: {', '.join(numeric)})" if numeric else ""), file=sys.stderr)
    if counts["interrupted"]:
        return counts["interrupted"]
    return 1 if counts["failed"] else 0
