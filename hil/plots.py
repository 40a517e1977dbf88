"""Plots of results (matplotlib, headless)."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_link_curve(rows: list[dict], summary: dict, path: Path, theory: dict | None = None) -> Path:
    """BLER (and BER where it is measured per bit) against SNR, with reference curves in `theory`
    ({label: (x, y)}) and, for the PSSCH, the Shannon bound of its spectral efficiency."""
    axis = "Eb/N0 (dB)" if summary["experiment"] in ("uncoded", "tbcc", "turbo") else "SNR per RE, Es/N0 (dB)"
    fig, ax = plt.subplots(figsize=(7, 4.5))
    x = [r["snr_db"] for r in rows]
    floor = lambda v: v if v and v > 0 else math.nan  # noqa: E731 - zero errors are not drawn on a log axis
    ax.semilogy(x, [floor(r["bler"]) for r in rows], "o-", label="BLER (measured)")
    clean = [r for r in rows if r["frames"] and r["frame_errors"] == 0]
    if clean:  # no error seen: mark the bound 1/frames, not a point on the curve
        ax.semilogy([r["snr_db"] for r in clean], [1 / r["frames"] for r in clean], "v", color="C0",
                    mfc="none", label="no frame error (below 1/frames)")
    if summary["experiment"] in ("uncoded", "tbcc", "turbo"):
        ax.semilogy(x, [floor(r["ber"]) for r in rows], "s--", label="BER (measured)")
    for label, (tx, ty) in (theory or {}).items():
        ax.semilogy(tx, ty, "k:", label=label)
    if "shannon_snr_db" in summary:
        ax.axvline(summary["shannon_snr_db"], color="grey", ls="--", label=f"Shannon bound ({summary['shannon_snr_db']:.2f} dB)")
    ax.set_xlabel(axis)
    ax.set_ylabel("error rate")
    ax.set_ylim(bottom=1e-5, top=1.2)
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(_title(summary))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _title(s: dict) -> str:
    e = s["experiment"]
    channel = s["channel"] + (f", {s['speed_mps']:.0f} m/s" if s["channel"] != "awgn" else "")
    if e == "uncoded":
        return f"Uncoded {s['scheme']}, {channel}"
    if e in ("tbcc", "turbo"):
        return f"{e.upper()} K={s.get('block_size') or ('40' if e == 'tbcc' else '6144')}, BPSK, {channel}"
    return (f"{e.upper()} MCS {s['mcs']} ({s['modulation']}, TBS {s['tbs']}, {s['n_prb']} PRB, "
            f"R={s['code_rate']:.2f}), {channel}")


LOSS_LABELS = {"half_duplex": "half duplex", "collision_sci_lost": "collision, SCI lost",
               "collision_data_lost": "collision, data lost after the SCI",
               "propagation_sci_lost": "propagation, SCI lost", "propagation_data_lost": "propagation, data lost after the SCI"}


def plot_prr_by_distance(metrics: dict, path: Path, title: str, rows: list[dict] | None = None) -> Path:
    """Packet reception ratio against sender-receiver distance (50 m bins, with the number of attempts
    per bin). With `rows` (hil.results prr_by_distance.csv rows, with their per-outcome counts), the
    20 m bins too and, below, the share of the attempts of each 50 m bin lost to each cause."""
    bins = metrics["prr_by_distance"]
    fig, axes = plt.subplots(2 if rows else 1, 1, figsize=(7, 7.5 if rows else 4.5), sharex=True, squeeze=False)
    ax = axes[0, 0]
    if rows:
        fine = [r for r in rows if r["bin_m"] == 20.0]
        ax.plot([(r["from_m"] + r["to_m"]) / 2 for r in fine], [r["prr"] for r in fine], ".-", lw=0.8,
                color="C1", label="20 m bins")
    centres = [(b["from_m"] + b["to_m"]) / 2 for b in bins]
    ax.plot(centres, [b["prr"] for b in bins], "o-", color="C0", label="50 m bins")
    for x, b in zip(centres, bins):
        ax.annotate(str(b["attempts"]), (x, b["prr"]), textcoords="offset points", xytext=(0, 6), fontsize=7, ha="center")
    ax.set_ylabel("packet reception ratio")
    ax.set_ylim(-0.02, 1.05)
    ax.grid(True, alpha=0.3)
    losses = ", ".join(f"{k} {v}" for k, v in metrics["losses"].items())
    ax.set_title(f"{title}: PRR {metrics['prr']:.3f} (losses: {losses})", fontsize=9)
    if rows:
        ax.legend(fontsize=8)
        coarse = [r for r in rows if r["bin_m"] == 50.0]
        share_ax = axes[1, 0]
        left = [r["from_m"] for r in coarse]
        bottom = [0.0] * len(coarse)
        for i, (key, label) in enumerate(LOSS_LABELS.items()):
            share = [r[key] / r["attempts"] for r in coarse]
            share_ax.bar(left, share, width=50.0, bottom=bottom, align="edge", color=f"C{i + 2}", label=label)
            bottom = [b + s for b, s in zip(bottom, share)]
        share_ax.set_ylabel("share of the attempts lost")
        share_ax.set_ylim(0, 1.02)
        share_ax.grid(True, alpha=0.3)
        share_ax.legend(fontsize=7, loc="upper left")
    axes[-1, 0].set_xlabel("distance (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_cdfs(histograms: dict, cbr, path: Path, title: str) -> Path:
    """Empirical CDFs of packet delay, update delay and data age (histograms: {name: counts per ms},
    hil.results TIMELINESS) and of the vehicles' CBR samples (a sequence of ratios)."""
    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5))
    panels = [("packet_delay", "packet delay (ms)"), ("update_delay", "update delay (ms)"),
              ("data_age", "data age (ms)")]
    for ax, (name, label) in zip(axes.flat, panels):
        counts = np.asarray(histograms.get(name, []))
        total = counts.sum()
        if total:
            values = np.flatnonzero(counts)
            ax.step(values, np.cumsum(counts[values]) / total, where="post")
        ax.set_xlabel(label)
        ax.set_title(f"{label.split(' (')[0]}: {int(total)} samples", fontsize=9)
    ax = axes[1, 1]
    cbr = np.sort(np.asarray(cbr, float))
    if cbr.size:
        ax.step(cbr, np.arange(1, cbr.size + 1) / cbr.size, where="post")
    ax.set_xlabel("channel busy ratio (36.214 5.1.30)")
    ax.set_xlim(-0.02, 1.02)
    ax.set_title(f"CBR every 100 ms per vehicle: {cbr.size} samples", fontsize=9)
    for ax in axes.flat:
        ax.set_ylabel("CDF")
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


MAX_LEGEND_ENTRIES = 10


def plot_trajectory(trajectory_csv: Path, path: Path, title: str) -> Path | None:
    """Speed and gap to the vehicle in front against time, one line per vehicle, from the bridge's
    trajectory.csv (None if it holds no rows)."""
    import csv

    series: dict[int, list[tuple[float, float, float]]] = {}
    with trajectory_csv.open(newline="") as handle:
        for row in csv.DictReader(handle):
            series.setdefault(int(row["vehicle"]), []).append(
                (int(row["k"]) / 1000, float(row["speed_mps"]), float(row["gap_m"])))
    if not series:
        return None
    fig, (speed_ax, gap_ax) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for vehicle, rows in sorted(series.items()):
        t, v, g = zip(*rows)
        speed_ax.plot(t, v, label=f"vehicle {vehicle}")
        if not all(math.isnan(x) for x in g):
            gap_ax.plot(t, g, label=f"vehicle {vehicle}")
    speed_ax.set_ylabel("speed (m/s)")
    gap_ax.set_ylabel("gap to the vehicle in front (m)")
    gap_ax.set_xlabel("time (s)")
    for ax in (speed_ax, gap_ax):
        ax.grid(True, alpha=0.3)
        if len(series) <= MAX_LEGEND_ENTRIES and ax.lines:  # many platoons: the lines alone
            ax.legend(fontsize=8)
    speed_ax.set_title(title if len(series) <= MAX_LEGEND_ENTRIES else f"{title}: {len(series)} vehicles")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_status(run_dir: Path, leader: int, followers, path: Path, title: str) -> Path | None:
    """Per follower, like the paper's Figs. "sdr" and "sumoRes": the leader's status recovery error
    |d_hat - d| + |v_hat - v| against time, with the ms at which the follower produced status and
    model calibration packets (they go on air when the MAC grants, within T2 = 20 ms), and its gap."""
    from hil.results import read_columns, read_status, recovery, sent_kinds

    leader_rows = read_status(run_dir / f"status-{leader}.csv")
    positions = (read_columns(run_dir / "trajectory.csv", ("k", "vehicle", "x_m", "y_m"), ("x_m", "y_m"))
                 if (run_dir / "trajectory.csv").exists() else None)
    fig, axes = plt.subplots(len(followers), 1, figsize=(8, 3.2 * len(followers)), squeeze=False)
    for ax, follower in zip(axes[:, 0], followers):
        status_path = run_dir / f"status-{follower}.csv"
        mine = read_status(status_path)
        matched, d_hat, v_hat = recovery(leader_rows, mine, follower)
        err = np.abs(d_hat - mine["d_m"][matched]) + np.abs(v_hat - mine["v_mps"][matched])
        ax.plot(mine["k"][matched] / 1000, err, lw=0.8, label="status recovery error at the leader")
        top = float(err.max()) if err.size else 1.0
        produced = sent_kinds(status_path)
        for kind, y, marker in (("status", 1.02, "|"), ("calibration", 1.08, "x"), ("correction", 1.14, "^")):
            ks = produced.get(kind, np.zeros(0)) / 1000
            ax.plot(ks, [top * y] * len(ks), marker, ls="none", ms=6, label=f"{kind} packet produced ({len(ks)})")
        ax.set_ylabel("|d err| + |v err|")
        if positions is not None:
            xy = np.stack([positions["x_m"], positions["y_m"]], axis=1)
            f_rows, l_rows = positions["vehicle"] == follower, positions["vehicle"] == leader
            ks, at_f, at_l = np.intersect1d(positions["k"][f_rows], positions["k"][l_rows], return_indices=True)
            if ks.size:
                dist = np.linalg.norm(xy[f_rows][at_f] - xy[l_rows][at_l], axis=1)
                twin = ax.twinx()
                twin.plot(ks / 1000, dist, color="grey", lw=0.8, ls="--")
                twin.set_ylabel("distance to the leader (m, dashed)")
        ax.set_title(f"{title}: follower {follower}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
