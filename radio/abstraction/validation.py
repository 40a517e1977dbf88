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
Inter-carrier interference (the channel's change within a symbol) is added as noise of
radio.abstraction.doppler.ici_power_fraction times the symbol's mean channel power over the
allocation (-23.7 dB at 140 km/h: 2 dB for 64QAM near 21 dB).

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

from radio.abstraction.doppler import estimation_error_fraction, ici_power_fraction
from radio.abstraction.mutual_information import effective_sinr_db, pscch_effective_sinr_db, pssch_effective_sinr_db
from radio.abstraction.tables import pscch_bler, pssch_bler
from radio.channel.fading import doppler_hz
from radio.linklevel import CARRIER_HZ, LinkConfig, genie_channel, leave_ctrl_c_to_the_parent, pssch_format_of, run_batch
from radio.numerology import DATA_SYMBOLS, NUMEROLOGY_20MHZ, SUBCARRIERS_PER_RB
from radio.sidelink.pool import SubchannelConfig
from radio.sidelink.pscch import PSCCH_SUBCARRIERS

GRANULARITIES = ("re", "rb", "rb_subframe")
# Coefficients of the Doppler-dependent estimation error recorded per frame, for its fit
# (radio.abstraction.doppler.ESTIMATION_ERROR_COEFFICIENT).
COEFFICIENTS = (0.0, 1.0, 2.0, 3.0, 4.0)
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
    fd = doppler_hz(config.speed_mps, CARRIER_HZ)
    ici = float(ici_power_fraction(fd, config.doppler_spectrum))
    q = fmt.modulation_order

    def sinr(power: np.ndarray, coefficient: float = 0.0, with_ici: bool = True) -> np.ndarray:
        # ICI and estimation error: fractions of the wanted signal's mean power over the allocation.
        extra = (ici if with_ici else 0.0) + float(estimation_error_fraction(fd, coefficient))
        return snr * power / (1.0 + snr * extra * power.mean(axis=-1, keepdims=True))

    records = []
    for b in batches:
        seen: dict = {}
        run_batch(config, snr_db, seed, point, b, observe=lambda **kw: seen.update(kw))
        h = genie_channel(seen["channel"], NUMEROLOGY_20MHZ, seen["start_sample"])
        record = {"snr_db": snr_db, "point": point, "batch": b, "sci_ok": int(seen["sci_ok"]), "ok": int(seen["ok"])}
        pssch_power = _channel_power(h, pssch_first, fmt.n_subcarriers)
        pscch_power = _channel_power(h, pscch_first, PSCCH_SUBCARRIERS)
        for c in COEFFICIENTS:
            for name, power in pssch_power.items():
                record[f"pssch_{name}_c{c:g}_db"] = pssch_effective_sinr_db(sinr(power, c), q, power.ndim == 2)
            record[f"pscch_re_c{c:g}_db"] = pscch_effective_sinr_db(sinr(pscch_power["re"], c), True)
        # For comparison: MIESM beta 0.5, no ICI, and MIESM over every RE as if the PSSCH were OFDM.
        record["pssch_re_beta0.5_db"] = pssch_effective_sinr_db(sinr(pssch_power["re"]), q, True, 0.5)
        record["pssch_re_no_ici_db"] = pssch_effective_sinr_db(sinr(pssch_power["re"], 0.0, False), q, True)
        record["pssch_ofdm_re_db"] = effective_sinr_db(sinr(pssch_power["re"]), q, axis=None)
        records.append({k: (round(float(v), 3) if k.endswith("_db") else v) for k, v in record.items()})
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
        with ProcessPoolExecutor(workers, initializer=leave_ctrl_c_to_the_parent) as executor:
            parts = list(executor.map(_frame_worker, *zip(*jobs)))
    return [r for part in parts for r in part]


def predicted_loss(records: list[dict], mcs: int, n_prb: int, transmission_format: int,
                   granularity: str = "re", coefficient: float = 0.0) -> np.ndarray:
    """Per-frame loss probability the abstraction predicts: 1 - (1 - PSCCH BLER)(1 - PSSCH BLER), with
    the estimation-error coefficient (one of COEFFICIENTS) and the PSSCH SINRs at a granularity."""
    if granularity not in GRANULARITIES:
        raise ValueError(f"granularity must be one of {GRANULARITIES}, got {granularity!r}")
    if coefficient not in COEFFICIENTS:
        raise ValueError(f"coefficient must be one of the recorded {COEFFICIENTS}, got {coefficient!r}")
    pssch = np.array([r[f"pssch_{granularity}_c{coefficient:g}_db"] for r in records])
    pscch = np.array([r[f"pscch_re_c{coefficient:g}_db"] for r in records])
    return loss_from(records, mcs, n_prb, transmission_format, pssch, pscch)


def loss_from(records, mcs, n_prb, transmission_format, pssch_db, pscch_db) -> np.ndarray:
    return 1 - (1 - pscch_bler(np.asarray(pscch_db))) * (1 - pssch_bler(mcs, n_prb, transmission_format,
                                                                          np.asarray(pssch_db)))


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
            writer.writerow({k: (f"{v:.3f}" if isinstance(v, float) else v) for k, v in r.items()})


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


FIT_SPEEDS_KMH = (3, 60, 140)  # the coefficient's fit; 280 km/h is left out of it, a check


def load_curve(mcs: int, fmt: int, kmh: float, directory: Path | None = None) -> tuple[dict, list[dict]]:
    directory = directory or Path(__file__).resolve().parent.parent / "data" / "abstraction_validation"
    return read_records(directory / f"{curve_name(mcs, fmt, kmh)}.csv")


def curve_error_db(meta: dict, records: list[dict], granularity: str = "re", coefficient: float = 0.0) -> float:
    """Measured minus predicted SNR of 10 % BLER (positive: the abstraction is optimistic)."""
    mcs, fmt, n_prb = int(meta["mcs"]), int(meta["transmission_format"]), int(meta["n_prb"])
    snr, measured, predicted = curves(records, predicted_loss(records, mcs, n_prb, fmt, granularity, coefficient))
    return snr_at_bler(snr, measured) - snr_at_bler(snr, predicted)


def fit_estimation_coefficient(directory: Path | None = None) -> tuple[float, dict]:
    """The recorded coefficient that minimises the sum of squared 10 %-BLER errors over the curves at
    FIT_SPEEDS_KMH (granularity "re"), and that sum for each coefficient."""
    loaded = [load_curve(m, f, v, directory) for (m, f) in CURVE_FORMATS for v in FIT_SPEEDS_KMH]
    cost = {c: sum(curve_error_db(meta, rec, "re", c) ** 2 for meta, rec in loaded) for c in COEFFICIENTS}
    return min(cost, key=cost.get), cost
