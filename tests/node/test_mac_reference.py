"""The SPS MAC's compiled sensing (node.mac: record_sensing, 36.213 §14.1.1.6 steps 1-9, the 36.214
§5.1.30 CBR) against a reference written from the clauses, on random sensing histories.

The reference reads the history itself (what each vehicle heard in which subframe, which subframes it
transmitted in), not the MAC's ring buffers, so record_sensing is checked with it. It compares sets and
sums in its own order, so E is compared to 1e-12; S_B is checked as the lowest-E candidates of S_A in
the MAC's random order (the same Generator draw, from a copy of the MAC's RNG)."""
import copy
import math

import numpy as np
import pytest

from node.mac import P_STEP, RESERVATIONS_MS, MacConfig, SensingBuffers, SpsMac, record_sensing


class History:
    """Random sensing of `n_vehicles` over subframes 0 .. end-1, recorded through record_sensing into
    shared buffers, and kept as plain dicts for the reference."""

    def __init__(self, rng, n_vehicles, window_ms, n_subchannels, end, tx_probability):
        self.buffers = SensingBuffers.empty(n_vehicles, window_ms, n_subchannels)
        self.sent = [set() for _ in range(n_vehicles)]
        self.heard = [{} for _ in range(n_vehicles)]  # k -> (S-RSSI mW per subchannel, {first subchannel: SCI})
        floor = 10 ** rng.uniform(-12.5, -9.5)
        for k in range(end):
            transmitting = np.flatnonzero(rng.random(n_vehicles) < tx_probability)
            for v in transmitting.tolist():
                self.buffers.transmitted(v, k)
                self.sent[v].add(k)
            listeners = np.flatnonzero(rng.random(n_vehicles) < 0.95)  # the rest: k not reported
            rssi = np.where(rng.random((len(listeners), n_subchannels)) < 0.5, floor,  # idle: the exact floor
                            10 ** rng.uniform(-13, -6, (len(listeners), n_subchannels)))
            scis = []
            for i, v in enumerate(listeners.tolist()):
                for first in rng.choice(n_subchannels, min(n_subchannels, rng.choice((0, 0, 0, 1, 2))),
                                        replace=False).tolist():
                    length = int(rng.integers(1, n_subchannels - first + 1))
                    reservation = int(rng.choice((0, 10, 20, 50, 100, 100, 100, 200, 500, 1000)))
                    scis.append((v, first, length, reservation, float(rng.uniform(-125.0, -60.0))))
            record_sensing(self.buffers, listeners, k, rssi,
                           tuple(np.array(c) for c in zip(*scis)) if scis else None)
            for i, v in enumerate(listeners.tolist()):
                if k not in self.sent[v]:  # half duplex: a transmitting vehicle senses nothing
                    self.heard[v][k] = (rssi[i], {s[1]: s[2:] for s in scis if s[0] == v})


def reference(history, v, config, n_subchannels, n, p_tx, c_resel):
    """(S_A, Th, E) of vehicle v for a selection in subframe n, from 36.213 §14.1.1.6 steps 1-8 as
    written (with this project's simplifications, node.mac's docstring)."""
    w, width = config.sensing_window_ms, config.subchannels_per_tx
    step = p_tx or P_STEP  # P'_rsvp_TX
    ys = range(n + config.t1, n + config.t2 + 1)  # step 1
    xs = range(n_subchannels - width + 1)
    everything = [(y, x) for y in ys for x in xs]
    window = range(max(n - w, 0), n)  # step 2: t_{n-10 P_step} .. t_{n-1}, from the first subframe on
    heard = {m: history.heard[v][m] for m in window if m in history.heard[v]}

    def reserves(y, t):  # R_{x,y} stands for y + j P'_TX = t, j = 0 .. C_resel - 1
        return 0 <= t - y < c_resel * step and (t - y) % step == 0

    # Step 5: a subframe z we transmitted in, projected by every allowed period P_step k, q = 1 .. Q.
    half_duplex = set()
    for z in (z for z in window if z in history.sent[v]):
        for period in config.allowed_reservations_ms:
            q_max = P_STEP // period if period < P_STEP and n - z <= period else 1
            half_duplex |= {y for y in ys for q in range(1, q_max + 1) if reserves(y, z + period * q)}
    # Step 6: an SCI received in m, reserving P_RX, its resources m + q P_RX, q = 1 .. Q.
    reservations = []  # (PSSCH-RSRP, the candidates its reservation overlaps)
    for m, (_, scis) in heard.items():
        for first, (length, p_rx, rsrp) in scis.items():
            if p_rx == 0:
                continue
            q_max = P_STEP // p_rx if p_rx < P_STEP and n - m <= p_rx else 1
            overlapped = {(y, x) for q in range(1, q_max + 1) for y in ys if reserves(y, m + q * p_rx)
                          for x in xs if x < first + length and first < x + width}
            if overlapped:
                reservations.append((rsrp, overlapped))
    # Steps 4 and 7: Th from the configured value in 3 dB steps until 20 % remain, or until no
    # reservation above Th is left to exclude anything.
    need = math.ceil(0.2 * len(everything))
    threshold = config.rsrp_threshold_dbm
    while True:
        excluded = set().union(*(c for rsrp, c in reservations if rsrp > threshold))
        s_a = [(y, x) for y, x in everything if y not in half_duplex and (y, x) not in excluded]
        if len(s_a) >= need or not any(rsrp > threshold for rsrp, _ in reservations):
            break
        threshold += 3.0
    s_a = s_a or everything
    # Step 8: the linear mean S-RSSI over the monitored y - P j (P = P_step, or P'_TX if P_TX < 100).
    period = P_STEP if p_tx >= P_STEP or p_tx == 0 else p_tx
    e = {}
    for y, x in everything:
        samples = [heard[t][0][x + i] for t in range(y - period, n - w - 1, -period) if t in heard
                   for i in range(width)]
        e[y, x] = sum(samples) / len(samples) if samples else None
    known = [value for value in e.values() if value is not None]
    return s_a, threshold, {c: (value if value is not None else min(known, default=0.0)) for c, value in e.items()}


def reference_s_b(s_a, e, rng, y0, n_x):
    """Step 9: the ceil(0.2 M_total) candidates of S_A with the lowest E, equals at random: by the lower
    of a uniform draw per candidate (rng: one per candidate, in flat order (y - y0) n_x + x)."""
    keys = rng.random(len(e))
    return sorted(sorted(s_a, key=lambda c: (e[c], keys[(c[0] - y0) * n_x + c[1]]))[:math.ceil(0.2 * len(e))])


def reference_cbr(history, v, n_subchannels, k, threshold_dbm):
    """36.214 §5.1.30: busy share of the (subframe, subchannel) in k-100 .. k-1 that v sensed."""
    rows = [history.heard[v][m][0] for m in range(max(k - 100, 0), k) if m in history.heard[v]]
    if not rows:
        return math.nan
    return sum(int(r > 10 ** (threshold_dbm / 10)) for row in rows for r in row) / (len(rows) * n_subchannels)


def random_case(seed):
    rng = np.random.default_rng(seed)
    n_subchannels = int(rng.integers(1, 6))
    rri = int(rng.choice((10, 20, 50, 100, 100, 200, 1000)))  # 10: the paper's non-standard RRI
    t1 = int(rng.integers(1, 5))
    config = MacConfig(
        rri_ms=rri, t1=t1, t2=int(rng.integers(t1, 11) if rri == 10 else rng.integers(20, min(100, rri) + 1)),
        allow_nonstandard_rri=rri == 10,
        subchannels_per_tx=int(rng.integers(1, n_subchannels + 1)),
        sensing_window_ms=int(rng.choice((100, 300, 1000))), rsrp_threshold_dbm=float(rng.uniform(-128, -95)),
        cbr_threshold_dbm=float(rng.uniform(-120, -80)),
        allowed_reservations_ms=None if rng.random() < 0.7 else
        tuple(sorted(rng.choice(RESERVATIONS_MS, 3, replace=False).tolist())))
    w = config.sensing_window_ms
    n = int(rng.choice((w // 3, w - 1, w, w + 37, 2 * w + 5, 3 * w)))  # the first window too
    history = History(rng, 3, w, n_subchannels, n, tx_probability=float(rng.choice((0.01, 0.03, 0.1))))
    return rng, config, n_subchannels, n, history


@pytest.mark.parametrize("seed", range(24))
def test_candidate_resources_and_cbr_match_the_clause_reference(seed):
    rng, config, n_subchannels, n, history = random_case(seed)
    for v in range(3):
        mac = SpsMac(config, n_subchannels, rng_seed=seed * 10 + v, buffers=history.buffers, index=v)
        cbr = mac.channel_busy_ratio(n)
        expected_cbr = reference_cbr(history, v, n_subchannels, n, config.cbr_threshold_dbm)
        assert cbr == expected_cbr or (math.isnan(cbr) and math.isnan(expected_cbr))
        for p_tx, c_resel in ((config.rri_ms, 10 * int(rng.integers(5, 16))), (0, 1)):
            draws = copy.deepcopy(mac._rng)
            report = mac.candidate_resources(n, p_tx, c_resel)
            s_a, threshold, e = reference(history, v, config, n_subchannels, n, p_tx, c_resel)
            assert [tuple(r) for r in report.s_a.tolist()] == s_a
            assert report.threshold_dbm == threshold
            e_mac = mac.average_s_rssi_mw(n, p_tx)
            ys = range(n + config.t1, n + config.t2 + 1)
            np.testing.assert_allclose(e_mac, [[e[y, x] for x in range(e_mac.shape[1])] for y in ys], rtol=1e-12,
                                       atol=1e-15 * history.buffers.rssi_mw[v].max())
            # Step 9 on the MAC's own E (sums in another order may differ in the last bit, and E ties
            # are common: idle subframes sit at one noise floor).
            e_mac_shape_x = e_mac.shape[1]
            e_mac = {(y, x): e_mac[i, x] for i, y in enumerate(ys) for x in range(e_mac.shape[1])}
            assert [tuple(r) for r in report.s_b.tolist()] == reference_s_b(s_a, e_mac, draws, n + config.t1,
                                                                            e_mac_shape_x)
            assert mac._rng.random() == draws.random()  # the same draws, no more
