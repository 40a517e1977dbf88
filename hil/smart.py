"""`hil smart train SCENARIO`: SMART's policies for a scenario (paper Algorithm 1, phase 2), one file
per auxiliary cost of its [smart] grid, in smart.policy_dir (default <scenario stem>.smart/ beside it).

The single-source problem runs on true-status traces of the scenario's own followers: a run of the
scenario with parallel communications (app.mode = "predictive", at the system level) whose status logs
give each follower's (d, v, a) every ms, or the status logs of a finished run (`--traces RUN_DIR`).
Each policy file is written when its training ends, so an interrupted training keeps what it finished
and a second call trains only what is missing (`--force`: all again).
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["add_smart_parser", "status_traces"]


def status_traces(run_dir: Path) -> list[np.ndarray]:
    """Every follower's true status (d, v, a) per ms, (ms, 3), from a run's status logs."""
    from hil.results import read_columns

    names = ("k", "vehicle", "d_m", "v_mps", "a_mps2")
    traces = []
    for path in sorted(Path(run_dir).glob("status-*.csv")):
        rows = read_columns(path, names, floats=names[2:])
        own = (rows["vehicle"] == int(path.stem.split("-")[1])) & np.isfinite(rows["d_m"])
        if own.any():
            traces.append(np.stack([rows["d_m"][own], rows["v_mps"][own], rows["a_mps2"][own]], axis=1))
    if not traces:
        raise ValueError(f"{run_dir}: no follower status logs (status-<id>.csv) to train on")
    return traces


def add_smart_parser(sub) -> None:
    p = sub.add_parser("smart", help="SMART: train the policies of a scenario's auxiliary-cost grid",
                       description="SMART (paper Sec. 3): DDPG policies for the decoupled single-source problem.")
    actions = p.add_subparsers(dest="action", required=True)
    t = actions.add_parser("train", help="train one policy per auxiliary cost m of the scenario's [smart] grid")
    t.add_argument("scenario", type=Path)
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (repeatable)")
    t.add_argument("--m", type=float, action="append", default=None, help="train only this m of the grid (repeatable)")
    t.add_argument("--steps", type=int, default=None, help="training steps per m (default smart.training_steps)")
    t.add_argument("--traces", type=Path, default=None, help="a finished run whose status logs to train on")
    t.add_argument("--force", action="store_true", help="train again the policies that exist")
    t.set_defaults(func=train_command)


def train_command(args) -> int:
    from hil.scenario import ScenarioError, load

    try:
        # The traces' run uses the threshold test: a smart scenario's policies do not exist yet.
        scenario = load(args.scenario, [*args.set, "app.mode=predictive"])
        if not scenario.app_platoons():
            raise ScenarioError("app: the scenario has no platoon application (its followers give the traces)")
        smart = scenario.smart
        grid = smart.grid
        for m in args.m or ():
            if not any(abs(m - g) < 1e-9 for g in grid):
                raise ScenarioError(f"--m {m:g}: not a point of the grid smart.m_min:m_step:m_max = {list(grid)}")
        if args.steps is not None and args.steps < 100:
            raise ScenarioError(f"--steps {args.steps}: must be at least 100")
    except ScenarioError as error:
        print(f"hil smart train: {error}", file=sys.stderr)
        return 2
    from node.smart.policy import policy_file
    from node.smart.train import evaluate, train_policy

    where = Path(smart.policy_dir)
    wanted = [g for g in grid if args.m is None or any(abs(m - g) < 1e-9 for m in args.m)]
    todo = [m for m in wanted if args.force or not policy_file(where, m).exists()]
    if not todo:
        print(f"every policy of m = {', '.join(f'{m:g}' for m in wanted)} is in {where} (--force trains again)")
        return 0
    try:
        traces = _traces(args, scenario)
    except ValueError as error:
        print(f"hil smart train: {error}", file=sys.stderr)
        return 2
    print(f"{len(traces)} follower traces, {sum(len(t) for t in traces) / 1000:.0f} s of statuses; "
          f"training {len(todo)} policies into {where}")
    done = []
    try:
        for m in todo:
            started = time.monotonic()
            policy = train_policy(traces, m, smart, scenario.predictive, args.steps)
            path = policy.save(policy_file(where, m))  # whole or not at all (Policy.save renames)
            done.append(m)
            figures = evaluate(policy, traces, scenario.predictive, smart.episode_checks)
            print(f"m = {m:g}: {time.monotonic() - started:.0f} s, {figures['status_per_s']:.1f} status packets/s, "
                  f"error {figures['error_per_ms']:.4f} per ms (ideal link) -> {path}", flush=True)
    except KeyboardInterrupt:
        print(f"hil smart train: interrupted; the policies of m = {', '.join(f'{m:g}' for m in done) or 'none'} "
              f"are in {where}, the next call trains the rest", file=sys.stderr)
        return 130
    return 0


def _traces(args, scenario) -> list[np.ndarray]:
    if args.traces is not None:
        return status_traces(args.traces)
    from hil.scenario import load
    from hil.system import run_system

    with tempfile.TemporaryDirectory() as tmp:
        run = load(args.scenario, [*args.set, "app.mode=predictive", 'radio.phy="abstract"', "run.plots=false"])
        print(f"a {run.run.duration_ms / 1000:g} s run of {run.name} with parallel communications for the traces ...",
              flush=True)
        outcome = run_system(run, Path(tmp) / "run")
        if outcome.exit_code != 0:
            raise ValueError(f"the traces' run {outcome.message}")
        return status_traces(Path(tmp) / "run")
