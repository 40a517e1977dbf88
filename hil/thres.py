"""`hil thres`: the paper's Fig. "thres" (Sec. 4: the effectiveness of SMART's auxiliary-cost
adaptation) from `hil sweep` directories of one platoon scenario: SMART runs (app.mode = "smart") swept
over the initial auxiliary cost (smart.initial_m), adaptive and fixed (smart.adaptive) and the number
of platoons (fleet.count), and, as the reference, the status-unaware scheme at its optimal interval
(app.mode = "baseline", swept over fleet.count).

The paper plots "performance" and does not say which: ours is the minimum safe distance, as in its
Figs. "sumoRes" and "aoi" (metrics.json status.overall.max_gap_shortfall_m: the worst shortfall of any
follower's gap from the desired gap; hil.aoi), mean and 95 % CI over seeds; lower is better, and a
crash saturates it near the desired gap. The second panel is what each scheme costs the channel: the
status packets per follower per second.

thres.png, thres.csv (one row per platoon count, scheme and initial m).
"""
from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from hil.aoi import FIGURES, AoiError, finished_runs, run_stats  # noqa: E402

INITIAL_M, ADAPTIVE, COUNT = "smart.initial_m", "smart.adaptive", "fleet.count"


def _number(path: Path, row: dict, key: str) -> float:
    try:
        return float(row[key])
    except (KeyError, ValueError):
        raise AoiError(f"{path}: {key} {row.get(key)!r} is not a number") from None


def thres_table(smart_dir: Path, reference_dir: Path | None = None):
    """({(platoons, adaptive): [(initial m, run_stats)]}, {platoons: run_stats of the reference}); AoiError
    naming the sweep and what it lacks."""
    path = Path(smart_dir) / "sweep.csv"
    rows = finished_runs(smart_dir, "smart")
    for key in (INITIAL_M, ADAPTIVE):
        if key not in rows[0]:
            raise AoiError(f"{path}: not a sweep over {key} (the figure's x axis is {INITIAL_M}, its curves "
                           f"{ADAPTIVE} = true and false)")
    groups: dict[tuple[int, bool], dict[float, list[dict]]] = {}
    for r in rows:
        count = int(_number(path, r, COUNT)) if COUNT in r else 1
        adaptive = r[ADAPTIVE].strip().lower() == "true"
        groups.setdefault((count, adaptive), {}).setdefault(_number(path, r, INITIAL_M), []).append(r)
    table = {key: [(m, run_stats(rs)) for m, rs in sorted(by_m.items())] for key, by_m in sorted(groups.items())}
    reference = {}
    if reference_dir is not None:
        ref_path = Path(reference_dir) / "sweep.csv"
        by_count: dict[int, list[dict]] = {}
        for r in finished_runs(reference_dir, "baseline"):
            by_count.setdefault(int(_number(ref_path, r, COUNT)) if COUNT in r else 1, []).append(r)
        reference = {count: run_stats(rs) for count, rs in sorted(by_count.items())}
    return table, reference


def write_thres(smart_dir: Path, reference_dir: Path | None, out: Path):
    """thres.png at `out` and thres.csv beside it: (their paths, thres_table's results)."""
    table, reference = thres_table(smart_dir, reference_dir)
    out = Path(out)
    csv_path = out.with_suffix(".csv")
    names = [n for n, _ in FIGURES]
    with csv_path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["platoons", "scheme", "initial_m", "runs"] + [f"{n}{s}" for n in names for s in ("_mean", "_ci95")])
        for (count, adaptive), points in table.items():
            for m, s in points:
                writer.writerow([count, "adaptive" if adaptive else "fixed", m, s["min_safe_distance_m_n"]]
                                + [v for n in names for v in s[n]])
        for count, s in reference.items():
            writer.writerow([count, "status-unaware", "", s["min_safe_distance_m_n"]] + [v for n in names for v in s[n]])
    counts = sorted({count for count, _ in table})
    fig, axes = plt.subplots(2, len(counts), figsize=(3.4 * len(counts) + 0.6, 6.4), sharex=True, squeeze=False)
    for col, count in enumerate(counts):
        ref = reference.get(count)
        for row, (name, label) in enumerate((("min_safe_distance_m", "minimum safe distance (m)"),
                                             ("status_packets_per_s", "status packets per follower per s"))):
            ax = axes[row, col]
            for adaptive, style, colour in ((True, "o-", "C0"), (False, "s--", "C1")):
                points = table.get((count, adaptive), [])
                mean = [s[name][0] for _, s in points]
                half = [0.0 if math.isnan(s[name][1]) else s[name][1] for _, s in points]
                ax.errorbar([m for m, _ in points], mean, yerr=half, fmt=style, capsize=3, color=colour,
                            label="adaptive m" if adaptive else "fixed m")
            if ref is not None and row == 0:
                ax.axhline(ref[name][0], color="C3", ls=":", label="status-unaware optimum "
                           f"({ref['status_packets_per_s'][0]:.0f} status packets/s)")
            ax.set_ylim(bottom=0)
            ax.grid(True, alpha=0.3)
            if col == 0:
                ax.set_ylabel(label)
        axes[0, col].set_title(f"{count} platoon{'s' if count > 1 else ''} of 8", fontsize=9)
        axes[1, col].set_xlabel("initial auxiliary cost m")
    axes[0, 0].legend(fontsize=7)
    seeds = sorted({s["min_safe_distance_m_n"] for points in table.values() for _, s in points})
    fig.suptitle(f"SMART against the initial auxiliary cost: mean and 95 % CI over {'/'.join(map(str, seeds))} seeds",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out, csv_path, table, reference


def add_thres_parser(sub) -> None:
    p = sub.add_parser("thres", help="the paper's Fig. \"thres\" from a SMART sweep (and a status-unaware one)",
                       description=f"thres.png and thres.csv: the minimum safe distance against {INITIAL_M}, "
                                   f"adaptive and fixed m, per {COUNT}, from a `hil sweep` directory of "
                                   "app.mode = \"smart\" runs, with the status-unaware optimum (a sweep of "
                                   "app.mode = \"baseline\" runs over fleet.count) as the reference.")
    p.add_argument("smart", type=Path, help="the SMART sweep's directory")
    p.add_argument("--reference", type=Path, default=None, help="the status-unaware sweep's directory")
    p.add_argument("--out", type=Path, default=None, help="the figure (default SMART/thres.png)")
    p.set_defaults(func=run_thres_command)


def run_thres_command(args) -> int:
    try:
        png, table_csv, table, reference = write_thres(args.smart, args.reference, args.out or args.smart / "thres.png")
    except AoiError as error:
        print(f"hil thres: {error}", file=sys.stderr)
        return 2
    for (count, adaptive), points in table.items():
        line = ", ".join(f"{m:g}: {s['min_safe_distance_m'][0]:.2f}" for m, s in points)
        ref = reference.get(count)
        print(f"{count} platoon(s), {'adaptive' if adaptive else 'fixed'} m: {line}"
              + (f" (status-unaware {ref['min_safe_distance_m'][0]:.2f})" if ref else ""))
    print(f"wrote {png}, {table_csv}")
    return 0
