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
    args = parser.parse_args()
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
