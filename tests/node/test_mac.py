"""SPS MAC against hand-worked cases of 36.213 §14.1.1.6 and 36.321 §5.14.1.1."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from node.mac import Grant, MacConfig, SpsMac, sensing_report
from radio.sidelink.sci import Sci1, pack, unpack

N = 2000  # selection subframe of the hand-worked cases: a multiple of 100, after a full sensing window


def feed(mac, start, stop, rssi_dbm=-100.0, scis=None):
    """observe() every subframe in [start, stop): S-RSSI from a number or a function of k, SCIs from a dict."""
    for k in range(start, stop):
        value = rssi_dbm(k) if callable(rssi_dbm) else np.full(mac.n_subchannels, rssi_dbm)
        mac.observe(k, value, (scis or {}).get(k, ()))


def as_set(rows):
    return {(int(y), int(x)) for y, x in rows}


def all_resources(n, t1, t2, n_x):
    return {(y, x) for y in range(n + t1, n + t2 + 1) for x in range(n_x)}


# (1) empty channel ----------------------------------------------------------------------------------

def test_empty_channel_selection_in_window_reserved_periodically():
    mac = SpsMac(MacConfig(rri_ms=100, t1=2, t2=60), 2, rng_seed=3)
    feed(mac, N - 1000, N)
    assert mac.grant(N, 300) is None  # T1 >= 1: never in the arrival subframe
    first = mac.reservation
    assert N + 2 <= first.subframe <= N + 60 and 5 <= first.counter <= 15
    grants = [g for k in range(N + 1, N + 400) if (g := mac.grant(k, 300 if (k - N) % 100 == 0 else None))]
    assert [g.subframe for g in grants] == [first.subframe + 100 * j for j in range(4)]
    assert all(g == Grant(g.subframe, first.subchannel, 1, 100, 0, False) for g in grants)


@pytest.mark.parametrize("rri_ms, t2, low, high", [(100, 100, 5, 15), (200, 100, 5, 15), (50, 50, 10, 30),
                                                  (20, 20, 25, 75)])
def test_reselection_counter_range(rri_ms, t2, low, high):
    counters = []
    for seed in range(600):
        mac = SpsMac(MacConfig(rri_ms=rri_ms, t2=t2), 2, rng_seed=seed)
        mac.grant(0, 300)
        counters.append(mac.reservation.counter)
    assert min(counters) == low and max(counters) == high  # uniform on [low, high], 36.321 §5.14.1.1


# (2) exclusion of resources reserved by others (step 6) -------------------------------------------

def quiet_at_50(k):
    """S-RSSI -100 dBm except subchannel 0 in subframes = 50 mod 100: there, the quietest (-125 dBm)."""
    return np.array([-125.0 if k % 100 == 50 else -100.0, -100.0])


@pytest.mark.parametrize("rsrp_dbm, excluded", [(-90.0, True), (-115.0, False)])
def test_reserved_resource_above_threshold_is_never_chosen(rsrp_dbm, excluded):
    # An SCI in N-50 on subchannel 0 reserving 100 ms: its next transmission is (N+50, 0), the resource
    # the S-RSSI ranking likes best. Th = -110 dBm: excluded only if its PSSCH-RSRP is above Th.
    scis = {N - 50: [(0, 1, 100, 3, rsrp_dbm)]}
    chosen = set()
    for seed in range(40):
        mac = SpsMac(MacConfig(rri_ms=100, t1=1, t2=100), 2, rng_seed=seed)
        feed(mac, N - 1000, N, quiet_at_50, scis)
        report = mac.candidate_resources(N, 100, c_resel=100)
        assert as_set(report.s_a) == all_resources(N, 1, 100, 2) - ({(N + 50, 0)} if excluded else set())
        assert ((N + 50, 0) in as_set(report.s_b)) is not excluded
        mac.grant(N, 300)
        chosen.add((mac.reservation.subframe, mac.reservation.subchannel))
    assert len(chosen) > 20
    if excluded:
        assert (N + 50, 0) not in chosen


def test_reservations_projected_by_the_received_period():
    # 20 ms heard 5 ms ago: Q = 1/0.2 = 5 -> N+15, 35, 55, 75, 95; 20 ms heard 30 ms ago: Q = 1, its next
    # one is in the past; 50 ms heard 40 ms ago: Q = 2 -> N+10, N+60; 1000 ms heard 900 ms ago -> N+100.
    scis = {N - 5: [(1, 1, 20, 0, -90.0)], N - 30: [(0, 1, 20, 0, -90.0)], N - 40: [(0, 1, 50, 0, -90.0)],
            N - 900: [(1, 1, 1000, 0, -90.0)]}
    mac = SpsMac(MacConfig(), 2, rng_seed=0)
    feed(mac, N - 1000, N, scis=scis)
    expected = {(N + d, 1) for d in (15, 35, 55, 75, 95, 100)} | {(N + 10, 0), (N + 60, 0)}
    assert all_resources(N, 1, 100, 2) - as_set(mac.candidate_resources(N, 100, 100).s_a) == expected


def test_our_future_reservations_count_c_resel():
    # RRI 20 ms: candidate y also stands for y + 20 j, j < C_resel. A 100-ms SCI heard in N-10 reserves
    # N+90 on subchannel 0, which hits y = N+10 (j = 4) when C_resel > 4, not a one-shot (C_resel = 1).
    mac = SpsMac(MacConfig(rri_ms=20, t2=20), 2, rng_seed=0)
    feed(mac, N - 1000, N, scis={N - 10: [(0, 1, 100, 0, -90.0)]})
    assert all_resources(N, 1, 20, 2) - as_set(mac.candidate_resources(N, 20, c_resel=250).s_a) == {(N + 10, 0)}
    assert as_set(mac.candidate_resources(N, 0, c_resel=1).s_a) == all_resources(N, 1, 20, 2)


def test_frequency_overlap_with_two_subchannels_per_transmission():
    # 5 subchannels, L_subCH = 2: candidates start at x = 0..3; an SCI on subchannel 3 alone overlaps x = 2, 3.
    mac = SpsMac(MacConfig(subchannels_per_tx=2), 5, rng_seed=0)
    feed(mac, N - 1000, N, scis={N - 70: [(3, 1, 100, 0, -90.0)]})
    assert all_resources(N, 1, 100, 4) - as_set(mac.candidate_resources(N).s_a) == {(N + 30, 2), (N + 30, 3)}


# (3) threshold raised in 3 dB steps (step 7) -------------------------------------------------------

def test_threshold_rises_in_3_db_steps_until_20_percent_remain():
    # 1 subchannel, window [N+1, N+100]: M_total = 100, 20 must remain. Every candidate N+i is reserved:
    # by a 100-ms SCI heard in N-100+i (i < 100) or a 200-ms one heard in N-100 (i = 100). PSSCH-RSRP:
    # i <= 10: -100 dBm, 11..20: -96.5 dBm, the rest -80 dBm. From Th = -110: -107, -104, -101 free
    # nothing, -98 frees 10 (< 20), -95 frees 20: stop there with S_A = S_B = N+1 .. N+20.
    def rsrp(i):
        return -100.0 if i <= 10 else -96.5 if i <= 20 else -80.0

    scis = {N - 100 + i: [(0, 1, 100, 0, rsrp(i))] for i in range(1, 100)}
    scis[N - 100] = [(0, 1, 200, 0, rsrp(100))]
    mac = SpsMac(MacConfig(rsrp_threshold_dbm=-110.0), 1, rng_seed=0)
    feed(mac, N - 1000, N, scis=scis)
    report = mac.candidate_resources(N, 100, 100)
    assert report.threshold_dbm == pytest.approx(-95.0) and report.m_total == 100
    assert as_set(report.s_a) == as_set(report.s_b) == {(N + i, 0) for i in range(1, 21)}


# (4) the 20 % of lowest S-RSSI (steps 8-9) ----------------------------------------------------------

def test_s_b_is_the_20_percent_of_lowest_linear_average_s_rssi():
    # 2 subchannels x 100 subframes: S_B holds 40. The S-RSSI of (k mod 100, subchannel) is -130 + 0.1 rank
    # dBm for a fixed permutation of ranks, except phase 7 on subchannel 1: -135 dBm with one -80 dBm
    # subframe. Averaged in dB (-129.5) it would be among the best; averaged linearly (~-90 dBm) it is last.
    rank = np.random.default_rng(5).permutation(199)
    level = {}
    slots = [(p, c) for p in range(100) for c in range(2) if (p, c) != (7, 1)]
    for (p, c), r in zip(slots, rank):
        level[p, c] = -130.0 + 0.1 * r

    def rssi(k):
        special = -80.0 if k == N - 300 + 7 else -135.0
        return np.array([level[k % 100, 0], special if k % 100 == 7 else level[k % 100, 1]])

    mac = SpsMac(MacConfig(), 2, rng_seed=0)
    feed(mac, N - 1000, N, rssi)
    expected = {(N + (p if p else 100), c) for (p, c), r in zip(slots, rank) if r < 40}
    report = mac.candidate_resources(N, 100, 100)
    assert as_set(report.s_b) == expected and len(expected) == 40


def test_s_rssi_instants_follow_a_short_reservation_interval():
    # RRI 50 ms: E averages y - 50 j, i.e. both phases y mod 100 and y + 50 mod 100. Good phases: -130 and
    # -120 dBm (mean ~-122.6); decoys: -140 at y mod 100 but -100 at the other phase (mean ~-103); the rest
    # -110. S_B (10 of 50) is the 10 good ones; the P_step instants (y - 100 j) alone would pick the decoys.
    good, decoy = set(range(1, 11)), set(range(11, 21))

    def rssi(k):
        p = k % 100
        i, other = (p, False) if 1 <= p <= 50 else ((p - 50) or 50, True)
        if i in good:
            return np.array([-120.0 if other else -130.0])
        if i in decoy:
            return np.array([-100.0 if other else -140.0])
        return np.array([-110.0])

    mac = SpsMac(MacConfig(rri_ms=50, t2=50), 1, rng_seed=0)
    feed(mac, N - 1000, N, rssi)
    assert as_set(mac.candidate_resources(N, 50, 100).s_b) == {(N + i, 0) for i in good}


# (5) half duplex (steps 2 and 5) ---------------------------------------------------------------------

def test_half_duplex_unsensed_subframes_and_their_projections():
    mac = SpsMac(MacConfig(allowed_reservations_ms=(20, 50, 100)), 2, rng_seed=1)
    feed(mac, N - 1000, N)
    mac.grant(N, 300)
    z = mac.reservation.subframe
    for k in range(N + 1, z + 1):
        tx = mac.grant(k)
        mac.observe(k, np.full(2, -50.0 if k == z else -100.0))
    assert tx is not None and tx.subframe == z
    assert not mac.monitored(z) and mac.monitored(z - 1)  # what we "heard" while transmitting is dropped
    feed(mac, z + 1, z + 30)
    # n = z + 10: 20 ms (Q = 5, n - z <= 20) -> z+20..z+100; 50 ms (Q = 2) -> z+50, z+100; 100 ms -> z+100.
    n = z + 10
    hit = {n + d for d in (10, 30, 40, 50, 70, 90)}
    assert all_resources(n, 1, 100, 2) - as_set(mac.candidate_resources(n, 100, 100).s_a) == {
        (y, x) for y in hit for x in range(2)}
    # n = z + 30: 20 ms has Q = 1 (z+20 is past); 50 ms still Q = 2 -> z+50, z+100; 100 ms -> z+100.
    n = z + 30
    assert all_resources(n, 1, 100, 2) - as_set(mac.candidate_resources(n, 100, 100).s_a) == {
        (y, x) for y in (z + 50, z + 100) for x in range(2)}


def test_nothing_sent_before_the_run_excludes_nothing():
    # The ring buffers mark "no transmission" with -1; in the first w ms the window reaches back before
    # subframe 0, and subframe -1 was taken for one of ours: y = 19, 39, 49, 59, 79, 99 were excluded
    # (-1 + 20 q, -1 + 50 q, -1 + 100) from every vehicle's first selections.
    mac = SpsMac(MacConfig(), 2, rng_seed=0)
    feed(mac, 0, 10)
    assert as_set(mac.candidate_resources(10, 100, c_resel=100).s_a) == all_resources(10, 1, 100, 2)
    assert not mac.monitored(-1)


# (6) semi-persistence and reselection -----------------------------------------------------------------

def test_counter_decrements_per_transmission_and_reselects_at_zero():
    mac = SpsMac(MacConfig(prob_keep=0.0), 2, rng_seed=4)
    mac.grant(0, 300)
    start = mac.reservation
    counters, grants = [], []
    while mac.reservation is not None:
        counters.append(mac.reservation.counter)
        grants.append(mac.grant(mac.reservation.subframe, 300))
    assert counters == list(range(start.counter, 0, -1))
    assert [g.subframe for g in grants] == [start.subframe + 100 * j for j in range(start.counter)]
    assert [g.reservation_ms for g in grants] == [100] * (start.counter - 1) + [0]  # the last one releases
    mac.grant(grants[-1].subframe + 50, 300)
    assert mac.stats.selections == 2 and mac.reservation.counter in range(5, 16)


def test_keep_probability_at_counter_expiry():
    mac = SpsMac(MacConfig(prob_keep=0.6), 2, rng_seed=7)
    k, keeps, expiries = 0, 0, 0
    while expiries < 500:
        if mac.reservation is None:
            mac.grant(k, 300)
        res = mac.reservation
        g = mac.grant(res.subframe, 300)
        k = g.subframe + 1
        if res.counter == 1:
            expiries += 1
            if g.reservation_ms == 100:
                keeps += 1
                after = mac.reservation
                assert (after.subframe, after.subchannel) == (g.subframe + 100, res.subchannel)
                assert 5 <= after.counter <= 15
            else:
                assert mac.reservation is None
    # Binomial(500, 0.6): mean 300, sd ~11; 4.5 sd
    assert abs(keeps - 300) < 50 and mac.stats.keeps == keeps


def test_grant_unused_for_a_second_is_released():
    mac = SpsMac(MacConfig(), 2, rng_seed=0)
    mac.grant(0, 300)
    y = mac.reservation.subframe
    assert [g.subframe for k in range(1, 1200) if (g := mac.grant(k))] == [y]  # nothing more to send
    assert mac.reservation is None and mac.stats.released_unused == 1  # 36.321: no transmission in 1 s


# (7) one-shot -------------------------------------------------------------------------------------------

def test_one_shot_for_a_packet_no_reservation_serves_in_time():
    mac = SpsMac(MacConfig(rri_ms=100, t2=20), 2, rng_seed=2)
    mac.grant(1000, 300)
    y = mac.reservation.subframe
    assert 1001 <= y <= 1020
    assert [g.subframe for k in range(1001, y + 1) if (g := mac.grant(k))] == [y]
    counter = mac.reservation.counter
    # Arrives at y+10, deadline y+30, next reserved subframe y+100: one-shot, reservation 0 in its SCI.
    shots = [g for k in range(y + 10, y + 31) if (g := mac.grant(k, 300 if k == y + 10 else None))]
    assert len(shots) == 1 and shots[0].one_shot and shots[0].reservation_ms == 0
    assert y + 11 <= shots[0].subframe <= y + 30
    assert (mac.reservation.subframe, mac.reservation.counter) == (y + 100, counter)  # SPS untouched
    # Arrives at y+85, deadline y+105: the reservation at y+100 carries it.
    later = [g for k in range(y + 85, y + 106) if (g := mac.grant(k, 300 if k == y + 85 else None))]
    assert [(g.subframe, g.one_shot, g.reservation_ms) for g in later] == [(y + 100, False, 100)]
    assert mac.stats.one_shots == 1 and mac.reservation.counter == counter - 1


# (8) many vehicles --------------------------------------------------------------------------------------

def collision_rate(sensing, seed, n_vehicles=20, n_subchannels=2, duration=6000, warmup=1000):
    """Everyone hears everyone (perfect sensing, -80 dBm); a collision: two vehicles in one (subframe,
    subchannel). Periodic 100-ms packets with random offsets; returns collided / all transmissions."""
    macs = [SpsMac(MacConfig(sensing=sensing), n_subchannels, rng_seed=1000 * seed + i) for i in range(n_vehicles)]
    offsets = np.random.default_rng(seed).integers(0, 100, n_vehicles)
    total = collided = 0
    for k in range(duration):
        grants = {}
        for i, mac in enumerate(macs):
            g = mac.grant(k, 300 if k >= offsets[i] and (k - offsets[i]) % 100 == 0 else None)
            if g is not None:
                grants[i] = g
        used = np.array([g.subchannel for g in grants.values()], dtype=int)
        load = np.bincount(used, minlength=n_subchannels)
        if k >= warmup:
            total += len(used)
            collided += int((load[used] > 1).sum())
        rssi = 10 * np.log10(1e-11 + 1e-8 * load)
        scis = [(g.subchannel, 1, g.reservation_ms, g.priority, -80.0) for g in grants.values()]
        for i, mac in enumerate(macs):
            if i not in grants:  # half duplex
                mac.observe(k, rssi, scis)
    return collided, total


def test_sensing_reduces_collisions_against_random_selection():
    # 20 vehicles, the paper's 2 subchannels (200 resources per 100 ms): random selection collides with
    # probability ~1 - (1 - 1/200)^19 = 9 %; sensing leaves only reselections made before a neighbour's
    # fresh selection is first announced.
    sensed = [collision_rate(True, s) for s in (0, 1)]
    random = [collision_rate(False, s) for s in (0, 1)]
    rate_sensed = sum(c for c, _ in sensed) / sum(t for _, t in sensed)
    rate_random = sum(c for c, _ in random) / sum(t for _, t in random)
    assert 0.05 < rate_random < 0.14
    assert rate_sensed < 0.3 * rate_random


def test_a_candidate_with_nothing_monitored_ranks_with_the_best_known_not_below_it():
    """In the first 100 ms of a run the candidates y < 100 have no monitored instant y - 100 j. Given
    E = 0 they ranked before every sensed idle resource (at the noise floor, now that idle subframes
    are reported), so every early selection crowded into the window's near end (12 vehicles: two
    pairs collided for 1.4 s). With no information they take the lowest E known; ms -1 is before
    the run, not a monitored subframe of 0 mW."""
    mac = SpsMac(MacConfig(rri_ms=100, t2=100), 2, 1)
    feed(mac, 0, 50, rssi_dbm=lambda k: np.array([-98.0, -60.0 if k == 20 else -98.0]))
    e = 10 * np.log10(mac.average_s_rssi_mw(50))  # rows y = 51 .. 150
    assert np.allclose(e[:49], -98.0)  # y = 51 .. 99: nothing monitored, as good as the best known
    assert e[120 - 51, 1] == pytest.approx(-60.0)  # y = 120: its instant 20 was busy on subchannel 1
    assert np.allclose(np.delete(e[49:], 120 - 100, axis=0), -98.0)  # y = 100 .. 150 otherwise: idle
    picks = [as_set(mac.candidate_resources(50).s_b) for _ in range(50)]
    near = sum(y < 100 for p in picks for y, _ in p) / sum(len(p) for p in picks)
    assert 0.35 < near < 0.65  # 98 of the 198 idle-or-unknown candidates lie before y = 100


# (9) configuration --------------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("rri_ms", 10), ("rri_ms", 30), ("priority", 8), ("t1", 0), ("t1", 5), ("t2", 19), ("t2", 101),
    ("rsrp_threshold_dbm", float("nan")), ("prob_keep", 0.9), ("prob_keep", -0.1), ("subchannels_per_tx", 0),
    ("sensing_window_ms", 50), ("allowed_reservations_ms", (30,)), ("allowed_reservations_ms", ()),
])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        MacConfig(**{field: value})


def test_the_papers_10_ms_rri_only_behind_allow_nonstandard_rri():
    # 36.213 Table 14.2.1-2 starts at 20 ms: rri_ms = 10 is refused, naming the switch that allows it.
    with pytest.raises(ValueError, match="allow_nonstandard_rri = true"):
        MacConfig(rri_ms=10, t2=10)
    config = MacConfig(rri_ms=10, t2=10, allow_nonstandard_rri=True)
    assert 10 in config.allowed_reservations_ms and 10 not in MacConfig().allowed_reservations_ms
    for t2 in (11, 20):  # T2 <= RRI
        with pytest.raises(ValueError, match="t2 must be in 1..10"):
            MacConfig(rri_ms=10, t2=t2, allow_nonstandard_rri=True)
    with pytest.raises(ValueError, match="allow_nonstandard_rri must be a bool"):
        MacConfig(allow_nonstandard_rri="yes")
    # Semi-persistent every 10 ms on one subchannel, the SCI announcing 10 ms (code 13, reserved in the table).
    mac = SpsMac(config, 2, rng_seed=3)
    grants = [g for k in range(0, 300) if (g := mac.grant(k, 190 if k % 10 == 0 else None)) is not None]
    periodic = [g for g in grants if not g.one_shot]
    assert len(grants) == 30 and len({g.subchannel for g in periodic[:20]}) == 1
    assert np.all(np.diff([g.subframe for g in periodic[:20]]) == 10)
    assert all(g.reservation_ms in (10, 0) for g in grants) and periodic[0].reservation_ms == 10
    sci = Sci1(reservation_ms=10, riv=1, mcs=5)
    assert pack(sci, 2)[3:7].tolist() == [1, 1, 0, 1] and unpack(pack(sci, 2), 2) == sci


def test_t2_bounded_by_a_short_rri_and_pool_size_checked():
    with pytest.raises(ValueError, match="t2"):
        MacConfig(rri_ms=50, t2=60)
    MacConfig(rri_ms=50, t2=50)
    with pytest.raises(ValueError, match="n_subchannels"):
        SpsMac(MacConfig(subchannels_per_tx=3), 2, rng_seed=0)
    with pytest.raises(ValueError, match="s_rssi_dbm"):
        SpsMac(MacConfig(), 2, rng_seed=0).observe(0, [-100.0])


# (10) determinism, and the receiver's units ---------------------------------------------------------------

def run_one(seed):
    mac = SpsMac(MacConfig(prob_keep=0.4, t2=50), 2, rng_seed=seed)
    out = []
    for k in range(3000):
        g = mac.grant(k, 300 if k % 37 == 0 else None)
        if g is not None:
            out.append(g)
        mac.observe(k, np.array([-100.0 + (k % 7), -95.0]), [(k % 2, 1, 100, 0, -90.0)] if k % 13 == 0 else ())
    return out


def test_determinism_for_a_seed():
    assert run_one(11) == run_one(11)
    assert run_one(11) != run_one(12)


def test_sensing_report_keeps_the_s_rssi_in_milliwatts_and_gives_the_rsrp_in_dbm():
    class Sci:
        reservation_ms, priority = 100, 2

    class Decoded:
        subchannel, n_subchannels, sci, pssch_rsrp = 1, 1, Sci(), 1e-9

    class Reception:
        s_rssi = np.array([1e-10, 0.0])
        decoded = [Decoded()]

    s_rssi_mw, scis = sensing_report(Reception())
    assert s_rssi_mw.tolist() == [1e-10, 0.0]
    assert scis == [(1, 1, 100, 2, pytest.approx(-90.0))]
    # observe (dBm) and observe_mw keep the same sensing.
    a, b = SpsMac(MacConfig(), 2, 1), SpsMac(MacConfig(), 2, 1)
    a.observe_mw(5, s_rssi_mw, scis)
    b.observe(5, 10 * np.log10(np.maximum(s_rssi_mw, 1e-30)), scis)
    assert np.allclose(a.buffers.rssi_mw, b.buffers.rssi_mw, rtol=1e-12, atol=1e-29)  # 0 mW: -300 dBm
    assert np.array_equal(a.buffers.sci_rsrp, b.buffers.sci_rsrp) and np.array_equal(a.buffers.sci_len, b.buffers.sci_len)


def test_channel_busy_ratio_counts_subchannels_above_threshold_over_the_last_100_subframes():
    # 36.214 §5.1.30: CBR at n = share of (subframe, subchannel) in [n-100, n-1] whose S-RSSI exceeds
    # sl-ThresS-RSSI-CBR. Subchannel 0 busy (-80 dBm) in 30 of the 100 subframes, subchannel 1 never
    # (-100 dBm, below the -94 dBm threshold): 30 / 200. An older busy subframe is out of the window.
    mac = SpsMac(MacConfig(), 2, 1)
    assert np.isnan(mac.channel_busy_ratio(0))
    mac.observe(50, [-60.0, -60.0])  # outside [200, 299]
    for k in range(200, 300):
        mac.observe(k, [-80.0 if k % 10 < 3 else -100.0, -100.0])
    assert mac.channel_busy_ratio(300) == pytest.approx(30 / 200)
    # A subframe the vehicle transmitted in is not sensed and not counted.
    mac = SpsMac(MacConfig(cbr_threshold_dbm=-110.0), 2, 1)
    for k in range(100):
        mac.observe(k, [-100.0, -120.0])
    assert mac.channel_busy_ratio(100) == pytest.approx(0.5)


def test_warm_up_loads_every_kernel_a_vehicle_uses(tmp_path):
    # In a fresh process: after node.mac.warm_up, a vehicle's sensing (observe, and record_sensing with
    # the system level's column lists), semi-persistent and one-shot selections and the CBR load or
    # compile nothing more (the IQ vehicles warm up before subframe 0, node.process).
    script = """
import numpy as np
from numba.core.registry import CPUDispatcher
import node.mac as m
kernels = {name: f for name, f in vars(m).items() if isinstance(f, CPUDispatcher)}
m.warm_up(m.MacConfig(rri_ms=100, t2=100), 5)
loaded = {name: len(f.signatures) for name, f in kernels.items()}
buffers = m.SensingBuffers.empty(3, 1000, 5)
macs = [m.SpsMac(m.MacConfig(), 5, rng_seed=i, buffers=buffers, index=i) for i in range(3)]
for k in range(300):
    macs[0].grant(k, 190 if k % 100 == 7 else None)
    macs[1].grant(k, 190 if k == 150 else None)
    m.record_sensing(buffers, np.array([1, 2]), k, np.full((2, 5), 1e-10),
                     (np.array([1]), [k % 5], [1], [100], np.array([-80.0])))
    macs[2].observe(k, np.full(5, -100.0), [(k % 5, 1, 100, 0, -85.0)])
macs[1].candidate_resources(300, reservation_ms=0, c_resel=1)
macs[2].channel_busy_ratio(300)
assert {name: len(f.signatures) for name, f in kernels.items()} == loaded, loaded
print(sorted(name for name, n in loaded.items() if n))
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert result.returncode == 0, result.stderr
    assert "_record_sensing" in result.stdout and "_select_resources" in result.stdout
