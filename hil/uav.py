"""The UAV formation's results (paper §5, Fig. "UAV"): its metrics (metrics.json "formation") and uav.png.

- `read_formation_status`: a formation status log (node.formation: node.stack's format, three rows per
  UAV per ms in axis order x, y, z) by the compiled reader (hil.results.read_status), split by axis;
  the triples are checked (a log that is not one raises FormationResultsError naming the file).
- `compute_formation_metrics`: per follower and axis the OTA status packets per second (and
  calibrations, corrections), the leader's position recovery error |p - p_hat|, and the formation error
  |p_n - p_L - o_n| (trajectory.csv, every 10 ms) from `SETTLED_FROM_MS` on, over the followers the
  leader commanded (those it never did are listed in `never_commanded`); the paper's figure, the
  prediction error per axis over 6000-6030 ms (mean |true - leader's estimate| of position over the
  followers and those ms), beside the paper's 0.005 / 0.003 / 0.002 m (x / y / z).
- uav.png (`hil uav PREDICTIVE_RUN [BASELINE_RUN]`, and each formation run's own): 4 x 3 panels, rows
  status-unaware / x / y / z, columns: coordinates, packet timing, predictions at both ends; window
  5-20 s (the paper's: "from 5 s to 20 s when the model has converged"). Row 1 needs a baseline run
  (its coordinates panel shows the formation error of every follower, the paper's point being that
  "the distance between each two UAV can not keep constant in the status-unaware scheme"; its right
  panel the leader's velocity, as the paper's first-row-right); rows 2-4 need a predictive run. A run
  alone draws what it has; the other panels say which run is missing.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from node.formation import AXES

PAPER_PREDICTION_ERROR_M = {"x": 0.005, "y": 0.003, "z": 0.002}  # §5, "Simulation Results", 6000-6030 ms
ERROR_WINDOW_MS = (6000, 6030)  # inclusive
WINDOW_S = (5.0, 20.0)  # the figure's window (§5)
SETTLED_FROM_MS = 5000  # the formation error counts from here (the figure's window; the start-up transient before)
PRODUCED_KINDS = (("status", "|", "C0"), ("correction", "^", "C3"), ("calibration", "x", "C2"))


class FormationResultsError(ValueError):
    """A run directory or log the formation's results cannot be read from; names it and what is wrong."""


def read_formation_status(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """axis -> hil.results.read_status columns (k, vehicle, d_m = p, v_mps, d_hat_m = p_hat, v_hat_mps)
    of a formation status log, one row per vehicle per ms on each axis."""
    from hil.results import read_status

    try:
        table = read_status(path)
    except (OSError, ValueError) as error:
        raise FormationResultsError(str(error)) from error
    rows = {axis: [] for axis in AXES}
    for vehicle in np.unique(table["vehicle"]).tolist():
        mine = np.flatnonzero(table["vehicle"] == vehicle)
        if mine.size % 3:
            mine = mine[:mine.size - mine.size % 3]  # a last triple cut off mid-write (a killed process)
        k = table["k"][mine]
        if not (np.array_equal(k[0::3], k[1::3]) and np.array_equal(k[0::3], k[2::3])):
            raise FormationResultsError(f"{path}: vehicle {vehicle}'s rows are not x, y, z triples of one ms "
                                        "(not a formation status log, node.formation)")
        for i, axis in enumerate(AXES):
            rows[axis].append(mine[i::3])
    out = {}
    for axis in AXES:
        at = np.sort(np.concatenate(rows[axis])) if rows[axis] else np.zeros(0, np.int64)
        out[axis] = {name: values[at] for name, values in table.items()}
    return out


def sent_by_axis(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """axis -> kind -> the ms a follower's formation status log says that axis's source produced a
    message of that kind (its `sent` column, hil.results.sent_lines; a follower's log holds only its own
    rows, x, y, z in turn)."""
    from hil.results import sent_lines

    found = {axis: {kind: [] for kind, _, _ in PRODUCED_KINDS} for axis in AXES}
    for row, k, kind in sent_lines(path):
        found[AXES[row % 3]].setdefault(kind, []).append(k)
    return {axis: {kind: np.array(ms, np.int64) for kind, ms in kinds.items()} for axis, kinds in found.items()}


def _trajectory(run_dir: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """vehicle -> (k, positions (n, 3)) of trajectory.csv ({} without it)."""
    from hil.results import read_columns

    path = run_dir / "trajectory.csv"
    if not path.exists():
        return {}
    try:
        t = read_columns(path, ("k", "vehicle", "x_m", "y_m", "z_m"), floats=("x_m", "y_m", "z_m"))
    except (OSError, ValueError) as error:
        raise FormationResultsError(str(error)) from error
    out = {}
    for vehicle in np.unique(t["vehicle"]).tolist():
        mine = t["vehicle"] == vehicle
        out[int(vehicle)] = (t["k"][mine], np.column_stack([t["x_m"][mine], t["y_m"][mine], t["z_m"][mine]]))
    return out


def formation_errors(trajectory: dict, formation: tuple[int, ...], offsets) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """follower -> (k, p_n - p_L - o_n (n, 3)) at the trajectory's ms both are logged."""
    leader = formation[0]
    if leader not in trajectory:
        return {}
    lk, lp = trajectory[leader]
    out = {}
    for f, offset in zip(formation[1:], offsets):
        if f not in trajectory:
            continue
        k, p = trajectory[f]
        both = np.isin(k, lk)
        at = np.searchsorted(lk, k[both])
        out[f] = (k[both], p[both] - lp[at] - np.asarray(offset))
    return out


def compute_formation_metrics(scenario, run_dir: Path, window_ms: tuple[int, int] = ERROR_WINDOW_MS) -> dict | None:
    """The formation's figures (module docstring); None without the leader's status log. window_ms: the
    ms (inclusive) of the prediction error, the paper's 6000-6030 by default."""
    from hil.results import recovery

    run_dir = Path(run_dir)
    formation = scenario.app_platoons()[0]
    leader = formation[0]
    config = scenario.node_config(leader).app
    leader_path = run_dir / f"status-{leader}.csv"
    if not leader_path.exists():
        return None
    seen = read_formation_status(leader_path)
    lo, hi = window_ms
    window = {axis: [] for axis in AXES}
    followers = {}
    for f in formation[1:]:
        path = run_dir / f"status-{f}.csv"
        if not path.exists():
            continue
        mine = read_formation_status(path)
        app_path = run_dir / f"app-{f}.json"
        app = json.loads(app_path.read_text()) if app_path.exists() else {}
        seconds = mine["x"]["k"].size / 1000
        per_axis = {}
        for axis in AXES:
            own = mine[axis]
            matched, p_hat, _ = recovery(seen[axis], own, f)
            error = np.abs(p_hat - own["d_m"][matched])
            k = own["k"][matched]
            window[axis].append(error[(k >= lo) & (k <= hi)])
            sent = app.get("sent_by_axis", {}).get(axis, {})
            per_axis[axis] = {"status_packets_per_s": sent.get("status", 0) / seconds if seconds else math.nan,
                              "sent": sent,
                              "position_error_mean_m": float(error.mean()) if error.size else math.nan,
                              "position_error_p95_m": float(np.percentile(error, 95)) if error.size else math.nan}
        followers[str(f)] = {"status_packets_per_s": sum(a["status_packets_per_s"] for a in per_axis.values()),
                             "all_messages_per_s": sum(app.get("sent", {}).values()) / seconds if seconds else math.nan,
                             "first_command_ms": app.get("first_command_ms"), "axes": per_axis}
    # A follower the leader never commanded (never heard on every axis: e.g. two UAVs whose first
    # semi-persistent selections coincide and that send too rarely for their counters to expire, README)
    # stays where it started: named apart, its error not pooled with the formation's.
    never = [int(f) for f, v in followers.items() if v["first_command_ms"] is None]
    errors = formation_errors(_trajectory(run_dir), formation, config.offsets_m)
    settled = [e[k >= SETTLED_FROM_MS] for f, (k, e) in errors.items() if f not in never]
    settled = np.concatenate(settled) if settled else np.zeros((0, 3))
    rates = [f["status_packets_per_s"] for f in followers.values() if math.isfinite(f["status_packets_per_s"])]
    ours = {axis: float(np.concatenate(w).mean()) if w and np.concatenate(w).size else math.nan
            for axis, w in window.items()}
    return {
        "mode": scenario.app.mode, "leader": leader, "followers": followers,
        "status_packets_per_follower_per_s": float(np.mean(rates)) if rates else math.nan,
        "prediction_error_window_ms": list(window_ms),
        "prediction_error_6000_6030_m": ours, "paper_prediction_error_6000_6030_m": dict(PAPER_PREDICTION_ERROR_M),
        "never_commanded": never,
        "formation_error_from_ms": SETTLED_FROM_MS,
        "formation_error_max_m": {a: float(np.abs(settled[:, i]).max()) if settled.size else math.nan
                                  for i, a in enumerate(AXES)},
        "formation_error_mean_m": {a: float(np.abs(settled[:, i]).mean()) if settled.size else math.nan
                                   for i, a in enumerate(AXES)},
    }


def _num(value, decimals: int) -> str:
    """A figure, or "n/a" (NaN, or null as metrics.json stores it: a window the run did not reach)."""
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{decimals}f}"


def formation_table(metrics: dict) -> str:
    """The formation's figures, a few lines for `hil run` and `hil uav`."""
    ours, paper = metrics["prediction_error_6000_6030_m"], metrics["paper_prediction_error_6000_6030_m"]
    lines = [f"{metrics['mode']}: status packets per follower per s (all axes) "
             f"{_num(metrics['status_packets_per_follower_per_s'], 2)}",
             "prediction error 6000-6030 ms, mean |p - p_hat| (m): " + ", ".join(
                 f"{a} {_num(ours[a], 4)} (paper {paper[a]:g})" for a in AXES),
             f"formation error from {metrics['formation_error_from_ms']} ms, max |p - p_L - o| (m): " + ", ".join(
                 f"{a} {_num(metrics['formation_error_max_m'][a], 3)}" for a in AXES)
             + (f"; never commanded (never heard on every axis): {metrics['never_commanded']}"
                if metrics["never_commanded"] else "")]
    return "\n".join(lines)


# -- the figure ------------------------------------------------------------------------------------

@dataclass
class UavRun:
    """What uav.png draws of one run directory."""

    run_dir: Path
    mode: str
    formation: tuple[int, ...]
    follower: int
    positions: dict = field(default_factory=dict)  # vehicle -> (t s, (n, 3) m), trajectory.csv
    errors: dict = field(default_factory=dict)  # follower -> (t s, (n, 3) m) formation error
    produced: dict = field(default_factory=dict)  # axis -> kind -> t s (the chosen follower)
    truth: dict = field(default_factory=dict)  # axis -> (t s, p m)
    belief: dict = field(default_factory=dict)  # axis -> (t s, p_hat m): the source's belief of the leader's estimate
    estimate: dict = field(default_factory=dict)  # axis -> (t s, p_hat m): the leader's
    follower_on_air: np.ndarray = field(default_factory=lambda: np.zeros(0))


def load_uav_run(run_dir: Path, follower: int | None = None) -> UavRun:
    """One run's data; FormationResultsError names the directory and what is missing."""
    from hil.plots_platoons import _tx_seconds
    from hil.scenario import ScenarioError, load

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FormationResultsError(f"{run_dir}: not a run directory")
    try:
        scenario = load(json.loads((run_dir / "scenario.json").read_text()))
    except (OSError, ValueError, ScenarioError) as error:
        raise FormationResultsError(f"{run_dir}: no readable scenario.json ({error})") from error
    if scenario.world.kind != "kinematics" or scenario.app.mode == "none":
        raise FormationResultsError(f"{run_dir}: not a UAV formation run (world.kind 'kinematics' with an app.mode)")
    formation = scenario.app_platoons()[0]
    follower = formation[1] if follower is None else follower
    if follower not in formation[1:]:
        raise FormationResultsError(f"{run_dir}: {follower} is not a follower of the formation {formation}")
    leader_path, path = run_dir / f"status-{formation[0]}.csv", run_dir / f"status-{follower}.csv"
    for p in (leader_path, path):
        if not p.exists():
            raise FormationResultsError(f"{run_dir}: no {p.name} (the run did not start?)")
    run = UavRun(run_dir, scenario.app.mode, formation, follower)
    trajectory = _trajectory(run_dir)
    run.positions = {v: (k / 1000, p) for v, (k, p) in trajectory.items()}
    run.errors = {f: (k / 1000, e) for f, (k, e) in
                  formation_errors(trajectory, formation, scenario.node_config(formation[0]).app.offsets_m).items()}
    mine, seen = read_formation_status(path), read_formation_status(leader_path)
    for axis in AXES:
        own = mine[axis]
        run.truth[axis] = (own["k"] / 1000, own["d_m"])
        has = ~np.isnan(own["d_hat_m"])
        run.belief[axis] = (own["k"][has] / 1000, own["d_hat_m"][has])
        theirs = (seen[axis]["vehicle"] == follower) & ~np.isnan(seen[axis]["d_hat_m"])
        run.estimate[axis] = (seen[axis]["k"][theirs] / 1000, seen[axis]["d_hat_m"][theirs])
    run.produced = {axis: {kind: ms / 1000 for kind, ms in kinds.items()} for axis, kinds in sent_by_axis(path).items()}
    run.follower_on_air = _tx_seconds(run_dir / f"vehicle-{follower}.csv")
    return run


def _in_window(t: np.ndarray, *values):
    keep = (t >= WINDOW_S[0]) & (t <= WINDOW_S[1])
    return (t[keep], *(v[keep] for v in values))


def _missing(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=8, transform=ax.transAxes, wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _timing(ax, run: UavRun, axis: str | None) -> None:
    """The chosen follower's produced messages (one axis, or every axis's status packets) and its tx."""
    if axis is None:
        lanes = [(f"status ({a})", run.produced[a].get("status", np.zeros(0)), "|", f"C{i}") for i, a in enumerate(AXES)]
    else:
        lanes = [(kind, run.produced[axis].get(kind, np.zeros(0)), marker, colour) for kind, marker, colour in PRODUCED_KINDS]
    lanes.append((f"UAV {run.follower} on air", run.follower_on_air, "|", "k"))
    for y, (name, t, marker, colour) in enumerate(lanes):
        (t,) = _in_window(np.asarray(t, float))
        ax.plot(t, np.full(t.size, y), marker, color=colour, ls="none", ms=6, gid=f"timing-{y}")
        lanes[y] = (name, t, marker, colour)
    ax.set_yticks(range(len(lanes)), [f"{name} ({t.size})" for name, t, _, _ in lanes], fontsize=7)
    ax.set_ylim(-0.6, len(lanes) - 0.4)


def uav_figure(predictive: UavRun | None, baseline: UavRun | None):
    """The 4 x 3 figure (module docstring), not yet saved."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 3, figsize=(16, 14), sharex=True)
    top = axes[0]
    if baseline is not None:
        for f, (t, e) in baseline.errors.items():
            t, e = _in_window(t, e)
            top[0].plot(t, np.linalg.norm(e, axis=1), lw=0.7, gid=f"baseline-error-{f}")
        top[0].set_title(f"status-unaware: formation error |p - p_L - o| of {len(baseline.errors)} followers", fontsize=9)
        top[0].set_ylabel("m")
        _timing(top[1], baseline, None)
        top[1].set_title(f"status-unaware: UAV {baseline.follower}'s status packets / on air", fontsize=9)
        leader = baseline.formation[0]
        if leader in baseline.positions:
            t, p = baseline.positions[leader]
            v = np.gradient(p, t, axis=0) if t.size > 1 else np.zeros_like(p)
            t, v = _in_window(t, v)
            for i, a in enumerate(AXES):
                top[2].plot(t, v[:, i], lw=1.0, label=f"v_{a}", gid=f"leader-v-{a}")
            top[2].legend(fontsize=7)
        top[2].set_title(f"leader UAV {leader}'s velocity", fontsize=9)
        top[2].set_ylabel("m/s")
    else:
        for ax in top:
            _missing(ax, "status-unaware: no baseline run given\n(hil uav PREDICTIVE_RUN BASELINE_RUN)")
    for row, axis in enumerate(AXES, start=1):
        coord, timing, pred = axes[row]
        if predictive is None:
            for ax in axes[row]:
                _missing(ax, f"{axis}: no predictive run given")
            continue
        i = AXES.index(axis)
        for v, (t, p) in predictive.positions.items():
            t, p = _in_window(t, p)
            coord.plot(t, p[:, i], lw=0.8, gid=f"coord-{axis}-{v}")
        coord.set_title(f"parallel communications, {axis}: coordinates of {len(predictive.positions)} UAVs", fontsize=9)
        coord.set_ylabel(f"{axis} (m)")
        _timing(timing, predictive, axis)
        timing.set_title(f"{axis}: UAV {predictive.follower}'s status packets and calibrations (every 1 s)", fontsize=9)
        for name, (t, p), style, colour in (("true", predictive.truth[axis], "-", "C0"),
                                            ("leader's estimate", predictive.estimate[axis], "--", "C1"),
                                            ("source's belief", predictive.belief[axis], ":", "C2")):
            t, p = _in_window(t, p)
            pred.plot(t, p, ls=style, color=colour, lw=0.9, label=name, gid=f"pred-{axis}-{name}")
        pred.set_title(f"{axis}: UAV {predictive.follower}'s position at both ends", fontsize=9)
        pred.legend(fontsize=7, loc="best")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
        ax.set_xlim(*WINDOW_S)
    fig.tight_layout()
    return fig


def write_uav_png(predictive: UavRun | None, baseline: UavRun | None, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig = uav_figure(predictive, baseline)
    try:
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path


def uav_for_run(scenario, run_dir: Path) -> Path | None:
    """A formation run's own uav.png (write_results): its rows, the others marked missing."""
    try:
        run = load_uav_run(run_dir)
    except FormationResultsError as error:
        import sys

        print(f"uav.png not written: {error}", file=sys.stderr)
        return None
    return write_uav_png(run if run.mode == "predictive" else None, run if run.mode == "baseline" else None,
                         Path(run_dir) / "uav.png")


def add_uav_parser(sub) -> None:
    """`hil uav PREDICTIVE_RUN [BASELINE_RUN] --out uav.png [--follower ID]`."""
    p = sub.add_parser("uav", help="the paper's Fig. \"UAV\" from finished UAV formation runs",
                       description="uav.png: rows status-unaware / x / y / z, columns coordinates, packet timing, "
                                   "predictions at both ends, 5-20 s; and the prediction error per axis over "
                                   "6000-6030 ms beside the paper's.")
    p.add_argument("runs", type=Path, nargs="+", help="a predictive run directory and/or a baseline one (any order)")
    p.add_argument("--out", type=Path, default=Path("uav.png"), help="the PNG to write (default uav.png)")
    p.add_argument("--follower", type=int, help="the follower of the timing and prediction panels (default the first)")
    p.set_defaults(func=run_uav)


def run_uav(args) -> int:
    import sys

    if len(args.runs) > 2:
        print(f"hil uav: {len(args.runs)} runs: give a predictive run and/or a baseline run", file=sys.stderr)
        return 2
    try:
        runs = [load_uav_run(r, args.follower) for r in args.runs]
    except FormationResultsError as error:
        print(f"hil uav: {error}", file=sys.stderr)
        return 2
    by_mode = {}
    for r in runs:
        if r.mode in by_mode:
            print(f"hil uav: {by_mode[r.mode].run_dir} and {r.run_dir} are both {r.mode} runs", file=sys.stderr)
            return 2
        by_mode[r.mode] = r
    for r in runs:
        metrics_path = r.run_dir / "metrics.json"
        formation = json.loads(metrics_path.read_text()).get("formation") if metrics_path.exists() else None
        if formation:
            print(f"{r.run_dir}:\n{formation_table(formation)}")
    try:
        print(write_uav_png(by_mode.get("predictive"), by_mode.get("baseline"), args.out))
    except OSError as error:
        print(f"hil uav: --out {args.out}: cannot write it ({error.strerror or error})", file=sys.stderr)
        return 2
    return 0
