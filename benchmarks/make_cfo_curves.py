"""The IQ receiver's curves with a carrier frequency offset, for radio/abstraction/cfo.py.

AWGN (`awgn`): the PSCCH, MCS 5 QPSK with 190 B on 18 PRB (the levels scenario's format: five 20-RB
subchannels) and MCS 14 16QAM (whole TBS, 18 PRB), for every CFO of cfo.CFO_GRID_HZ, through
radio.linklevel.sweep (seed 3; a point ends at 60 errors or 400 frames, a curve after a point below
its min BLER) into radio/data/cfo/awgn_curves.csv; the fit of cfo.py's a(f), b(f) is printed.

EVA (`eva`): MCS 5 as above, frame by frame (each frame its own EVA channel, Clarke's spectrum at
5.9 GHz, seed 7, EVA_FRAMES a point, 1 dB steps from -1 dB) at EVA_SPEEDS_KMH and EVA_CFOS_HZ; each
record holds the decode result and the frame's effective SINRs of its true channel (as
radio.abstraction.validation: SC-FDMA per symbol, MIESM over the symbols; Doppler terms of doppler.py)
without and with cfo.py's terms, into radio/data/cfo/eva_mcs05_<kmh>kmh_cfo<f>.csv. The abstraction's
check against those: tests/radio/abstraction/test_cfo.py.

    python benchmarks/make_cfo_curves.py awgn|eva|report [--only NAME]
"""
from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from radio.abstraction import cfo, validation
from radio.abstraction.doppler import doppler_noise_fraction
from radio.abstraction.mutual_information import pscch_effective_sinr_db, pssch_effective_sinr_db
from radio.channel.fading import doppler_hz
from radio.linklevel import CARRIER_HZ, LinkConfig, StopRule, genie_channel, pssch_format_of, run_batch, sweep
from radio.numerology import DATA_SYMBOLS, NUMEROLOGY_20MHZ, SUBCARRIERS_PER_RB
from radio.sidelink.pool import SubchannelConfig
from radio.sidelink.pscch import PSCCH_SUBCARRIERS

POOL = SubchannelConfig(n_subchannels=5, subchannel_size_rb=20)  # scenarios/levels_highway.toml
N_PRB = 18
AWGN_SEED = 3
# (experiment, MCS, payload bytes, SNR grid (dB), min BLER that ends a curve)
AWGN_CURVES = (("pscch", 5, 190, np.arange(-8.5, 12.01, 0.5), 0.05),
               ("pssch", 5, 190, np.arange(-0.8, 12.01, 0.2), 0.01),
               ("pssch", 14, None, np.arange(7.0, 20.01, 0.25), 0.01))
EVA_SEED = 7
EVA_SPEEDS_KMH = (3, 220)
EVA_FRAMES = 150
EVA_CFOS_HZ = (0.0, 300.0, 600.0, 1200.0, 1800.0)
EVA_SNRS_DB = tuple(float(s) for s in range(-1, 10))


def link_config(experiment: str, mcs: int, payload, cfo_hz: float, **kw) -> LinkConfig:
    return LinkConfig(experiment=experiment, mcs=mcs, payload_bytes=payload, pool=POOL, cfo_hz=float(cfo_hz), **kw)


def make_awgn(path: Path) -> None:
    rows = []
    for experiment, mcs, payload, grid, min_bler in AWGN_CURVES:
        for f in cfo.CFO_GRID_HZ:
            started = time.monotonic()
            snrs = [round(float(s), 3) for s in grid]
            for r in sweep(link_config(experiment, mcs, payload, f), snrs, AWGN_SEED, StopRule(60, 400, min_bler), 1):
                rows.append((experiment, mcs, f, r.snr_db, r.frames, r.frame_errors, r.extra["sci_errors"]))
            print(f"awgn {experiment} MCS {mcs} CFO {f:g} Hz: {time.monotonic() - started:.0f} s", flush=True)
    write_awgn(path, rows)


def write_awgn(path: Path, rows) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        handle.write(f"# AWGN, {N_PRB} PRB of a 20-RB subchannel, receiver=estimated, seed={AWGN_SEED}; "
                     "errors: frames lost (SCI or TB), sci_errors: SCI lost\n")
        writer = csv.writer(handle)
        writer.writerow(["experiment", "mcs", "cfo_hz", "snr_db", "frames", "errors", "sci_errors"])
        writer.writerows(rows)


def eva_name(kmh: float, f: float) -> str:
    return f"eva_mcs05_{kmh:03.0f}kmh_cfo{f:04.0f}"


def eva_config(kmh: float, f: float) -> LinkConfig:
    return link_config("pssch", 5, 190, f, channel="eva", speed_mps=kmh / 3.6, frames_per_batch=1)


def eva_records(kmh: float, f: float, frames: int = EVA_FRAMES, snrs=EVA_SNRS_DB) -> list[dict]:
    """Per-frame records of MCS 5 over EVA at kmh with CFO f (frame b of point p seeded (EVA_SEED, p, b))."""
    config = eva_config(kmh, f)
    pssch_first = POOL.pssch_first_prb(0, 1) * SUBCARRIERS_PER_RB
    pscch_first = POOL.pscch_first_prb(0) * SUBCARRIERS_PER_RB
    n = pssch_format_of(config).n_subcarriers
    rows = list(DATA_SYMBOLS)
    records = []
    for p, snr_db in enumerate(snrs):
        for batch in range(frames):
            seen: dict = {}
            run_batch(config, snr_db, EVA_SEED, p, batch, observe=lambda **kw: seen.update(kw))
            h = genie_channel(seen["channel"], NUMEROLOGY_20MHZ, seen["start_sample"])
            records.append(frame_record(kmh, snr_db, p, batch, seen["sci_ok"], seen["ok"], mean_doppler_hz(h),
                                        np.abs(h[rows, pssch_first:pssch_first + n]) ** 2,
                                        np.abs(h[rows, pscch_first:pscch_first + PSCCH_SUBCARRIERS]) ** 2))
    return records


def mean_doppler_hz(h: np.ndarray) -> float:
    """The realisation's mean Doppler: the rotation of the channel (14 symbols, K) from symbol to symbol."""
    symbol_s = NUMEROLOGY_20MHZ.samples_per_subframe / 14 / NUMEROLOGY_20MHZ.sample_rate_hz
    return float(np.angle(np.sum(h[1:] * h[:-1].conj())) / (2 * np.pi * symbol_s))


def frame_record(kmh, snr_db, point, batch, sci_ok, ok, nu, pssch_power, pscch_power) -> dict:
    """One frame's decode result, mean Doppler and effective SINRs (dB; Doppler terms of doppler.py, no
    CFO term) from |H|^2 at its PSSCH and PSCCH data REs (9, K)."""
    snr = 10 ** (snr_db / 10)
    doppler = float(doppler_noise_fraction(doppler_hz(kmh / 3.6, CARRIER_HZ)))
    record = {"snr_db": float(snr_db), "point": int(point), "batch": int(batch), "sci_ok": int(sci_ok), "ok": int(ok),
              "mean_doppler_hz": round(float(nu), 1)}
    q = pssch_format_of(eva_config(kmh, 0.0)).modulation_order
    for channel, power in (("pssch", pssch_power), ("pscch", pscch_power)):
        power = np.asarray(power, np.float64)
        sinr = snr * power / (1.0 + snr * doppler * power.mean(axis=-1, keepdims=True))
        record[f"{channel}_db"] = (pssch_effective_sinr_db(sinr, q, True) if channel == "pssch"
                                   else pscch_effective_sinr_db(sinr, True))
    return {k: (round(float(v), 3) if k.endswith("_db") else v) for k, v in record.items()}


def make_eva(only: str | None) -> None:
    for kmh in EVA_SPEEDS_KMH:
        for f in EVA_CFOS_HZ:
            name = eva_name(kmh, f)
            if only and name != only:
                continue
            started = time.monotonic()
            meta = {"mcs": 5, "payload_bytes": 190, "n_prb": N_PRB, "channel": "eva", "speed_kmh": kmh, "cfo_hz": f,
                    "doppler_spectrum": "clarke", "receiver": "estimated", "seed": EVA_SEED, "frames": EVA_FRAMES,
                    "command": f"python benchmarks/make_cfo_curves.py eva --only {name}"}
            validation.write_records(cfo.DATA_DIR / f"{name}.csv", meta, eva_records(kmh, f))
            print(f"{name}: {time.monotonic() - started:.0f} s", flush=True)


def report() -> None:
    pscch, pssch = cfo.fit_cfo_losses()
    print(f"fit: PSCCH_LOSS_DB = {pscch}\n     PSSCH_LOSS_DB = {pssch}")
    print(f"shipped: {cfo.PSCCH_LOSS_DB}\n         {cfo.PSSCH_LOSS_DB}")
    curves = cfo.read_curves()
    for experiment, mcs, *_ in AWGN_CURVES:
        print(f"AWGN {experiment} MCS {mcs}: measured 10 % SNR (predicted - measured) "
              + ", ".join(f"{f:g} Hz {cfo.measured_snr_db(curves, experiment, mcs, f):.2f} "
                          f"({cfo.awgn_error_db(experiment, mcs, f, curves):+.2f})" for f in cfo.CFO_GRID_HZ))
    for kmh in EVA_SPEEDS_KMH:
        for f in EVA_CFOS_HZ:
            path = cfo.DATA_DIR / f"{eva_name(kmh, f)}.csv"
            if path.exists():
                m, with_cfo, without = cfo.eva_errors_db(path)
                print(f"EVA {kmh} km/h CFO {f:g} Hz: measured {m:.2f} dB; measured - predicted "
                      f"{with_cfo:+.2f} (L(|f + nu|) alone {cfo.eva_errors_db(path, False)[1]:+.2f}, "
                      f"without the CFO penalty {without:+.2f})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("awgn", "eva", "report"))
    parser.add_argument("--only", default=None, help="eva: one curve name")
    args = parser.parse_args()
    if args.what == "awgn":
        make_awgn(cfo.DATA_DIR / "awgn_curves.csv")
    elif args.what == "eva":
        make_eva(args.only)
    report()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
