"""The PHY abstraction against our IQ chain over EVA (issue 11, "Validation"): per-frame records of the
real receiver (radio/data/abstraction_validation, made by benchmarks/make_validation_curves.py), the
abstraction's BLER from each frame's true channel, compared at 10 % BLER; and a re-run of a sample of
the records, which must give the shipped numbers."""
import math

import numpy as np
import pytest

from radio.abstraction import validation
from radio.abstraction.doppler import ESTIMATION_ERROR_COEFFICIENT

FORMATS = [(7, 0), (14, 0), (21, 1)]  # QPSK, 16QAM, 64QAM on 24 PRB


@pytest.mark.parametrize("kmh", [3, 60, 140])
@pytest.mark.parametrize("mcs,fmt", FORMATS)
def test_abstraction_reproduces_the_iq_curves_over_eva_within_1_db(mcs, fmt, kmh):
    meta, records = validation.load_curve(mcs, fmt, kmh)
    error = validation.curve_error_db(meta, records, "re", ESTIMATION_ERROR_COEFFICIENT)
    assert math.isfinite(error) and abs(error) < 1.0, error


def test_qpsk_at_280_kmh_too():
    # Outside the fit (3, 60, 140 km/h). 16QAM and 64QAM floor above 10 % BLER there (README).
    meta, records = validation.load_curve(7, 0, 280)
    assert abs(validation.curve_error_db(meta, records, "re", ESTIMATION_ERROR_COEFFICIENT)) < 1.0


def test_the_shipped_coefficient_is_the_fit_of_the_shipped_curves():
    best, cost = validation.fit_estimation_coefficient()
    assert best == ESTIMATION_ERROR_COEFFICIENT
    # Without it (the ICI alone) the 64QAM curve at 140 km/h is more than 1 dB optimistic.
    meta, records = validation.load_curve(21, 1, 140)
    assert validation.curve_error_db(meta, records, "re", 0.0) > 1.0


def test_the_sc_fdma_mapping_is_needed():
    """MIESM over every RE, as for OFDM, is optimistic by more than the tolerance on the 16QAM and
    64QAM curves: the decoder of a DFT-spread symbol sees one SINR per symbol (sc_fdma_sinr)."""
    for mcs, fmt in [(14, 0), (21, 1)]:
        meta, records = validation.load_curve(mcs, fmt, 3)
        loss = validation.loss_from(records, mcs, 24, fmt, [r["pssch_ofdm_re_db"] for r in records],
                                    [r["pscch_re_c0_db"] for r in records])
        snr, measured, predicted = validation.curves(records, loss)
        assert validation.snr_at_bler(snr, measured) - validation.snr_at_bler(snr, predicted) > 1.0


def test_records_are_what_the_iq_chain_gives_again():
    """Two frames of every SNR point of one curve, re-simulated: decode results and effective SINRs
    equal the shipped records (a change of the chain or of the recording shows here)."""
    meta, records = validation.load_curve(14, 0, 60)
    assert int(meta["seed"]) == validation.CURVE_SEED
    again = validation.record_frames(validation.curve_config(14, 0, 60), validation.curve_snrs(14, 0, 60), frames=2,
                                     seed=validation.CURVE_SEED)
    shipped = {(r["point"], r["batch"]): r for r in records}
    assert len(again) == 22
    for r in again:
        s = shipped[(r["point"], r["batch"])]
        assert (r["ok"], r["sci_ok"]) == (s["ok"], s["sci_ok"])
        for key, value in r.items():
            assert value == pytest.approx(s[key], abs=1.5e-3), key


def test_bad_requests_name_what_is_wrong():
    meta, records = validation.load_curve(7, 0, 3)
    with pytest.raises(ValueError, match="granularity"):
        validation.predicted_loss(records, 7, 24, 0, "subcarrier")
    with pytest.raises(ValueError, match="coefficient"):
        validation.predicted_loss(records, 7, 24, 0, "re", 2.5)
    assert np.isnan(validation.snr_at_bler([0, 1], [0.05, 0.01]))


def test_run_batch_observer_sees_every_frame_and_changes_nothing():
    from dataclasses import replace

    from radio.channel.fading import FadingChannel
    from radio.linklevel import run_batch

    config = replace(validation.curve_config(7, 0, 60), frames_per_batch=3)
    seen = []
    with_observer = run_batch(config, 6.0, 1, 0, 0, observe=lambda **kw: seen.append(kw))
    without = run_batch(config, 6.0, 1, 0, 0)
    assert (with_observer.frames, with_observer.frame_errors) == (without.frames, without.frame_errors) == (3, len(
        [s for s in seen if not s["ok"]]))
    assert [s["start_sample"] for s in seen] == [0, 307200, 614400]  # 10 ms apart
    assert all(isinstance(s["channel"], FadingChannel) for s in seen)
