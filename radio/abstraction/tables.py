"""BLER tables of our own IQ chain and their interpolation: the decoding step of the PHY abstraction.

A table is one BLER-vs-SNR curve of `hil link pscch|pssch ... --table PATH` over AWGN with the real
receiver (DMRS channel estimation). The file is a CSV preceded by `# key=value` lines naming the format
(experiment, mcs, transmission_format, n_prb, tbs, channel, receiver, seed, frames, ...), then the rows
snr_db, frames, errors, bler. The SNR axis is the Es/N0 of a PSSCH resource element, `hil link`'s axis
(the PSCCH table includes the PSCCH's 3 dB boost on that axis). A PSSCH row counts only the frames whose
SCI was decoded (`conditioning=sci_decoded`): the system level decides the PSCCH with its own table.

Interpolation, in three steps (each a named choice, checked in tests/radio/abstraction):
- A measured curve is made monotone (running minimum over increasing SNR) and read as SNR(log10 BLER)
  on a fixed grid of BLER levels, every 0.01 decade from 10^0 to 10^-8. Below the lowest measured BLER the curve continues
  with the slope (dB per decade) of its last measured segment: turbo waterfalls steepen, so this errs
  on the pessimistic side. Above 10^-8 of that extrapolation the BLER is 0; below the curve's first
  point it is 1. A curve still at BLER >= 0.9 at its highest SNR is a format that never decodes
  (MCS 20 of format 0, at every size: TBS and CRCs exceed the bits sent once the guard symbol is
  punctured): BLER 1 at every SNR.
- Between PRB counts: the SNR at each BLER level is linear in log(N_PRB) between the two nearest
  tables of the same (MCS, format) (the code rate of one MCS is nearly the same at every size, and the
  threshold moves with the block length, roughly logarithmically); outside the tables' sizes it is
  extrapolated from the two end tables, at most a factor 2 beyond them.
- BLER(SNR) is linear in log10 BLER between the grid's levels (np.interp on the SNR axis).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numba import njit

TABLE_DIR = Path(__file__).resolve().parent.parent / "data" / "bler"
# BLER levels of the SNR(log BLER) representation: every 0.01 decade from 1 down to 1e-8 (a measured
# point comes back within 3 % of its BLER through the two interpolations, 0.01 decade = 2.3 %).
LOG_BLER_LEVELS = np.round(np.arange(0.0, -8.0001, -0.01), 6)
# How far outside the tables' PRB counts the size interpolation extrapolates (a factor in N_PRB).
PRB_EXTRAPOLATION_FACTOR = 2.0
# A curve that stays at or above this BLER at its highest SNR counts as never decoding.
UNDECODABLE_BLER = 0.9
MAX_PSSCH_PRB = 100
HEADER_FIELDS = ("experiment", "mcs", "transmission_format", "n_prb", "tbs", "channel", "receiver", "seed", "frames")


class MissingTableError(LookupError):
    """No BLER table for a requested key; the message names the key and the command that makes one."""


@dataclass(frozen=True)
class BlerTable:
    """One measured BLER curve and its format (the `# key=value` header of its file)."""

    meta: dict
    snr_db: np.ndarray
    frames: np.ndarray
    errors: np.ndarray

    @property
    def bler(self) -> np.ndarray:
        return np.where(self.frames > 0, self.errors / np.maximum(self.frames, 1), np.nan)

    @property
    def key(self) -> tuple:
        m = self.meta
        if m["experiment"] == "pscch":
            return ("pscch",)
        return ("pssch", int(m["mcs"]), int(m["transmission_format"]), int(m["n_prb"]))

    def snr_at_levels(self) -> np.ndarray:
        """SNR (dB) at each of LOG_BLER_LEVELS, from the monotone curve (module docstring)."""
        keep = self.frames > 0
        snr = self.snr_db[keep]
        if snr.size < 2:
            raise ValueError(f"BLER table {self.key} needs at least two points with frames")
        bler = np.minimum.accumulate(self.bler[keep])
        if bler[-1] >= UNDECODABLE_BLER:
            # Never decodes at any SNR measured (e.g. a code rate above 1 after the guard symbol's
            # puncturing): BLER 1 everywhere.
            return np.full(LOG_BLER_LEVELS.size, np.inf)
        with_errors = bler > 0
        if np.count_nonzero(with_errors) < 2 or bler[0] < 0.5:
            raise ValueError(f"BLER table {self.key} must start near BLER 1 and have two points with errors, "
                             f"got BLER {np.round(bler, 4).tolist()}")
        snr, level = snr[with_errors], np.log10(bler[with_errors])
        # Strictly decreasing levels: of points with the same BLER keep the first (lowest SNR).
        first = np.concatenate([[True], np.diff(level) < 0])
        snr, level = snr[first], level[first]
        if level.size < 2:
            raise ValueError(f"BLER table {self.key} has a single distinct BLER")
        out = np.interp(-LOG_BLER_LEVELS, -level, snr)  # np.interp wants increasing abscissae
        slope_db_per_decade = (snr[-1] - snr[-2]) / (level[-2] - level[-1])
        beyond = LOG_BLER_LEVELS < level[-1]
        out[beyond] = snr[-1] + (level[-1] - LOG_BLER_LEVELS[beyond]) * slope_db_per_decade
        # Above the curve's start (BLER 1 at its first point) the levels > level[0] map to its first SNR.
        return out


def write_table(path: Path, meta: dict, rows: list[dict]) -> None:
    """Write a table file: `# key=value` header lines, then snr_db, frames, errors, bler."""
    missing = [f for f in HEADER_FIELDS if f not in meta]
    if missing:
        raise ValueError(f"table header lacks {missing}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as handle:
        for key, value in meta.items():
            handle.write(f"# {key}={value}\n")
        writer = csv.writer(handle)
        writer.writerow(["snr_db", "frames", "errors", "bler"])
        for r in rows:
            bler = r["errors"] / r["frames"] if r["frames"] else math.nan
            writer.writerow([f"{r['snr_db']:g}", r["frames"], r["errors"], f"{bler:.6g}"])
    tmp.replace(path)  # an interrupted write never leaves half a table


def read_table(path: Path) -> BlerTable:
    """Load one table file; ValueError naming the file if it is not one."""
    meta: dict = {}
    rows: list[list[str]] = []
    try:
        with Path(path).open() as handle:
            for line in handle:
                if line.startswith("#"):
                    key, _, value = line[1:].strip().partition("=")
                    meta[key.strip()] = value.strip()
                elif line.strip():
                    rows.append(line.strip().split(","))
    except OSError as error:
        raise ValueError(f"cannot read BLER table {path}: {error}") from None
    missing = [f for f in HEADER_FIELDS if f not in meta]
    if missing or not rows or rows[0] != ["snr_db", "frames", "errors", "bler"]:
        raise ValueError(f"{path} is not a BLER table (header fields missing: {missing}, columns: {rows[:1]})")
    try:
        data = np.array([[float(v) for v in r[:3]] for r in rows[1:]], dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise ValueError(f"{path}: a row is not numbers") from None
    order = np.argsort(data[:, 0])
    data = data[order]
    return BlerTable(meta, data[:, 0], data[:, 1].astype(np.int64), data[:, 2].astype(np.int64))


def table_filename(experiment: str, mcs: int = 0, transmission_format: int = 0, n_prb: int = 0) -> str:
    if experiment == "pscch":
        return "pscch.csv"
    return f"pssch_f{transmission_format}_mcs{mcs:02d}_prb{n_prb:02d}.csv"


def make_command(experiment: str, mcs: int = 0, transmission_format: int = 0, n_prb: int = 24) -> str:
    """The `hil link` command that writes the table of a key: one subchannel of N_PRB + 2 RB, AWGN, the
    real receiver, 0.1 dB steps from 0.5 dB below the Shannon bound of the format (what
    benchmarks/make_bler_tables.py runs after its coarse pass)."""
    table = TABLE_DIR.relative_to(TABLE_DIR.parents[2]) / table_filename(experiment, mcs, transmission_format, n_prb)
    if experiment == "pssch":
        from radio.linklevel import LinkConfig, shannon_snr_db, spectral_efficiency
        from radio.sidelink.pool import SubchannelConfig

        pool = SubchannelConfig(n_subchannels=1, subchannel_size_rb=n_prb + 2)
        start = math.floor(2 * shannon_snr_db(spectral_efficiency(
            LinkConfig(mcs=mcs, transmission_format=transmission_format, pool=pool))) - 1) / 2
        what = f"pssch --mcs {mcs} --transmission-format {transmission_format} --snr-db={start:g}:{start + 8:g}:0.1"
    else:
        what = "pscch --snr-db=-14:0:0.5"
    return (f"hil link {what} --pool-subchannels 1 --subchannel-size {n_prb + 2} --min-errors 100 "
            f"--max-frames 1500 --min-bler 0.003 --workers 1 --table {table}")


class TableSet:
    """Every table of a directory, indexed by key, with the interpolated curves cached per request."""

    def __init__(self, directory: Path = TABLE_DIR) -> None:
        self.directory = Path(directory)
        self.tables: dict[tuple, BlerTable] = {}
        for path in sorted(self.directory.glob("*.csv")):
            table = read_table(path)
            if table.meta.get("complete", "true") == "true":  # a run still writing (or interrupted) is no table yet
                self.tables[table.key] = table
        self._levels: dict[tuple, np.ndarray] = {}

    def sizes(self, mcs: int, transmission_format: int) -> list[int]:
        return sorted(k[3] for k in self.tables if k[0] == "pssch" and k[1] == mcs and k[2] == transmission_format)

    def _table_levels(self, key: tuple) -> np.ndarray:
        if key not in self._levels:
            self._levels[key] = self.tables[key].snr_at_levels()
        return self._levels[key]

    def pssch_levels(self, mcs: int, n_prb: int, transmission_format: int) -> np.ndarray:
        """SNR at each BLER level for (MCS, format) at N_PRB, interpolated in log N_PRB (module docstring)."""
        key = ("pssch", int(mcs), int(transmission_format), int(n_prb))
        cached = self._levels.get(key)
        if cached is not None:
            return cached
        if not 1 <= key[3] <= MAX_PSSCH_PRB:
            raise ValueError(f"n_prb must be 1..{MAX_PSSCH_PRB} (a PSSCH in one 100-RB carrier), got {n_prb}")
        sizes = self.sizes(key[1], key[2])
        n = key[3]
        if not sizes or (len(sizes) == 1 and n != sizes[0]):
            raise MissingTableError(
                f"no PSSCH BLER table for MCS {mcs}, transmission format {transmission_format}"
                + (f" at {n} PRB (tables at {sizes} PRB)" if sizes else "")
                + f" in {self.directory}; make it with: {make_command('pssch', key[1], key[2], n)}")
        if not sizes[0] / PRB_EXTRAPOLATION_FACTOR <= n <= sizes[-1] * PRB_EXTRAPOLATION_FACTOR:
            raise MissingTableError(
                f"{n} PRB is more than a factor {PRB_EXTRAPOLATION_FACTOR:g} outside the PSSCH BLER tables of MCS {mcs}, "
                f"format {transmission_format} ({sizes} PRB); make it with: {make_command('pssch', key[1], key[2], n)}")
        if n in sizes:
            levels = self._table_levels(key)
        else:
            i = int(np.clip(np.searchsorted(sizes, n), 1, len(sizes) - 1))
            lo, hi = sizes[i - 1], sizes[i]
            w = (math.log(n) - math.log(lo)) / (math.log(hi) - math.log(lo))
            a = self._table_levels(key[:3] + (lo,))
            b = self._table_levels(key[:3] + (hi,))
            with np.errstate(invalid="ignore"):
                levels = np.where(np.isinf(a) | np.isinf(b), np.inf, (1 - w) * a + w * b)
            # Keep SNR non-decreasing as BLER falls (extrapolated curves could cross).
            levels = np.maximum.accumulate(levels)
        self._levels[key] = levels
        return levels

    def pscch_levels(self) -> np.ndarray:
        if ("pscch",) not in self.tables:
            raise MissingTableError(f"no PSCCH BLER table in {self.directory}; make it with: {make_command('pscch')}")
        return self._table_levels(("pscch",))


def bler_from_levels(levels: np.ndarray, effective_sinr_db) -> np.ndarray:
    """BLER at effective SINRs (dB) from a curve's SNR at LOG_BLER_LEVELS (bler_at, for each)."""
    x = np.asarray(effective_sinr_db, dtype=np.float64)
    return _blers(np.asarray(levels, np.float64), x.ravel()).reshape(x.shape)


@njit(cache=True, nogil=True)
def bler_at(levels, x):
    """BLER at one effective SINR x (dB) from a curve's SNR at LOG_BLER_LEVELS: linear in log10 BLER
    between levels, 1 at or below the curve's first level (and for NaN), 0 beyond its last; 1
    everywhere for a format that never decodes (levels[0] infinite)."""
    if np.isinf(levels[0]) or not x > levels[0]:
        return 1.0
    if x > levels[-1]:
        return 0.0
    return 10.0 ** _interp_within(x, levels, LOG_BLER_LEVELS)


@njit(cache=True, nogil=True)
def _interp_within(x, xp, fp):
    """np.interp(x, xp, fp) for xp[0] < x <= xp[-1], to the bit (numpy's formula and its NaN-slope
    fallback), by a plain binary search: numba's np.interp allocates per call, and the dense road
    looks up ~10^6 SINRs a second."""
    if x == xp[-1]:
        return fp[-1]
    # The last lo with xp[lo] <= x, halving a window without branches (conditional moves: a branch
    # mispredicted at each of the ~10 steps would cost more than the rest of the lookup).
    lo, n = 0, xp.size
    while n > 1:
        half = n >> 1
        lo = lo + half if xp[lo + half] <= x else lo
        n -= half
    hi = lo + 1
    slope = (fp[hi] - fp[lo]) / (xp[hi] - xp[lo])
    y = slope * (x - xp[lo]) + fp[lo]
    if np.isnan(y):
        y = slope * (x - xp[hi]) + fp[hi]
        if np.isnan(y) and fp[lo] == fp[hi]:
            y = fp[lo]
    return y


@njit(cache=True, nogil=True)
def _blers(levels, x):
    out = np.empty(x.size)
    for n in range(x.size):
        out[n] = bler_at(levels, x[n])
    return out


@lru_cache(maxsize=None)
def default_tables() -> TableSet:
    """The shipped tables (radio/data/bler), loaded once."""
    return TableSet(TABLE_DIR)


def pssch_bler(mcs, n_prb, transmission_format, effective_sinr_db) -> np.ndarray | float:
    """PSSCH block error probability given a decoded SCI, at the effective SINR (dB, Es/N0 of a PSSCH RE).

    Any argument may be an array (broadcast together): many receptions in one call; receptions sharing
    (MCS, N_PRB, format) are evaluated by one np.interp. MissingTableError names a key without a table."""
    x = np.asarray(effective_sinr_db, dtype=np.float64)
    mcs_a, prb_a, fmt_a = (np.asarray(v) for v in (mcs, n_prb, transmission_format))
    tables = default_tables()
    if mcs_a.ndim == prb_a.ndim == fmt_a.ndim == 0:
        out = bler_from_levels(tables.pssch_levels(int(mcs_a), int(prb_a), int(fmt_a)), x)
        return float(out) if out.ndim == 0 else out
    mcs_b, prb_b, fmt_b, x_b = np.broadcast_arrays(mcs_a, prb_a, fmt_a, x)
    keys = np.stack([mcs_b.ravel(), prb_b.ravel(), fmt_b.ravel()], axis=1).astype(np.int64)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    out = np.empty(keys.shape[0])
    flat_x = x_b.ravel()
    for j, (m, n, f) in enumerate(unique):
        sel = inverse.ravel() == j
        out[sel] = bler_from_levels(tables.pssch_levels(int(m), int(n), int(f)), flat_x[sel])
    return out.reshape(x_b.shape)


def pscch_bler(effective_sinr_db) -> np.ndarray | float:
    """PSCCH (SCI format 1) block error probability at the effective SINR (dB, the PSSCH-RE axis)."""
    out = bler_from_levels(default_tables().pscch_levels(), effective_sinr_db)
    return float(out) if out.ndim == 0 else out


def write_link_table(path: Path, summary: dict, seed: int, max_frames: int, min_errors: int, points: list[dict],
                     complete: bool) -> None:
    """The table of a `hil link pscch|pssch` sweep (config_summary, its points as PointResult rows). PSSCH
    rows keep only the frames whose SCI was decoded, so the table is the PSSCH's BLER given its SCI."""
    experiment = summary["experiment"]
    pssch = experiment == "pssch"
    meta = {"experiment": experiment, "mcs": summary["mcs"] if pssch else "",
            "transmission_format": summary["transmission_format"] if pssch else "",
            "n_prb": summary["n_prb"] if pssch else 2, "tbs": summary["tbs"] if pssch else 32,
            "modulation": summary["modulation"] if pssch else "QPSK",
            "code_rate": f"{summary['code_rate']:.4f}" if pssch else f"{48 / 480:.4f}",
            "channel": summary["channel"], "speed_kmh": f"{summary['speed_mps'] * 3.6:g}",
            "receiver": summary["receiver"], "seed": seed, "frames": max_frames, "min_errors": min_errors,
            "snr_axis": "Es/N0 of a PSSCH RE (dB)",
            "conditioning": "sci_decoded" if pssch else "none", "complete": str(bool(complete)).lower()}
    rows = []
    for p in points:
        sci = p.get("sci_errors", 0) if pssch else 0
        rows.append({"snr_db": p["snr_db"], "frames": p["frames"] - sci, "errors": p["frame_errors"] - sci})
    write_table(Path(path), meta, rows)
