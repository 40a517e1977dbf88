"""PSSCH BLER curves at vehicular speeds, DMRS receiver against the genie receiver (issue 10).

190-byte payload at MCS 9 on 10 PRB (QPSK, subchannels of 12 RB) and at MCS 7 on 15 PRB (subchannels of
17 RB; 14 PRB is no PSSCH size, which must be 2^a 3^b 5^c, 36.213 §14.1.1.4C, and 12 PRB carry only 1480
bits at MCS 7), over EVA and flat Rayleigh at 0, 140, 280 and 500 km/h relative (Clarke's spectrum, 5.9 GHz),
received by the real receiver (DMRS channel estimation) and by the genie (the fading generator's true
channel per symbol and subcarrier through the same equaliser and decoders; radio/linklevel.py). For
each curve: the SNR of 10 % BLER (log-linear between the two points around it) and, at 280 km/h, the
BLER at 24 dB from more frames.

    python benchmarks/link_curves.py [--workers 1] [--frames 150] [--floor-frames 1000] [--out out/link_curves]
        [--decision-directed N] [--formats ..] [--channels ..] [--speeds ..] [--snrs ..]
        [--receivers estimated] [--others-from DIR]

Writes curves.json (every point), curves.md (the tables for the README) and curves.png; a whole run
takes ~20-40 min of one core. Seeded: the same command gives the same numbers. `--replot DIR` redraws
the tables and figure from DIR/curves.json without simulating.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from radio.linklevel import LinkConfig, StopRule, sweep
from radio.sidelink.pool import SubchannelConfig

FORMATS = {"MCS 9, 10 PRB": (9, 12), "MCS 7, 15 PRB": (7, 17)}
CHANNELS = ("eva", "rayleigh")
SPEEDS_KMH = (0, 140, 280, 500)
SNRS_DB = [float(s) for s in range(0, 31, 3)]
TARGET_BLER = 0.1


def config(fmt: str, channel: str, kmh: float, receiver: str, decision_directed: int | None = None) -> LinkConfig:
    mcs, size = FORMATS[fmt]
    dd = {} if decision_directed is None else {"decision_directed_iterations": decision_directed}
    # Two frames per batch: each batch draws its own channel, so a static (0 km/h) channel is still
    # averaged over many realisations.
    return LinkConfig(experiment="pssch", mcs=mcs, payload_bytes=190, channel=channel, speed_mps=kmh / 3.6,
                      pool=SubchannelConfig(n_subchannels=2, subchannel_size_rb=size), receiver=receiver,
                      frames_per_batch=2, **dd)


def snr_at(points: list[dict], target: float = TARGET_BLER) -> float | None:
    """SNR where the BLER crosses `target`, log-linear between the bracketing points (None if never)."""
    for a, b in zip(points, points[1:]):
        if a["bler"] >= target > b["bler"]:
            la, lb = math.log10(max(a["bler"], 1e-4)), math.log10(max(b["bler"], 1e-4))
            return a["snr_db"] + (math.log10(target) - la) / (lb - la) * (b["snr_db"] - a["snr_db"])
    return points[0]["snr_db"] if points and points[0]["bler"] < target else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--frames", type=int, default=150, help="frames per point at most")
    parser.add_argument("--floor-frames", type=int, default=1000, help="frames of the 24 dB point at 280 km/h")
    parser.add_argument("--out", type=Path, default=Path("out/link_curves"))
    parser.add_argument("--formats", nargs="+", default=list(FORMATS), choices=list(FORMATS))
    parser.add_argument("--decision-directed", type=int, default=None,
                        help="the receiver's re-estimations after a failed PSSCH CRC (default: the receiver's)")
    parser.add_argument("--snrs", type=float, nargs="+", default=SNRS_DB,
                        help="SNR points in dB (default 0-30 in steps of 3; finer steps resolve the 10 %% point)")
    parser.add_argument("--channels", nargs="+", default=list(CHANNELS), choices=list(CHANNELS))
    parser.add_argument("--speeds", nargs="+", type=int, default=list(SPEEDS_KMH), help="km/h")
    parser.add_argument("--receivers", nargs="+", default=["estimated", "genie"], choices=["estimated", "genie"],
                        help="genie curves do not change with the receiver: skip them to compare receivers")
    parser.add_argument("--others-from", type=Path, default=None,
                        help="take the receivers not simulated, and the rows not simulated, from DIR/curves.json")
    parser.add_argument("--replot", type=Path, default=None, help="redraw from DIR/curves.json only")
    args = parser.parse_args()
    if args.replot is not None:
        results = json.loads((args.replot / "curves.json").read_text())
        (args.replot / "curves.md").write_text(tables(results))
        plot(results, args.replot / "curves.png")
        return
    args.out.mkdir(parents=True, exist_ok=True)
    previous = {}
    if args.others_from is not None:
        previous = {(r["format"], r["channel"], r["kmh"]): r
                    for r in json.loads((args.others_from / "curves.json").read_text())}
    results = []
    for fmt in args.formats:
        for channel in args.channels:
            for kmh in args.speeds:
                row = {"format": fmt, "channel": channel, "kmh": kmh}
                for receiver in args.receivers:
                    stop = StopRule(min_frame_errors=40, max_frames=args.frames, min_bler=0.02)
                    chain = config(fmt, channel, kmh, receiver, args.decision_directed)
                    points = [p.as_row() for p in sweep(chain, args.snrs, seed=10, stop=stop, workers=args.workers)]
                    row[receiver] = {"points": points, "snr_10pct_db": snr_at(points)}
                    if kmh == 280:
                        (p24,) = sweep(chain, [24.0], seed=11,
                                       stop=StopRule(10**9, args.floor_frames), workers=args.workers)
                        row[receiver]["bler_24db"] = p24.as_row()
                for receiver in {"estimated", "genie"} - set(args.receivers):
                    row[receiver] = previous[(fmt, channel, kmh)][receiver]
                print(json.dumps({k: row[k] for k in ("format", "channel", "kmh")}),
                      {r: row[r]["snr_10pct_db"] for r in args.receivers}, flush=True)
                results.append(row)
                (args.out / "curves.json").write_text(json.dumps(results, indent=1, default=float))
    done = {(r["format"], r["channel"], r["kmh"]) for r in results}
    results += [r for key, r in previous.items() if key not in done]
    order = {(f, c, k): i for i, (f, c, k) in enumerate((f, c, k) for f in FORMATS for c in CHANNELS for k in SPEEDS_KMH)}
    results.sort(key=lambda r: order.get((r["format"], r["channel"], r["kmh"]), len(order)))
    (args.out / "curves.json").write_text(json.dumps(results, indent=1, default=float))
    (args.out / "curves.md").write_text(tables(results))
    plot(results, args.out / "curves.png")
    print(tables(results))


def plot(results: list[dict], path: Path) -> None:
    """BLER against SNR, one panel per format and channel: the receiver solid, the genie dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["format"], r["channel"]) for r in results})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), sharey=True, squeeze=False)
    for ax, (fmt, channel) in zip(axes[0], panels):
        for i, r in enumerate(x for x in results if (x["format"], x["channel"]) == (fmt, channel)):
            for receiver, style in (("estimated", "-"), ("genie", "--")):
                pts = [p for p in r[receiver]["points"] if p["bler"] > 0]
                ax.semilogy([p["snr_db"] for p in pts], [p["bler"] for p in pts], style, color=f"C{i}", marker=".",
                            label=f"{r['kmh']} km/h" if receiver == "estimated" else None)
        ax.set_title(f"{fmt}, {channel}", fontsize=9)
        ax.set_xlabel("SNR per RE (dB)")
        ax.set_ylim(1e-3, 1.1)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("BLER (solid: receiver, dashed: genie)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v: float | None) -> str:
    return "none" if v is None else f"{v:.1f}"


def tables(results: list[dict]) -> str:
    lines = ["| format | channel | km/h | SNR at 10 % BLER, receiver (dB) | genie (dB) | gap (dB) |",
             "|---|---|---|---|---|---|"]
    for r in results:
        est, gen = r["estimated"]["snr_10pct_db"], r["genie"]["snr_10pct_db"]
        gap = None if est is None or gen is None else est - gen
        lines.append(f"| {r['format']} | {r['channel']} | {r['kmh']} | {_fmt(est)} | {_fmt(gen)} | {_fmt(gap)} |")
    lines += ["", "| format | channel | BLER at 24 dB, 280 km/h, receiver | genie |", "|---|---|---|---|"]
    for r in results:
        if "bler_24db" in r["estimated"]:
            e, g = r["estimated"]["bler_24db"], r["genie"]["bler_24db"]
            lines.append(f"| {r['format']} | {r['channel']} | {e['bler']:.3f} ({e['frame_errors']}/{e['frames']}) | "
                         f"{g['bler']:.3f} ({g['frame_errors']}/{g['frames']}) |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
