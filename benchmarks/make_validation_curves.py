"""Per-frame IQ records over EVA for the PHY abstraction's validation (radio/abstraction/validation.py).

For each validation format (validation.CURVE_FORMATS: MCS 7 QPSK, MCS 14 16QAM, MCS 21 format 1 64QAM,
all on the paper's 24-PRB subchannel) and relative speed (3, 60, 140, 280 km/h, Clarke's spectrum at
5.9 GHz), FRAMES frames per SNR point (1 dB steps) through the real receiver; each record holds the decode result and the frame's
effective SINRs (three granularities, MIESM factors validation.BETAS). Writes
radio/data/abstraction_validation/<name>.csv; resumable (an existing file is kept); then prints the
10 %-BLER SNRs of measured and predicted curves.

    python benchmarks/make_validation_curves.py [--workers 1] [--frames 200] [--only eva_mcs07_f0_060kmh]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from pathlib import Path

from radio.abstraction import validation
from radio.abstraction.validation import (CURVE_FORMATS, CURVE_N_PRB, CURVE_SEED, CURVE_SPEEDS_KMH, curve_config,
                                          curve_name, curve_snrs)

OUT = Path(__file__).resolve().parent.parent / "radio" / "data" / "abstraction_validation"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--frames", type=int, default=200, help="frames per SNR point")
    parser.add_argument("--only", default=None, help="one curve name")
    parser.add_argument("--report", action="store_true", help="only print the comparison of the shipped curves")
    args = parser.parse_args()
    if args.report:
        report()
        return 0
    for (mcs, fmt) in CURVE_FORMATS:
        for kmh in CURVE_SPEEDS_KMH:
            name = curve_name(mcs, fmt, kmh)
            path = OUT / f"{name}.csv"
            if (args.only and name != args.only) or path.exists():
                print(f"{name}: {'kept' if path.exists() else 'skipped'}", flush=True)
                continue
            print(f"{name}: {args.frames} frames at each of {curve_snrs(mcs, fmt, kmh)} dB ...", flush=True)
            started = time.monotonic()
            records = validation.record_frames(curve_config(mcs, fmt, kmh), curve_snrs(mcs, fmt, kmh), args.frames,
                                               CURVE_SEED, args.workers)
            meta = {"mcs": mcs, "transmission_format": fmt, "n_prb": CURVE_N_PRB, "channel": "eva", "speed_kmh": kmh,
                    "doppler_spectrum": "clarke", "receiver": "estimated", "seed": CURVE_SEED, "frames": args.frames,
                    "command": f"python benchmarks/make_validation_curves.py --only {name} --frames {args.frames}"}
            validation.write_records(path, meta, records)
            print(f"{name}: done in {time.monotonic() - started:.0f} s", flush=True)
    report()
    return 0


def report() -> None:
    """The 10 %-BLER SNR errors (measured minus predicted, dB) per curve, granularity and coefficient."""
    from radio.abstraction.doppler import ESTIMATION_ERROR_COEFFICIENT

    best, cost = validation.fit_estimation_coefficient(OUT)
    print("fit of the estimation-error coefficient (sum of squared errors, dB^2, 3/60/140 km/h, per RE):")
    print("  " + ", ".join(f"c={c:g}: {v:.2f}" for c, v in cost.items()) + f"  -> best {best:g}"
          f" (shipped: {ESTIMATION_ERROR_COEFFICIENT:g})")
    c = ESTIMATION_ERROR_COEFFICIENT
    print(f"{'curve':<22} {'measured':>8}  {'re c=0':>7} {'re':>6} {'rb':>6} {'rb_sf':>6} {'no ICI':>7} {'OFDM':>6}")
    for (mcs, fmt) in CURVE_FORMATS:
        for kmh in CURVE_SPEEDS_KMH:
            meta, rec = validation.load_curve(mcs, fmt, kmh, OUT)
            snr, measured, _ = validation.curves(rec, np.zeros(len(rec)))
            cols = [validation.curve_error_db(meta, rec, "re", 0.0)] + [
                validation.curve_error_db(meta, rec, g, c) for g in validation.GRANULARITIES]
            for key in ("pssch_re_no_ici_db", "pssch_ofdm_re_db"):
                loss = validation.loss_from(rec, mcs, CURVE_N_PRB, fmt, [r[key] for r in rec],
                                            [r["pscch_re_c0_db"] for r in rec])
                s, m, p = validation.curves(rec, loss)
                cols.append(validation.snr_at_bler(s, m) - validation.snr_at_bler(s, p))
            print(f"{curve_name(mcs, fmt, kmh):<22} {validation.snr_at_bler(snr, measured):8.2f}  "
                  + " ".join(f"{v:+6.2f}" for v in cols))


if __name__ == "__main__":
    raise SystemExit(main())
