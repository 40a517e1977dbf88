"""Regenerate the PHY abstraction's BLER tables (radio/data/bler) with our own IQ chain, `hil link --table`.

Every table: AWGN, the real receiver (DMRS channel estimation), one subchannel of N_PRB + 2 RB (the PSSCH
takes N_PRB of it, the PSCCH the other 2). A PSSCH table takes two passes of `hil link`: a coarse one
(0.5 dB steps from just below the Shannon bound of the format's spectral efficiency, 20 errors or 300
frames a point, until a point falls below BLER 0.01) finds the waterfall, which is ~0.5 dB wide in
AWGN; the fine one (0.1 dB steps across it, from 0.5 dB before the last coarse point where every frame failed
to 1 dB past the first below 0.01) writes the table, each point ending after 100 frame errors or 1500 frames (a 10 % point: ~1000
frames, a relative standard error of ~10 %, a few hundredths of a dB on these slopes), until a point
falls below BLER 0.003. The PSCCH's curve spans ~5 dB: one pass in 0.5 dB steps. Jobs run in priority order (the PSCCH, the scenarios' formats, the
validation MCS, then the rest of the grid) and the script is resumable: a table whose file says
`complete=true` is skipped, so an interrupted run continues where it stopped.

    python benchmarks/make_bler_tables.py [--subset scenarios|all] [--workers 1] [--dry-run] [--reverse]
        [--holdout]  (the held-out 15-PRB curves of the size-interpolation test, into radio/data/bler_holdout)

The grid: Rel-14 format 0 MCS 0..20 (QPSK, 16QAM) and Rel-15 format 1 MCS 21..28 (64QAM) at 4, 10, 24 and
50 PRB (the pool's sizes: the paper's 26-RB subchannel gives 24 PRB, two of them 50).
"""
from __future__ import annotations

import argparse
import csv
import math
import subprocess
import sys
import time
from pathlib import Path

from radio.abstraction.tables import TABLE_DIR, table_filename
from radio.linklevel import LinkConfig, shannon_snr_db, spectral_efficiency
from radio.sidelink.pool import SubchannelConfig

SIZES_PRB = (24, 50, 10, 4)
SCENARIO_FORMATS = ((7, 0), (9, 0), (10, 0), (20, 0), (21, 1), (5, 0))  # scenarios/*.toml
VALIDATION_FORMATS = ((7, 0), (14, 0), (21, 1))  # tests/radio/abstraction: QPSK, 16QAM, 64QAM
ALL_FORMATS = tuple((m, 0) for m in range(21)) + tuple((m, 1) for m in range(21, 29))
HOLDOUT_PRB = 15
HOLDOUT_DIR = TABLE_DIR.parent / "bler_holdout"
STEP_DB, FINE_STEP_DB = 0.5, 0.1
SPAN_DB = 14.0
MIN_ERRORS, MAX_FRAMES, MIN_BLER = 100, 1500, 0.003
COARSE_MIN_ERRORS, COARSE_MAX_FRAMES, COARSE_MIN_BLER = 20, 300, 0.01
BUSY_S = 300  # an incomplete table written this recently belongs to a run still going


def jobs(subset: str, holdout: bool) -> list[tuple[str, int, int, int, Path]]:
    """(experiment, mcs, format, n_prb, path) in priority order, without repeats."""
    out = [("pscch", 0, 0, 24, TABLE_DIR / table_filename("pscch"))]
    if holdout:
        out += [("pssch", m, f, HOLDOUT_PRB, HOLDOUT_DIR / table_filename("pssch", m, f, HOLDOUT_PRB))
                for m, f in VALIDATION_FORMATS]
    order = [(m, f, n) for n in (24, 50) for m, f in SCENARIO_FORMATS + VALIDATION_FORMATS]
    order += [(m, f, n) for n in (10, 4) for m, f in VALIDATION_FORMATS + SCENARIO_FORMATS]
    if subset == "all":
        order += [(m, f, n) for n in SIZES_PRB for m, f in ALL_FORMATS]
    seen = set()
    for m, f, n in order:
        if (m, f, n) not in seen:
            seen.add((m, f, n))
            out.append(("pssch", m, f, n, TABLE_DIR / table_filename("pssch", m, f, n)))
    return out


def complete(path: Path) -> bool:
    return path.exists() and "# complete=true" in path.read_text()


def snr_range(experiment: str, mcs: int, fmt: int, n_prb: int) -> str:
    """START:STOP:STEP from 0.5 dB below the Shannon bound of the format (BLER 1 there for any real code)."""
    if experiment == "pscch":
        return "-14:0:0.5"
    pool = SubchannelConfig(n_subchannels=1, subchannel_size_rb=n_prb + 2)
    bound = shannon_snr_db(spectral_efficiency(LinkConfig(mcs=mcs, transmission_format=fmt, pool=pool)))
    start = math.floor((bound - 0.5) / STEP_DB) * STEP_DB
    return f"{start:g}:{start + SPAN_DB:g}:{STEP_DB:g}"


def command(experiment: str, mcs: int, fmt: int, n_prb: int, path: Path, workers: int, snrs: str,
            coarse: bool = False) -> list[str]:
    """The `hil link` run: the coarse pass (no table) or the table's pass."""
    errors, frames, floor = ((COARSE_MIN_ERRORS, COARSE_MAX_FRAMES, COARSE_MIN_BLER) if coarse
                             else (MIN_ERRORS, MAX_FRAMES, MIN_BLER))
    out = Path("out/bler_tables") / path.stem / ("coarse" if coarse else "")
    args = [experiment, f"--snr-db={snrs}", "--pool-subchannels", "1",
            "--subchannel-size", str(n_prb + 2), "--channel", "awgn", "--receiver", "estimated", "--seed", "1",
            "--min-errors", str(errors), "--max-frames", str(frames), "--min-bler", str(floor),
            "--workers", str(workers), "--out", str(out)] + ([] if coarse else ["--table", str(path)])
    if experiment == "pssch":
        args[1:1] = ["--mcs", str(mcs), "--transmission-format", str(fmt)]
    return [sys.executable, "-m", "hil.cli", "link", *args]


def waterfall(coarse_csv: Path) -> str:
    """The fine pass's START:STOP:STEP: from 0.5 dB before the last coarse point where every frame
    failed (a point of 40 frames at BLER 0.93 can be 0.83 in the fine pass) to 1 dB past the first
    below 0.01."""
    with coarse_csv.open() as handle:
        points = [(float(r["snr_db"]), float(r["bler"])) for r in csv.DictReader(handle)]
    # Half a coarse step earlier still: 20 failures in 20 frames is a BLER of 0.9 or so.
    start = max((s for s, b in points if b >= 1.0), default=points[0][0]) - STEP_DB
    stop = min((s for s, b in points if b < COARSE_MIN_BLER and s > start), default=points[-1][0] + STEP_DB)
    # 1 dB more: short blocks' waterfalls are wider than the coarse pass sees; the fine pass ends
    # after its first point below MIN_BLER anyway.
    return f"{start:g}:{stop + 1:g}:{FINE_STEP_DB:g}"


def run(name: str, cmd: list[str]) -> int:
    print(f"{name}: {' '.join(cmd[1:])}", flush=True)
    result = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if result.returncode:
        print(f"{name}: hil link failed with exit code {result.returncode}:\n{result.stderr[-2000:]}", file=sys.stderr)
    return result.returncode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subset", choices=("scenarios", "all"), default="all")
    parser.add_argument("--holdout", action="store_true", help="also the held-out 15-PRB validation curves")
    parser.add_argument("--workers", type=int, default=1, help="processes per hil link run")
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    parser.add_argument("--reverse", action="store_true",
                        help="take the jobs from the end (a second run alongside the first one)")
    args = parser.parse_args()
    todo = jobs(args.subset, args.holdout)
    if args.reverse:
        todo = todo[::-1]
    for i, (experiment, mcs, fmt, n_prb, path) in enumerate(todo, 1):
        name = f"[{i}/{len(todo)}] {path.name}"
        if complete(path):
            print(f"{name}: complete, skipped", flush=True)
            continue
        if path.exists() and time.time() - path.stat().st_mtime < BUSY_S:
            print(f"{name}: being written by another run, skipped", flush=True)
            continue
        coarse_range = snr_range(experiment, mcs, fmt, n_prb)
        if args.dry_run:
            print(f"{name}: coarse {coarse_range}, then the fine pass over its waterfall", flush=True)
            continue
        started = time.monotonic()
        if experiment == "pscch":
            code = run(name, command(experiment, mcs, fmt, n_prb, path, args.workers, coarse_range))
        else:
            coarse = command(experiment, mcs, fmt, n_prb, path, args.workers, coarse_range, coarse=True)
            code = run(name + " (coarse)", coarse) or run(name, command(
                experiment, mcs, fmt, n_prb, path, args.workers, waterfall(Path(coarse[-1]) / "pssch.csv")))
        if code:
            return code
        print(f"{name}: done in {time.monotonic() - started:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
