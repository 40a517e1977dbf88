"""Validation of the PHY abstraction against our IQ chain over fading (issue 11, "Validation").

The standard method (e.g. Brueninghaus et al. 2005; IEEE 802.16m EMD §E.2): run the IQ chain frame by
frame over a fading channel, and for every frame record its decode result and the effective SINR of its
true channel: the fading generator's channel at the PSSCH's (and PSCCH's) data resource elements
(radio.linklevel.genie_channel: per SC-FDMA symbol and subcarrier, the channel the genie receiver uses)
times the SNR, mapped to one SINR per SC-FDMA symbol (the MMSE equaliser's, sc_fdma_sinr) and by MIESM
over the symbols (radio.abstraction.mutual_information.pssch_effective_sinr_db). The abstraction's BLER at an SNR
is the mean over that SNR's frames of 1 - (1 - BLER_PSCCH(eff)) (1 - BLER_PSSCH(eff)) from the AWGN
tables, the measured one the fraction of frames lost; the two curves are compared at 10 % BLER.

Three granularities of the effective SINR are recorded, for the system level to choose from:
- "re": every data RE (9 symbols x 12 N_PRB), the reference;
- "rb": the mean channel power per RB and data symbol (what a per-RB SINR sees);
- "rb_subframe": the mean channel power per RB over the subframe (one SINR per RB per reception).
Inter-carrier interference (the channel's change within a symbol) is left out, as the system level
leaves it out: at 280 km/h it is ~-20 dB of the signal (f_d T_symbol = 0.02).

Each frame is one batch of one frame (radio.linklevel.run_batch with frames_per_batch = 1), so every
frame draws its own channel and the records are the same whatever the number of worker processes.
"""
from __future__ import annotations

import csv
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from radio.abstraction.mutual_information import effective_sinr_db, pscch_effective_sinr_db, pssch_effective_sinr_db
from radio.abstraction.tables import pscch_bler, pssch_bler
from radio.linklevel import LinkConfig, genie_channel, pssch_format_of, run_batch
from radio.numerology import DATA_SYMBOLS, NUMEROLOGY_20MHZ, SUBCARRIERS_PER_RB
from radio.sidelink.pool import SubchannelConfig
from radio.sidelink.pscch import PSCCH_SUBCARRIERS

GRANULARITIES = ("re", "rb", "rb_subframe")
# MIESM calibration factors recorded per frame, for the fit of MIESM_BETA (fit_beta).
BETAS = (0.5, 0.7, 1.0, 1.4, 2.0)
TARGET_BLER = 0.1

# The shipped validation curves (benchmarks/make_validation_curves.py): MCS 7 QPSK, MCS 14 16QAM and
# MCS 21 format 1 64QAM on the paper's 24-PRB subchannel, EVA, Clarke's spectrum at 5.9 GHz.
CURVE_FORMATS = {(7, 0): 2.0, (14, 0): 8.0, (21, 1): 12.0}  # (MCS, format): the first SNR of the grid (dB)
CURVE_SPEEDS_KMH = (3, 60, 140, 280)
CURVE_N_PRB = 24
CURVE_POINTS = 11
CURVE_SEED = 11


def curve_name(mcs: int, fmt: int, kmh: float) -> str:
    return f"eva_mcs{mcs:02d}_f{fmt}_{kmh:03.0f}kmh"


def curve_snrs(mcs: int, fmt: int, kmh: float) -> list[float]:
    """1 dB steps from the format's first SNR (2 dB later at 280 km/h, whose curves lie to the right)."""
    first = CURVE_FORMATS[(mcs, fmt)] + (2.0 if kmh >= 280 else 0.0)
    return [first + i for i in range(CURVE_POINTS)]


def curve_config(mcs: int, fmt: int, kmh: float) -> LinkConfig:
    return LinkConfig(experiment="pssch", mcs=mcs, transmission_format=fmt, channel="eva", speed_mps=kmh / 3.6,
                      pool=SubchannelConfig(n_subchannels=1, subchannel_size_rb=CURVE_N_PRB + 2), receiver="estimated")


def _channel_power(h: np.ndarray, first_subcarrier: int, n_subcarriers: int) -> dict[str, np.ndarray]:
    """|H|^2 at the data REs of an allocation, at the granularities of GRANULARITIES."""
    rows = list(DATA_SYMBOLS)
    power = np.abs(h[rows, first_subcarrier:first_subcarrier + n_subcarriers]) ** 2  # (9, K)
    per_rb = power.reshape(len(rows), -1, SUBCARRIERS_PER_RB).mean(axis=2)  # (9, N_RB)
    return {"re": power, "rb": per_rb, "rb_subframe": per_rb.mean(axis=0)}


def _frame_worker(config: LinkConfig, snr_db: float, seed: int, point: int, batches: range) -> list[dict]:
    """Records of frames (point, b) for b in batches: decode results and effective SINRs."""
    fmt = pssch_format_of(config)
    pool = config.pool
    pssch_first = pool.pssch_first_prb(0, config.n_subchannels) * SUBCARRIERS_PER_RB
    pscch_first = pool.pscch_first_prb(0) * SUBCARRIERS_PER_RB
    snr = 10 ** (snr_db / 10)
    records = []
    for b in batches:
        seen: dict = {}
        run_batch(config, snr_db, seed, point, b, observe=lambda **kw: seen.update(kw))
        h = genie_channel(seen["channel"], NUMEROLOGY_20MHZ, seen["start_sample"])
        record = {"snr_db": snr_db, "point": point, "batch": b, "sci_ok": int(seen["sci_ok"]), "ok": int(seen["ok"])}
        pssch_power = _channel_power(h, pssch_first, fmt.n_subcarriers)
        for name, power in pssch_power.items():
            for beta in BETAS:
                record[f"pssch_{name}_b{beta:g}_db"] = float(
                    pssch_effective_sinr_db(snr * power, fmt.modulation_order, power.ndim == 2, beta))
        # For comparison: MIESM over every RE, as if the PSSCH were OFDM (no DFT spreading).
        record["pssch_ofdm_re_db"] = float(effective_sinr_db(snr * pssch_power["re"], fmt.modulation_order, axis=None))
        for name, power in _channel_power(h, pscch_first, PSCCH_SUBCARRIERS).items():
            record[f"pscch_{name}_db"] = float(pscch_effective_sinr_db(snr * power, power.ndim == 2))
        records.append(record)
    return records


def record_frames(config: LinkConfig, snrs_db, frames: int, seed: int = 1, workers: int = 1) -> list[dict]:
    """Per-frame records at every SNR point (frames each), in (point, batch) order."""
    if config.experiment != "pssch" or config.cfo_hz or config.delay_samples:
        raise ValueError("the validation records PSSCH frames without CFO or delay")
    config = replace(config, frames_per_batch=1)
    chunk = max(1, math.ceil(frames / (4 * workers)))
    jobs = [(config, float(s), seed, p, range(b, min(b + chunk, frames)))
            for p, s in enumerate(snrs_db) for b in range(0, frames, chunk)]
    if workers <= 1:
        parts = [_frame_worker(*job) for job in jobs]
    else:
        with ProcessPoolExecutor(workers) as executor:
            parts = list(executor.map(_frame_worker, *zip(*jobs)))
    return [r for part in parts for r in part]


def predicted_loss(records: list[dict], mcs: int, n_prb: int, transmission_format: int,
                   granularity: str = "re", beta: float = 1.0) -> np.ndarray:
    """Per-frame loss probability the abstraction predicts: 1 - (1 - PSCCH BLER)(1 - PSSCH BLER), the
    PSSCH's effective SINR with the MIESM factor beta (one of BETAS)."""
    if granularity not in GRANULARITIES:
        raise ValueError(f"granularity must be one of {GRANULARITIES}, got {granularity!r}")
    if beta not in BETAS:
        raise ValueError(f"beta must be one of the recorded {BETAS}, got {beta!r}")
    pssch = np.array([r[f"pssch_{granularity}_b{beta:g}_db"] for r in records])
    pscch = np.array([r[f"pscch_{granularity}_db"] for r in records])
    return 1 - (1 - pscch_bler(pscch)) * (1 - pssch_bler(mcs, n_prb, transmission_format, pssch))


def curves(records: list[dict], predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(SNR, measured BLER, predicted BLER) per SNR point."""
    snr = np.array([r["snr_db"] for r in records])
    lost = np.array([1 - r["ok"] for r in records], dtype=np.float64)
    points = np.unique(snr)
    return (points, np.array([lost[snr == s].mean() for s in points]),
            np.array([predicted[snr == s].mean() for s in points]))


def snr_at_bler(snr_db, bler, target: float = TARGET_BLER) -> float:
    """SNR where a curve first crosses `target` downwards, log-linear between the bracketing points
    (NaN if it never does)."""
    floor = 1e-4
    for i in range(len(snr_db) - 1):
        a, b = bler[i], bler[i + 1]
        if a >= target > b:
            la, lb = math.log10(max(a, floor)), math.log10(max(b, floor))
            return float(snr_db[i] + (math.log10(target) - la) / (lb - la) * (snr_db[i + 1] - snr_db[i]))
    return math.nan


def write_records(path: Path, meta: dict, records: list[dict]) -> None:
    """Records as a CSV preceded by `# key=value` lines (the curve's configuration)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        for key, value in meta.items():
            handle.write(f"# {key}={value}\n")
        writer = csv.DictWriter(handle, fieldnames=list(records[0]))
        writer.writeheader()
        for r in records:
            writer.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})


def read_records(path: Path) -> tuple[dict, list[dict]]:
    meta, lines = {}, []
    with Path(path).open() as handle:
        for line in handle:
            if line.startswith("#"):
                key, _, value = line[1:].strip().partition("=")
                meta[key.strip()] = value.strip()
            else:
                lines.append(line)
    records = [{k: (float(v) if "." in v or "e" in v else int(v)) for k, v in row.items()}
               for row in csv.DictReader(lines)]
    return meta, records
