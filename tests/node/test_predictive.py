"""Parallel communications core (node.predictive) driven in-process over a simulated link.

The link is a broadcast medium: a packet sent in ms k is decoded by every other end in ms k + latency
(the emulator's processing latency) unless the test's loss rule drops it. The true statuses are the
paper's SDR scenario (Sec. 2): vehicles at 10 m/s, 10 m apart, the leader accelerating with the
pulse of eq. "acc", c (2478 - t)(t - 478) / 1000^2 m/s^2 for 478 <= t <= 2478 ms (c = 4 m/s^2), the
follower with the same pulse lag_ms later; s = [gap to the leader, follower speed, follower
acceleration], integrated exactly per 1 ms slot.
"""
import math
import struct
from dataclasses import dataclass, field

import numpy as np
import pytest

from node.predictive import (HOLD_MODEL, CalibrationPacket, ConfirmationPacket, CorrectionPacket, Destination,
                             PredictiveConfig, Source, StatusPacket, Track, decode, encode, estimate_model, predict)
from node.predictive import messages

STATUS, CALIBRATION, CONFIRMATION, CORRECTION = (messages.STATUS, messages.CALIBRATION, messages.CONFIRMATION,
                                                 messages.CORRECTION)
DESTINATION = -1  # sender id of the leader in the link log


def trajectory(n_ms=3000, peak_mps2=4.0, lag_ms=100, gap_m=10.0, speed_mps=10.0):
    """[d, v, a] per ms: the leader accelerates with the paper's pulse (eq. "acc"), the follower lag_ms later."""
    def pulse(t):
        return peak_mps2 * (2478 - t) * (t - 478) / 1000.0 ** 2 if 478 <= t <= 2478 else 0.0

    out = []
    d, v_leader, v = gap_m, speed_mps, speed_mps
    for k in range(n_ms):
        a = pulse(k - lag_ms)
        out.append((d, v, a))
        d += (v_leader - v) * 1e-3
        v_leader += pulse(k) * 1e-3
        v += a * 1e-3
    return out


@dataclass
class Run:
    sources: dict
    destination: Destination
    source_estimates: dict = field(default_factory=dict)  # vehicle -> [estimate per ms]
    destination_estimates: dict = field(default_factory=dict)
    log: list = field(default_factory=list)  # (ms, sender, type, vehicle, timestamp, lost)
    latency_ms: int = 0

    def same(self, vehicle=1):
        """Per ms: are the source's and the destination's estimates identical (float == is exact)?"""
        return np.array([a == b for a, b in zip(self.source_estimates[vehicle], self.destination_estimates[vehicle])])

    def gap(self, vehicle=1):
        """Per ms: |d_src - d_dst| + |v_src - v_dst| (inf while only one end has an estimate)."""
        return np.array([abs(a[0] - b[0]) + abs(a[1] - b[1]) if a is not None and b is not None else
                         (0.0 if a is None and b is None else math.inf)
                         for a, b in zip(self.source_estimates[vehicle], self.destination_estimates[vehicle])])

    def error(self, truth, vehicle=1):
        """Per ms: l1 status error over [d, v] of the destination's recovered status against the truth."""
        return np.array([abs(e[0] - s[0]) + abs(e[1] - s[1]) if e is not None else math.inf
                         for e, s in zip(self.destination_estimates[vehicle], truth)])

    def sent(self, kind, vehicle=1, lost=None):
        return [k for k, sender, t, v, _, was_lost in self.log
                if t == kind and v == vehicle and sender != DESTINATION and (lost is None or was_lost == lost)]

    def in_flight(self, vehicle=1, kinds=(STATUS, CORRECTION)):
        """Per ms: is a packet that moves the estimate still on its way (sent in (k - latency, k])?"""
        flags = np.zeros(len(self.source_estimates[vehicle]), bool)
        for k, sender, t, v, _, _ in self.log:
            if sender != DESTINATION and v == vehicle and t in kinds:
                flags[k:k + self.latency_ms] = True
        return flags


def run(config, trajectories, *, latency_ms=0, lose=None, seed=1):
    """Drive one Source per trajectory and one Destination over the simulated link, ms by ms."""
    n_ms = len(next(iter(trajectories.values())))
    sources = {v: Source(config, v, seed + v) for v in trajectories}
    result = Run(sources, Destination(config), latency_ms=latency_ms)
    result.source_estimates = {v: [] for v in trajectories}
    result.destination_estimates = {v: [] for v in trajectories}
    air: dict[int, list] = {}
    for k in range(n_ms):
        sending = [(v, p) for v, source in sources.items() for p in source.step(k, trajectories[v][k])]
        sending += [(DESTINATION, p) for p in result.destination.step(k)]
        for sender, p in sending:
            kind, vehicle, timestamp = struct.unpack_from("<BHI", p)
            lost = bool(lose and lose(k, kind, vehicle, timestamp))
            result.log.append((k, sender, kind, vehicle, timestamp, lost))
            if not lost:
                air.setdefault(k + latency_ms, []).append((sender, p))
        for sender, p in air.pop(k, []):
            if sender != DESTINATION:
                result.destination.on_packet(k, p)
            for v, source in sources.items():
                if v != sender:
                    source.on_packet(k, p)
        for v, source in sources.items():
            result.source_estimates[v].append(source.estimate(k))
            result.destination_estimates[v].append(result.destination.estimate(v, k))
    return result


def guaranteed_aligned(r: Run, config, vehicle=1):
    """Per ms: must the two ends agree? Yes when nothing is in flight and a delivered correction (sent at c,
    arrived by k) has been followed by no harmful event up to k: a lost status or correction packet, or
    an accepted calibration whose every confirmation was lost or late (harmful from its switch ms)."""
    n = len(r.source_estimates[vehicle])
    latency, timeout = r.latency_ms, config.confirmation_timeout_ms
    harmful = [k for k in r.sent(STATUS, vehicle, lost=True) + r.sent(CORRECTION, vehicle, lost=True)]
    for k_c in r.sent(CALIBRATION, vehicle, lost=False):
        k_s = k_c + timeout
        if k_c + 2 * latency + 1 >= k_s:
            continue  # the destination does not accept it: no switch at either end
        in_time = [k for k, sender, t, v, ts, lost in r.log
                   if sender == DESTINATION and t == CONFIRMATION and v == vehicle and ts == k_c and not lost
                   and k + latency < k_s]
        if not in_time:
            harmful.append(k_s)
    corrections = sorted(r.sent(CORRECTION, vehicle, lost=False))
    flight = r.in_flight(vehicle)
    ok = np.zeros(n, bool)
    for k in range(n):
        delivered = [c for c in corrections if c + latency <= k]
        if delivered and not flight[k]:
            c = delivered[-1]
            ok[k] = not any(c < h <= k for h in harmful)
    return ok


PAPER = trajectory()


# (1) Alignment: identical estimates at both ends.

def test_lossless_link_estimates_identical_at_every_ms():
    r = run(PredictiveConfig(), {1: PAPER})
    assert r.same().all()
    assert r.sources[1].switches == r.destination.received["calibration"] == 29  # calibrations at 100..2900
    assert r.destination.received["status"] == r.sources[1].sent["status"] > 0


def test_latency_estimates_identical_except_while_a_status_is_in_flight():
    r = run(PredictiveConfig(), {1: PAPER}, latency_ms=3)
    flight = r.in_flight()
    assert r.same()[~flight].all()
    assert 0 < flight.mean() < 0.1  # the destination cannot know a status before it arrives
    assert r.sources[1].switches == 29  # confirmations (3 ms up, 1 ms processing, 3 ms back) within 10 ms


def test_two_followers_random_losses_and_latency_align_wherever_guaranteed():
    """Three-vehicle case (threshold 0.15), 10 % of every kind of packet lost, 3 ms latency: the ends
    agree at every ms the protocol guarantees it, and the corrections bring them back after losses."""
    config = PredictiveConfig(threshold=0.15)
    rng = np.random.default_rng(7)
    r = run(config, {1: trajectory(lag_ms=100, gap_m=10.0), 2: trajectory(lag_ms=200, gap_m=20.0)},
            latency_ms=3, lose=lambda *_: rng.random() < 0.1)
    for vehicle in (1, 2):
        must = guaranteed_aligned(r, config, vehicle)
        same = r.same(vehicle)
        assert same[must].all()
        assert (must & ~same).sum() == 0 and must.mean() > 0.2 and same.mean() > 0.8
        assert r.sent(STATUS, vehicle, lost=True)  # there were losses to recover from
    assert r.destination.vehicles == [1, 2]


# (2) Status error at the destination.

def test_status_error_within_threshold_except_after_the_model_changes():
    config = PredictiveConfig()
    r = run(config, {1: PAPER})
    error = r.error(PAPER)
    assert (error[150:478] <= config.threshold).all()  # steady, after the first calibration
    assert (error[2800:] <= config.threshold).all()  # steady again
    assert np.mean(error[::10] <= config.threshold) > 0.95  # at the check instants
    assert np.mean(error <= config.threshold) > 0.8  # between checks during the pulse it drifts out


# (3) Fewer over-the-air status packets.

def test_prediction_cuts_status_packets_against_sending_every_10_ms():
    periodic = 3000 // 10
    steady = run(PredictiveConfig(), {1: trajectory(peak_mps2=0.0)}).sources[1].sent
    gentle = run(PredictiveConfig(), {1: trajectory(peak_mps2=0.5)}).sources[1].sent
    paper = run(PredictiveConfig(), {1: PAPER}).sources[1].sent
    assert steady["status"] <= 3
    assert periodic / gentle["status"] >= 5
    assert sum(gentle.values()) < periodic / 5 * 2  # with calibrations and corrections still < 40 %
    assert periodic / paper["status"] >= 3


# (4) LMS, eq. "lms".

def test_lms_recovers_a_known_linear_model_exactly():
    rng = np.random.default_rng(3)
    a_true = np.array([[0.999, 0.001, 0.0005], [-0.002, 0.998, 0.001]])
    samples = np.empty((101, 3))
    samples[0] = (10.0, 10.0, 0.0)
    for t in range(1, 101):
        samples[t, :2] = a_true @ samples[t - 1]
        samples[t, 2] = rng.normal()  # an exciting input keeps S full row rank
    model = np.array(estimate_model(samples)).reshape(2, 3)
    s, w = samples[:-1].T, samples[1:, :2].T
    right_pinv = s.T @ np.linalg.inv(s @ s.T)  # the paper's right pseudo-inverse
    np.testing.assert_allclose(model, a_true, rtol=0, atol=1e-10)
    np.testing.assert_allclose(model, w @ right_pinv, rtol=0, atol=1e-10)
    np.testing.assert_allclose(model, np.linalg.lstsq(s.T, w.T, rcond=None)[0].T, rtol=0, atol=1e-10)


def test_lms_rank_deficient_window_gives_the_minimum_norm_fit():
    samples = np.column_stack([np.linspace(10, 11, 101), np.linspace(10, 12, 101) ** 1.5, np.zeros(101)])
    model = np.array(estimate_model(samples)).reshape(2, 3)
    s, w = samples[:-1].T, samples[1:, :2].T
    np.testing.assert_allclose(model, np.linalg.lstsq(s.T, w.T, rcond=None)[0].T, rtol=0, atol=1e-9)
    assert model[:, 2].tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="shape"):
        estimate_model(samples[:, :2])


def test_prediction_holds_the_acceleration_and_hold_model_holds_the_status():
    assert predict(HOLD_MODEL, (10.0, 12.0, 0.5)) == (10.0, 12.0, 0.5)
    assert predict((1.0, 0.0, 0.0, 0.0, 1.0, 0.001), (10.0, 12.0, 0.5)) == (10.0, 12.0005, 0.5)


def test_track_replaying_a_late_packet_is_bit_identical_to_stepping():
    model = (0.9991, 0.0013, -0.0004, 0.0021, 0.9987, 0.0011)
    live, late = Track(), Track()
    live.advance(0), late.advance(0)
    live.anchor(0, (10.0, 10.0, 0.3))
    late.anchor(0, (10.0, 10.0, 0.3))
    live.switch(5, model)
    for k in range(1, 40):
        live.advance(k)
        if k == 20:
            live.anchor(20, (10.1, 10.2, 0.25))
    late.switch(5, model)
    late.advance(24)
    late.anchor(20, (10.1, 10.2, 0.25))  # arrives 4 ms late, rolls forward from its timestamp
    late.advance(39)
    assert late.status == live.status and late.k == live.k == 39


# (5) Calibration confirmation.

def test_lost_calibration_diverges_without_confirmation_and_not_with_it():
    lose_1200 = lambda k, kind, vehicle, ts: kind == CALIBRATION and k == 1200  # noqa: E731
    off = run(PredictiveConfig(calibration_confirmation=False), {1: PAPER}, lose=lose_1200)
    on = run(PredictiveConfig(), {1: PAPER}, lose=lose_1200)
    assert off.same()[:1201].all() and not off.same()[1201]  # the source uses the new model, the destination not
    # until the next calibration (also unconfirmed) and a status packet re-anchor both ends at 1300, the
    # ends agree only in the ms a status packet lands, and drift apart by more than the threshold
    assert np.mean(off.same()[1201:1300]) < 0.1 and off.same()[1300:].all()
    assert off.gap()[1201:1300].max() > PredictiveConfig().threshold
    assert on.same().all()  # the source never got a confirmation: neither end switched
    assert on.sources[1].switches == 28


# (6) Correction packets.

def _lose_last_status(config, n_ms=4000):
    truth = trajectory(n_ms)
    k_last = run(config, {1: truth}).sent(STATUS)[-1]
    return k_last, run(config, {1: truth}, lose=lambda k, kind, vehicle, ts: kind == STATUS and k == k_last)


def test_lost_status_packet_persists_without_corrections_and_is_repaired_with_them():
    config_off = PredictiveConfig(corrections=False)
    k_off, off = _lose_last_status(config_off)
    assert k_off < 3000
    assert off.same()[:k_off].all() and (~off.same()[k_off:]).all()  # to the end of the run
    assert off.gap()[-1] > 0.01

    config_on = PredictiveConfig()
    k_on, on = _lose_last_status(config_on)
    same = on.same()
    repaired = k_on + int(np.argmax(same[k_on:]))
    assert not same[k_on] and repaired - k_on <= config_on.t_correction_ms
    assert same[repaired:].all()


def test_lost_confirmations_leave_a_model_mismatch_until_the_ends_share_model_and_status_again():
    """Every repeat of one confirmation lost: the destination switches at the agreed ms, the source does
    not (the residue of a one-way confirmation). Repaired once both hold the same model and the same
    anchor again: here the next confirmed calibration plus a status packet, at the latest the next
    correction, which carries the source's model and status."""
    lose = lambda k, kind, vehicle, ts: kind == CONFIRMATION and ts == 1200  # noqa: E731
    r = run(PredictiveConfig(), {1: PAPER}, lose=lose)
    same = r.same()
    assert same[:1211].all() and not same[1211]  # switched at 1210, but a status packet re-anchored both at 1210
    assert r.gap()[1211:1300].max() > PredictiveConfig().threshold
    assert same[2000:].all()


# (7) Timestamps.

def test_latency_without_timestamps_misaligns_and_with_them_aligns():
    on = run(PredictiveConfig(), {1: PAPER}, latency_ms=3)
    off = run(PredictiveConfig(timestamps=False), {1: PAPER}, latency_ms=3)
    assert on.same()[~on.in_flight()].all()
    mismatch = ~off.same() & ~off.in_flight()
    assert mismatch.mean() > 0.5 and off.gap()[mismatch].max() > 0.01


def test_latency_beyond_the_confirmation_budget_keeps_both_ends_on_the_old_model():
    r = run(PredictiveConfig(), {1: PAPER}, latency_ms=5)  # 5 + 1 + 5 > 10 - 1
    assert r.sources[1].switches == 0 and r.destination.received["late_calibration"] == 29
    assert r.same()[~r.in_flight()].all()


# (8) Messages.

def test_messages_round_trip_bit_exact():
    model = (0.1, -0.2, 1 / 3, math.pi, -1e-300, 5e300)
    status = (10.000000001, 12.5, -0.0)
    for packet, size in ((StatusPacket(7, 123, status), 31), (CalibrationPacket(65535, 2**32 - 1, model, status), 79),
                         (ConfirmationPacket(7, 100), 7), (CorrectionPacket(0, 0, model, status), 79)):
        data = encode(packet)
        assert len(data) == size and decode(data) == packet and encode(decode(data)) == data


@pytest.mark.parametrize("data, field_name", [
    (b"", "length"),
    (b"\x01\x07", "length"),
    (struct.pack("<BHI", 9, 7, 0), "type"),
    (struct.pack("<BHI", 1, 7, 0) + b"\x00" * 23, "length"),
    (struct.pack("<BHI", 3, 7, 0) + b"\x00", "length"),
    (struct.pack("<BHI3d", 1, 7, 0, 1.0, math.nan, 0.0), "status[1]"),
    (struct.pack("<BHI6d3d", 2, 7, 0, 1.0, 0.0, math.inf, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0), "model[2]"),
    (struct.pack("<BHI6d3d", 4, 7, 0, *([0.0] * 8), -math.inf), "status[2]"),
])
def test_malformed_message_raises_naming_the_field(data, field_name):
    with pytest.raises(ValueError, match=field_name.replace("[", r"\[")):
        decode(data)


def test_bad_packets_rejected_by_encoder_and_receivers():
    with pytest.raises(ValueError, match="'vehicle'"):
        encode(StatusPacket(70000, 0, (0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="'timestamp_ms'"):
        encode(StatusPacket(1, -1, (0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="'timestamp_ms'"):
        encode(StatusPacket(1, 1.5, (0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"'model\[0\]'"):
        encode(CorrectionPacket(1, 0, (math.nan,) + (0.0,) * 5, (0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"'status\[1\]' is not a number"):
        encode(StatusPacket(1, 0, (0.0, "x", 0.0)))
    with pytest.raises(ValueError, match="not a predictive packet"):
        encode(object())
    destination = Destination(PredictiveConfig())
    destination.step(10)
    with pytest.raises(ValueError, match="vehicle 1.*'timestamp_ms' 11 is after"):
        destination.on_packet(10, encode(StatusPacket(1, 11, (0.0, 0.0, 0.0))))
    with pytest.raises(ValueError, match="'type'"):
        destination.on_packet(10, b"\x00" * 31)
    assert destination.vehicles == [] and destination.estimate(1, 10) is None
    source = Source(PredictiveConfig(), 1, seed=0)
    source.step(0, (10.0, 10.0, 0.0))
    with pytest.raises(ValueError, match="'length'"):
        source.on_packet(0, b"\x03\x01")
    with pytest.raises(ValueError, match="does not follow"):
        source.step(2, (10.0, 10.0, 0.0))


# (9) Configuration.

@pytest.mark.parametrize("field_name, value", [
    ("t_model_ms", 0), ("t_model_ms", 100.0), ("check_every_ms", 0), ("threshold", 0.0),
    ("threshold", math.nan), ("lms_window", 2), ("confirmation_timeout_ms", 1),
    ("confirmation_timeout_ms", 100), ("confirmation_repeats", 0), ("t_correction_ms", -5),
    ("sensor_noise_std", (0.01, 0.01)), ("sensor_noise_std", (0.01, -0.01, 0.0)),
    ("sensor_noise_std", [0.01, 0.01, 0.0]), ("calibration_confirmation", 1), ("corrections", "yes"),
    ("timestamps", None),
])
def test_bad_config_raises_naming_the_field(field_name, value):
    with pytest.raises(ValueError, match=f"PredictiveConfig.{field_name}:"):
        PredictiveConfig(**{field_name: value})


def test_default_config_is_the_papers():
    config = PredictiveConfig()
    assert (config.t_model_ms, config.check_every_ms, config.threshold, config.lms_window,
            config.confirmation_timeout_ms, config.t_correction_ms) == (100, 10, 0.1, 100, 10, 1000)
    assert config.calibration_confirmation and config.corrections and config.timestamps


def test_ridge_lms_spans_the_paper_fit_and_the_kinematic_prior():
    """lms_ridge -> 0 is eq. "lms" (numpy's least squares); a huge ridge is the kinematic prior; in
    between, a window where d and v barely move (collinear rows) keeps the prior's dynamics."""
    from node.predictive.model import KINEMATIC_MODEL

    rng = np.random.default_rng(5)
    s = rng.normal(size=(101, 3))
    truth = np.array([[0.9, 0.1, 0.2], [0.05, 0.95, 0.001]])
    for i in range(1, 101):
        s[i, :2] = truth @ s[i - 1]
    lstsq = np.linalg.lstsq(s[:-1], s[1:, :2], rcond=None)[0].T
    np.testing.assert_allclose(np.reshape(estimate_model(s, 1e-9), (2, 3)), lstsq, atol=1e-8)
    np.testing.assert_allclose(estimate_model(s, 1e9), KINEMATIC_MODEL, atol=1e-6)
    # cruise at 10 m gap, 10 m/s, a = 0, with 1 cm / 1 cm/s sensor noise: the plain fit wanders, the
    # ridge fit keeps v(t) = v(t-1) (+ a dt) and d(t) = d(t-1) within 1e-3
    cruise = np.column_stack([10 + 0.01 * rng.normal(size=101), 10 + 0.01 * rng.normal(size=101), np.zeros(101)])
    ridge = np.reshape(estimate_model(cruise, 100.0), (2, 3))
    np.testing.assert_allclose(ridge[:, :2], np.eye(2), atol=1e-3)
    plain = np.reshape(estimate_model(cruise), (2, 3))
    assert np.abs(plain[:, :2] - np.eye(2)).max() > 0.05


def test_correct_unconfirmed_repairs_a_lost_confirmation_at_once():
    """Every repeat of one confirmation lost (as above): with correct_unconfirmed the source, left
    without a confirmation at the agreed ms, sends a correction at once, so the ends part for no
    more than that ms instead of until the next periodic correction."""
    lose = lambda k, kind, vehicle, ts: kind == CONFIRMATION and ts == 1200  # noqa: E731
    paper = run(PredictiveConfig(), {1: PAPER}, lose=lose).same()
    ours = run(PredictiveConfig(correct_unconfirmed=True), {1: PAPER}, lose=lose).same()
    assert (~paper[1211:2000]).sum() > 50  # the paper's protocol: a long mismatch
    assert ours[1211:].all()  # the correction of ms 1210 re-anchored both ends on the source's model
