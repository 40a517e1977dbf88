"""The paper's Fig. "sumoRes" (§4) as platoons.png: one column per run of the multi-platoon scenario,
three rows: (1) every follower's gap to the vehicle in front against time, the desired gap and the
leader's speed; (2) the packet timing of one follower: the ms its source produced each kind of message
(the status log's `sent`), the subframes it went on air (its vehicle log's `tx` rows) and those its
leader did (the confirmations and accelerations: the leader's log does not tell them apart);
(3) that follower's true gap d against the leader's estimate d_hat of it (source vs destination).
The paper's columns: status-unaware at its best interval, parallel communications without corrections,
with corrections (`hil platoons RUN_A RUN_B RUN_C`)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

PRODUCED_KINDS = (("status", "|", "C0"), ("correction", "^", "C3"), ("calibration", "x", "C2"))
ROW_TITLES = ("gaps to the vehicle in front", "packet timing", "source vs destination")


class PlatoonsFigureError(ValueError):
    """A run directory the figure cannot be drawn from; the message names the directory and what is missing."""


@dataclass
class PlatoonsRun:
    """What one column draws, read from a run directory."""

    run_dir: Path
    label: str
    desired_gap_m: float
    follower: int
    leader: int  # the chosen follower's leader
    gaps: dict[int, tuple[np.ndarray, np.ndarray]]  # follower -> (t s, d m), every follower of every platoon
    leader_speed: tuple[np.ndarray, np.ndarray] | None  # the first platoon's leader, (t s, v m/s)
    produced: dict[str, np.ndarray] = field(default_factory=dict)  # kind -> t s the chosen follower produced it
    follower_on_air: np.ndarray = field(default_factory=lambda: np.zeros(0))
    leader_on_air: np.ndarray = field(default_factory=lambda: np.zeros(0))
    truth: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))  # the follower's d (t s, m)
    estimate: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))  # the leader's d_hat of it


@dataclass(frozen=True)
class RunSettings:
    """The few settings of a run the figure needs, from its scenario (scenario.json)."""

    mode: str
    baseline_interval_ms: int
    corrections: bool
    repair_lost_status: bool  # predictive.repair_lost_status: corrections that repair a lost status, even without corrections
    desired_gap_m: float
    app_platoons: tuple[tuple[int, ...], ...]  # leader first, as Scenario.app_platoons
    all_platoons: bool  # app.platoons = "all"

    @classmethod
    def of(cls, scenario) -> "RunSettings":
        """The settings of a hil.scenario.Scenario."""
        app, predictive = scenario.app, scenario.predictive
        return cls(app.mode, app.baseline_interval_ms, predictive.corrections, predictive.repair_lost_status,
                   scenario.control.desired_gap_m, scenario.app_platoons(), app.platoons == "all")


def default_label(settings: RunSettings) -> str:
    """The paper's column names, from the run's scenario. Without corrections (predictive.corrections =
    false) a source still sends one to repair a status its leader's echo shows lost, unless
    predictive.repair_lost_status = false too (the paper's middle column): the label says which."""
    if settings.mode == "baseline":
        return f"status-unaware, every {settings.baseline_interval_ms} ms"
    if settings.mode == "smart":
        return "SMART (parallel communications, learned send decisions)"
    if not settings.corrections:
        return ("parallel communications, no periodic corrections (lost-status repairs on)" if settings.repair_lost_status
                else "parallel communications, no corrections")
    return "parallel communications"


def run_settings(run_dir: Path) -> RunSettings:
    """A run directory's RunSettings, from its scenario.json (the resolved scenario, which loads again)."""
    from hil.scenario import ScenarioError, load

    path = run_dir / "scenario.json"
    try:
        return RunSettings.of(load(json.loads(path.read_text())))
    except ScenarioError as error:  # a ValueError: first
        raise PlatoonsFigureError(f"{run_dir}: scenario.json is not a scenario ({error})") from error
    except (OSError, ValueError) as error:
        raise PlatoonsFigureError(f"{run_dir}: no readable scenario.json ({error})") from error


def _columns(path: Path, names: tuple[str, ...], floats: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """hil.results.read_columns (a leader's status log holds a row per follower per ms: csv.DictReader
    took seconds a run); PlatoonsFigureError names a file it cannot read."""
    from hil.results import read_columns

    try:
        return read_columns(path, names, floats)
    except (OSError, ValueError) as error:
        raise PlatoonsFigureError(str(error)) from error


def _sent_kinds(path: Path) -> dict[str, np.ndarray]:
    """kind -> the ms (as s) a follower's status log says its source produced a message of that kind."""
    from hil.results import sent_kinds

    found = sent_kinds(path)
    return {kind: found.get(kind, np.zeros(0, np.int64)) / 1000 for kind, _, _ in PRODUCED_KINDS}


def _tx_seconds(path: Path) -> np.ndarray:
    """The subframes (as s) of a vehicle log's `tx` rows; only those lines are parsed (the log's rx
    rows of every vehicle heard are most of it)."""
    if not path.exists():
        return np.zeros(0)
    with path.open(newline="") as handle:
        return np.array([int(line.split(",", 1)[0]) / 1000 for line in handle if ",tx," in line], float)


def load_run(run_dir: Path, follower: int | None = None, label: str | None = None,
             settings: RunSettings | None = None) -> PlatoonsRun:
    """One column's data. follower: the one whose packets and predictions rows 2 and 3 show (default
    the first follower of the first platoon with a status log). PlatoonsFigureError names what is
    missing: the directory, its scenario, its status logs, the follower."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise PlatoonsFigureError(f"{run_dir}: not a run directory")
    settings = run_settings(run_dir) if settings is None else settings
    platoons = [p for p in settings.app_platoons if (run_dir / f"status-{p[0]}.csv").exists()]
    if not platoons:
        raise PlatoonsFigureError(f"{run_dir}: no status-<leader>.csv of any application platoon "
                                  f"(a run with app.mode = \"none\", or one that did not start?)")
    gaps, leader_of = {}, {}
    for platoon in platoons:
        for f in platoon[1:]:
            path = run_dir / f"status-{f}.csv"
            if path.exists():
                table = _columns(path, ("k", "d_m"), floats=("d_m",))
                gaps[f] = (table["k"] / 1000, table["d_m"])
                leader_of[f] = platoon[0]
    if not gaps:
        raise PlatoonsFigureError(f"{run_dir}: no follower's status-<id>.csv")
    if follower is None:
        follower = next(iter(gaps))
    elif follower not in gaps:
        raise PlatoonsFigureError(f"{run_dir}: follower {follower} is not a follower with a status log in this run "
                                  f"(its followers: {', '.join(map(str, sorted(gaps)))})")
    leader = leader_of[follower]
    run = PlatoonsRun(run_dir, label or default_label(settings), settings.desired_gap_m, follower, leader,
                      gaps, _leader_speed(run_dir, platoons[0][0]))
    run.produced = _sent_kinds(run_dir / f"status-{follower}.csv")
    run.follower_on_air = _tx_seconds(run_dir / f"vehicle-{follower}.csv")
    run.leader_on_air = _tx_seconds(run_dir / f"vehicle-{leader}.csv")
    run.truth = gaps[follower]
    seen = _columns(run_dir / f"status-{leader}.csv", ("k", "vehicle", "d_hat_m"), floats=("d_hat_m",))
    mine = (seen["vehicle"] == follower) & ~np.isnan(seen["d_hat_m"])  # empty before the leader heard it
    run.estimate = (seen["k"][mine] / 1000, seen["d_hat_m"][mine])
    return run


def _leader_speed(run_dir: Path, leader: int):
    """The leader's speed every 10 ms from trajectory.csv (None without it)."""
    path = run_dir / "trajectory.csv"
    if not path.exists():
        return None
    table = _columns(path, ("k", "vehicle", "speed_mps"), floats=("speed_mps",))
    mine = table["vehicle"] == leader
    if not mine.any():
        return None
    return table["k"][mine] / 1000, table["speed_mps"][mine]


def draw_column(axes, run: PlatoonsRun, first: bool) -> None:
    """Rows 1-3 of one run into three axes (top to bottom); `first`: the left column, which labels y."""
    gap_ax, timing_ax, pred_ax = axes
    for f, (t, d) in run.gaps.items():
        gap_ax.plot(t, d, lw=0.7, gid=f"gap-{f}")
    gap_ax.axhline(run.desired_gap_m, color="k", ls="--", lw=1.0, label=f"desired gap {run.desired_gap_m:g} m")
    gap_ax.set_title(f"{run.label}\n{ROW_TITLES[0]}: {len(run.gaps)} followers", fontsize=9)
    gap_ax.legend(fontsize=7, loc="best")
    if run.leader_speed is not None:
        twin = gap_ax.twinx()
        twin.plot(*run.leader_speed, color="grey", lw=1.2, ls=":", gid="leader-speed")
        twin.set_ylabel("leader speed (m/s, dotted)", fontsize=8)
        twin.tick_params(labelsize=7)
    lanes = [(kind, run.produced[kind], marker, colour) for kind, marker, colour in PRODUCED_KINDS]
    lanes += [(f"F{run.follower} on air", run.follower_on_air, "|", "k"),
              (f"L{run.leader} on air", run.leader_on_air, "|", "grey")]
    for y, (name, times, marker, colour) in enumerate(lanes):
        timing_ax.plot(times, np.full(times.size, y), marker, color=colour, ls="none", ms=6, gid=f"timing-{y}")
    timing_ax.set_yticks(range(len(lanes)), [f"{name} ({times.size})" for name, times, _, _ in lanes], fontsize=7)
    timing_ax.set_ylim(-0.6, len(lanes) - 0.4)
    timing_ax.set_title(f"{ROW_TITLES[1]}: follower {run.follower} produced / on air;\n"
                        f"its leader {run.leader} on air (confirmations, accelerations)", fontsize=9)
    pred_ax.plot(*run.truth, lw=0.9, color="C0", label=f"source: true gap d of follower {run.follower}", gid="truth")
    pred_ax.plot(*run.estimate, lw=0.9, color="C1", ls="--", label=f"destination: leader {run.leader}'s d_hat",
                 gid="estimate")
    pred_ax.set_title(f"{ROW_TITLES[2]}: follower {run.follower}", fontsize=9)
    pred_ax.legend(fontsize=7, loc="upper left")
    pred_ax.set_xlabel("time (s)")
    if first:
        gap_ax.set_ylabel("gap (m)")
        pred_ax.set_ylabel("gap (m)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)


def platoons_figure(runs: list[PlatoonsRun]):
    """The figure (3 rows x one column per run), not yet saved; gap and prediction rows share y."""
    fig, axes = plt.subplots(3, len(runs), figsize=(5.2 * len(runs) + 1.5, 10), squeeze=False, sharex="col")
    for column, run in enumerate(runs):
        draw_column(axes[:, column], run, first=column == 0)
    for row in (0, 2):  # the columns' gaps on one scale, so the schemes compare at a glance
        low = min(ax.get_ylim()[0] for ax in axes[row])
        high = max(ax.get_ylim()[1] for ax in axes[row])
        for ax in axes[row]:
            ax.set_ylim(low, high)
    fig.tight_layout()
    return fig


def write_platoons_png(runs: list[PlatoonsRun], path: Path) -> Path:
    """platoons.png of the runs (one column each, in the order given)."""
    fig = platoons_figure(runs)
    try:
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)
    return path


def platoons_for_run(scenario, run_dir: Path) -> Path | None:
    """A multi-platoon run's own single-column platoons.png (write_results); None for a scenario
    without app.platoons = "all" or a run without status logs."""
    settings = RunSettings.of(scenario)
    if settings.mode == "none" or not settings.all_platoons:
        return None
    try:
        run = load_run(run_dir, settings=settings)
    except PlatoonsFigureError as error:  # e.g. nothing logged (the run did not get going)
        import sys

        print(f"platoons.png not written: {error}", file=sys.stderr)  # the other results still get written
        return None
    return write_platoons_png([run], run_dir / "platoons.png")


def add_platoons_parser(sub) -> None:
    """`hil platoons RUN... --out platoons.png [--follower ID] [--labels ...]`."""
    p = sub.add_parser("platoons", help="the paper's Fig. \"sumoRes\" from finished multi-platoon runs",
                       description="platoons.png: one column per run directory (in the order given), rows: gaps "
                                   "of every follower with the leader's speed, one follower's packet timing, its "
                                   "true gap vs the leader's estimate. The paper's columns: status-unaware at its "
                                   "best interval, parallel communications without corrections, with corrections.")
    p.add_argument("runs", type=Path, nargs="+", help="run directories of the multi-platoon scenario")
    p.add_argument("--out", type=Path, default=Path("platoons.png"), help="the PNG to write (default platoons.png)")
    p.add_argument("--follower", type=int, help="the follower of rows 2 and 3 (default the first platoon's first)")
    p.add_argument("--labels", nargs="+", help="column titles, one per run (default from each run's scenario)")
    p.set_defaults(func=run_platoons)


def run_platoons(args) -> int:
    import sys

    if args.labels is not None and len(args.labels) != len(args.runs):
        print(f"hil platoons: --labels: {len(args.labels)} labels for {len(args.runs)} runs", file=sys.stderr)
        return 2
    labels = args.labels or [None] * len(args.runs)
    try:
        runs = [load_run(run, args.follower, label) for run, label in zip(args.runs, labels)]
    except PlatoonsFigureError as error:
        print(f"hil platoons: {error}", file=sys.stderr)
        return 2
    try:
        print(write_platoons_png(runs, args.out))
    except OSError as error:
        print(f"hil platoons: --out {args.out}: cannot write it ({error.strerror or error})", file=sys.stderr)
        return 2
    return 0
