"""`hil aoi`: the paper's Fig. "aoi" (§4) from two `hil sweep` directories of one scenario and platoon
count: the status-unaware baseline over its interval (app.baseline_interval_ms, app.mode = "baseline")
and, optionally, parallel communications over seeds (app.mode = "predictive").

The minimum safe distance is metrics.json's status.overall.max_gap_shortfall_m: over every follower of
every platoon, the largest shortfall of its true gap (sampled every 1 ms in its status log) from the
desired gap, counted from the first ms the follower had a command from its leader (before it SUMO
drove it: the start-up transient). A shortfall of the whole desired gap or more is a crash, and SUMO
reports it too (`collided_pairs`). Beside it, to show why, the PRR over every link in range and the
share of the attempts lost to collisions and to half duplex (hil.results).

aoi.png: the three panels against the interval, mean and 95 % confidence interval over seeds
(hil.sweep_plot.mean_ci95), parallel communications as a band at the same density (the two sweeps'
runs must have one vehicle count). aoi.csv: the same
numbers, one row per interval and one for parallel communications; the optimum (the interval of the
smallest mean minimum safe distance) is printed.
"""
from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from hil.sweep_plot import mean_ci95  # noqa: E402

INTERVAL = "app.baseline_interval_ms"
SAFE_DISTANCE = "status.overall.max_gap_shortfall_m"
# (aoi.csv column, what it is of a run's sweep.csv row)
FIGURES = (("min_safe_distance_m", lambda r: float(r[SAFE_DISTANCE])),
           ("prr", lambda r: float(r["prr"])),
           ("collision_share", lambda r: float(r["losses.collision"]) / float(r["attempts"])),
           ("half_duplex_share", lambda r: float(r["losses.half_duplex"]) / float(r["attempts"])),
           ("collided_pairs", lambda r: float(r["collided_pairs"])),
           ("status_packets_per_s", lambda r: float(r["status.overall.status_packets_per_s"])))


class AoiError(Exception):
    """A sweep directory that cannot make the figure: the message names it and what is missing."""


def finished_runs(sweep_dir: Path, mode: str) -> list[dict]:
    """The finished runs of a sweep directory (sweep.csv rows with status ok), checked to be of `mode`."""
    path = Path(sweep_dir) / "sweep.csv"
    try:
        with path.open(newline="") as handle:
            rows = [r for r in csv.DictReader(handle) if r.get("status") == "ok"]
    except OSError as error:
        raise AoiError(f"{path}: {error.strerror or error}") from None
    if not rows:
        raise AoiError(f"{path}: no finished run")
    missing = [c for c in ("seed", SAFE_DISTANCE, "prr", "attempts", "status.mode") if c not in rows[0]]
    if missing:
        raise AoiError(f"{path}: no column {missing[0]!r} (a sweep of a platoon scenario's runs has it)")
    modes = {r["status.mode"] for r in rows}
    if modes != {mode}:
        raise AoiError(f"{path}: its runs are app.mode {sorted(modes)}, this figure needs {mode!r}")
    return rows


def run_stats(rows: list[dict]) -> dict:
    """{column: (mean, 95 % CI half width)} of the FIGURES over these runs (a run without one is left out)."""
    out = {}
    for name, of in FIGURES:
        values = []
        for r in rows:
            try:
                value = of(r)
            except (KeyError, ValueError, ZeroDivisionError):
                continue
            if math.isfinite(value):
                values.append(value)
        out[name] = mean_ci95(values) if values else (math.nan, math.nan)
        out[name + "_n"] = len(values)
    return out


def aoi_table(baseline_dir: Path, predictive_dir: Path | None = None) -> tuple[list[tuple[float, dict]], dict | None]:
    """([(interval ms, run_stats of its runs)] in increasing interval, parallel communications' run_stats or None)."""
    rows = finished_runs(baseline_dir, "baseline")
    if INTERVAL not in rows[0]:
        raise AoiError(f"{Path(baseline_dir) / 'sweep.csv'}: not a sweep over {INTERVAL}")
    swept = list(rows[0])[:list(rows[0]).index("seed")]  # sweep.csv: the swept keys, then the seed
    for key in swept:
        if key != INTERVAL and len({r[key] for r in rows}) > 1:
            raise AoiError(f"{Path(baseline_dir) / 'sweep.csv'}: {key} is swept too; the figure is of one "
                           "density (one value of every other key)")
    by_interval: dict[float, list[dict]] = {}
    for r in rows:
        try:
            interval = float(r[INTERVAL])
        except ValueError:
            raise AoiError(f"{Path(baseline_dir) / 'sweep.csv'}: {INTERVAL} {r[INTERVAL]!r} is not a number") from None
        by_interval.setdefault(interval, []).append(r)
    table = [(x, run_stats(rs)) for x, rs in sorted(by_interval.items())]
    if predictive_dir is None:
        return table, None
    predictive = finished_runs(predictive_dir, "predictive")
    counts = ({r.get("vehicles") for r in rows}, {r.get("vehicles") for r in predictive})
    if counts[0] != counts[1]:
        raise AoiError(f"{Path(predictive_dir) / 'sweep.csv'}: runs of {sorted(counts[1])} vehicles, the baseline's "
                       f"of {sorted(counts[0])}: the figure compares the schemes at one density")
    return table, run_stats(predictive)


def optimum(table: list[tuple[float, dict]]) -> tuple[float, bool]:
    """(the interval of the smallest mean minimum safe distance, whether it is interior: not the first
    nor the last interval swept)."""
    means = [s["min_safe_distance_m"][0] for _, s in table]
    best = min(range(len(table)), key=lambda i: means[i] if math.isfinite(means[i]) else math.inf)
    return table[best][0], 0 < best < len(table) - 1


def write_aoi(baseline_dir: Path, predictive_dir: Path | None, out: Path, title: str = ""):
    """aoi.png at `out` and aoi.csv beside it: (their paths, aoi_table's two results)."""
    table, predictive = aoi_table(baseline_dir, predictive_dir)
    out = Path(out)
    csv_path = out.with_suffix(".csv")
    names = [n for n, _ in FIGURES]
    with csv_path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["scheme", "interval_ms", "runs"] + [f"{n}{s}" for n in names for s in ("_mean", "_ci95")])
        lines = [("baseline", x, s) for x, s in table] + ([("predictive", "", predictive)] if predictive else [])
        for scheme, x, s in lines:
            writer.writerow([scheme, x, s["min_safe_distance_m_n"]] + [v for n in names for v in s[n]])
    fig, axes = plt.subplots(3, 1, figsize=(7, 9), sharex=True)
    xs = [x for x, _ in table]
    panels = ((axes[0], "min_safe_distance_m", "minimum safe distance (m)"),
              (axes[1], "prr", "PRR (every link in range)"),
              (axes[2], "collision_share", "share of attempts lost"))
    for ax, name, label in panels:
        mean = [s[name][0] for _, s in table]
        half = [0.0 if math.isnan(s[name][1]) else s[name][1] for _, s in table]
        ax.errorbar(xs, mean, yerr=half, fmt="o-", capsize=3, color="C0",
                    label="status-unaware" + (" (collisions)" if name == "collision_share" else ""))
        if name == "collision_share":
            hd = [s["half_duplex_share"][0] for _, s in table]
            ax.plot(xs, hd, "s--", color="C1", label="status-unaware (half duplex)")
        if predictive is not None:
            m, h = predictive[name]
            ax.axhline(m, color="C3", label="parallel communications"
                       + (" (collisions)" if name == "collision_share" else ""))
            if math.isfinite(h):
                ax.axhspan(m - h, m + h, color="C3", alpha=0.15)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    best, interior = optimum(table)
    axes[0].axvline(best, color="grey", ls=":", lw=1)
    seeds = sorted({s["min_safe_distance_m_n"] for _, s in table})
    axes[0].set_title(f"{title}: mean and 95 % CI over {'/'.join(map(str, seeds))} seeds; "
                      f"optimum {best:g} ms{'' if interior else ' (at an end of the sweep)'}", fontsize=9)
    axes[-1].set_xlabel("status-unaware interval (ms)")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out, csv_path, table, predictive


def add_aoi_parser(sub) -> None:
    p = sub.add_parser("aoi", help="the paper's Fig. \"aoi\" from a baseline interval sweep (and a predictive one)",
                       description="aoi.png and aoi.csv: the minimum safe distance, PRR and collision losses "
                                   f"against {INTERVAL} from a `hil sweep` directory of app.mode = \"baseline\" "
                                   "runs, with parallel communications (a sweep of app.mode = \"predictive\" "
                                   "runs over seeds) at the same density.")
    p.add_argument("baseline", type=Path, help="the baseline sweep's directory")
    p.add_argument("--predictive", type=Path, default=None, help="the predictive sweep's directory")
    p.add_argument("--out", type=Path, default=None, help="the figure (default BASELINE/aoi.png)")
    p.set_defaults(func=run_aoi_command)


def run_aoi_command(args) -> int:
    out = args.out or args.baseline / "aoi.png"
    try:
        png, table, rows, predictive = write_aoi(args.baseline, args.predictive, out, args.baseline.name)
    except AoiError as error:
        print(f"hil aoi: {error}", file=sys.stderr)
        return 2
    best, interior = optimum(rows)
    stats = dict(rows)[best]["min_safe_distance_m"]
    print(f"optimum status-unaware interval: {best:g} ms (minimum safe distance {stats[0]:.2f} +- {stats[1]:.2f} m)"
          + ("" if interior else "; at an end of the sweep, not an interior optimum"))
    if predictive is not None:
        m, h = predictive["min_safe_distance_m"]
        print(f"parallel communications: {m:.2f} +- {h:.2f} m")
    print(f"wrote {png}, {table}")
    return 0
