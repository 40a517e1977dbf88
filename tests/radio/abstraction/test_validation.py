"""The PHY abstraction against our IQ chain over EVA (issue 11, "Validation"): per-frame records of the
real receiver (radio/data/abstraction_validation, made by benchmarks/make_validation_curves.py), the
abstraction's BLER from each frame's true channel, compared at 10 % BLER; and a re-run of a sample of
the records, which must give the shipped numbers."""
import math
from pathlib import Path

import numpy as np
import pytest

from radio.abstraction import validation
from radio.abstraction.mutual_information import MIESM_BETA

DATA = Path(validation.__file__).resolve().parent.parent / "data" / "abstraction_validation"
MODULATION_ORDER = {(7, 0): 2, (14, 0): 4, (21, 1): 6}


def load(mcs: int, fmt: int, kmh: int):
    return validation.read_records(DATA / f"eva_mcs{mcs:02d}_f{fmt}_{kmh:03d}kmh.csv")


def error_db(mcs: int, fmt: int, kmh: int, granularity: str = "re") -> float:
    """Measured minus predicted SNR of 10 % BLER (positive: the abstraction is optimistic)."""
    meta, records = load(mcs, fmt, kmh)
    beta = MIESM_BETA[MODULATION_ORDER[(mcs, fmt)]]
    snr, measured, predicted = validation.curves(
        records, validation.predicted_loss(records, mcs, int(meta["n_prb"]), fmt, granularity, beta))
    return validation.snr_at_bler(snr, measured) - validation.snr_at_bler(snr, predicted)


@pytest.mark.parametrize("kmh", [3, 60, 140])
@pytest.mark.parametrize("mcs,fmt", [(7, 0), (14, 0), (21, 1)])
def test_abstraction_reproduces_the_iq_curves_over_eva_within_1_db(mcs, fmt, kmh):
    error = error_db(mcs, fmt, kmh)
    assert math.isfinite(error) and abs(error) < 1.0, error


def test_records_are_what_the_iq_chain_gives_again():
    """Two frames of every SNR point of one curve, re-simulated: decode results and effective SINRs
    equal the shipped records (a change of the chain or of the recording shows here)."""
    meta, records = load(14, 0, 60)
    assert int(meta["seed"]) == validation.CURVE_SEED
    again = validation.record_frames(validation.curve_config(14, 0, 60), validation.curve_snrs(14, 0, 60), frames=2,
                                     seed=validation.CURVE_SEED)
    shipped = {(r["point"], r["batch"]): r for r in records}
    for r in again:
        s = shipped[(r["point"], r["batch"])]
        assert (r["ok"], r["sci_ok"]) == (s["ok"], s["sci_ok"])
        for key, value in r.items():
            assert value == pytest.approx(s[key], abs=2e-6), key


def test_the_sc_fdma_mapping_is_needed():
    """MIESM over every RE, as for OFDM, is optimistic by more than the tolerance on the 16QAM and
    64QAM curves: the decoder of a DFT-spread symbol sees one SINR per symbol (sc_fdma_sinr)."""
    for mcs, fmt in [(14, 0), (21, 1)]:
        meta, records = load(mcs, fmt, 3)
        snr = np.array([r["snr_db"] for r in records])
        lost = np.array([1 - r["ok"] for r in records])
        from radio.abstraction import pscch_bler, pssch_bler

        ofdm = 1 - (1 - pscch_bler(np.array([r["pscch_re_db"] for r in records]))) * (
            1 - pssch_bler(mcs, 24, fmt, np.array([r["pssch_ofdm_re_db"] for r in records])))
        points = np.unique(snr)
        measured = validation.snr_at_bler(points, [lost[snr == s].mean() for s in points])
        predicted = validation.snr_at_bler(points, [ofdm[snr == s].mean() for s in points])
        assert measured - predicted > 1.0
