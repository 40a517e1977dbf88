"""C-V2X sidelink transmission mode 4 MAC: sensing-based semi-persistent scheduling (SPS).

A pure functional core (no socket, clock or file): the node reports what it sensed in each subframe
(`observe`) and asks, once per subframe before building TX_k, whether and where to transmit (`grant`).

What it implements, and from where:
- Candidate resources, exclusion and ranking: 36.213 §14.1.1.6 (full sensing, not partial sensing).
  Candidates R_{x,y}: L_subCH contiguous subchannels in a subframe y of [n+T1, n+T2] (step 1), with
  T1 <= 4 and 20 <= T2 <= 100 (no T2min configured); sensing window t_{n-10 P_step} .. t_{n-1},
  P_step = 100 (FDD, Table 14.1.1-1) (step 2). Step 5: a subframe z we transmitted in excludes y if
  y + j P'_TX = z + P_step k q for j < C_resel, k in the allowed reservation periods, q = 1..Q
  (Q = 1/k if k < 1 and n - z <= P_step k, else 1). Step 6: an SCI received in m with reservation
  P_RX and PSSCH-RSRP above Th excludes R_{x,y} if R_{x, y + j P'_TX} overlaps the same subchannels in
  m + q P_RX (q = 1..Q, Q = 100/P_RX if P_RX < 100 ms and n - m <= P_RX, else 1). Step 7: fewer than
  20 % of M_total left -> Th += 3 dB and redo. Steps 8-9: S_B = the ceil(0.2 M_total) candidates of
  lowest E_{x,y}, the linear mean S-RSSI of subchannels x..x+L-1 over the monitored subframes
  y - P_step j (P_TX >= 100 ms) or y - P'_TX j (P_TX < 100 ms). C_resel = 10 * counter (§14.1.1.4B),
  1 for a one-shot. Reserved subframes y + j P'_TX, P'_TX = P_step P_TX / 100 (§14.1.1.4B).
- Semi-persistence: 36.321 §5.14.1.1 (Rel-14). SL_RESOURCE_RESELECTION_COUNTER is drawn uniformly
  from [5, 15] for P_TX >= 100 ms, [10, 30] for 50 ms, [25, 75] for 20 ms (the same as NR's
  [5, 15] * ceil(100 / max(20, P_TX)), 38.321 §5.22.1.1), and decremented once per transmission of a
  MAC PDU on the grant. At the transmission with counter 1 the MAC draws u ~ U[0, 1]: u <=
  probResourceKeep keeps the resource (new counter), otherwise that transmission's SCI carries
  reservation 0 and the grant is released, so the next packet triggers a new selection. The grant is
  also released when it carried nothing for 1 s. The MAC picks uniformly from S_B.
  (36.321 itself is not in the project's reference store: the ranges, the keep rule and the 1 s rule
  are 36.321 v14 as recalled; the ranges agree with the 38.321 formula, which was read.)
- One-shot: a packet that no reservation can carry within its latency budget (its next reserved
  subframe is after arrival + T2) gets a single-MAC-PDU selection, reservation 0 in its SCI
  (36.321 §5.14.1.1 "transmission(s) corresponding to a single MAC PDU"). A packet arriving with no
  configured grant triggers a new semi-persistent selection instead (the trigger "no configured
  sidelink grant"); its first reserved subframe lies in [n+T1, n+T2], so it always fits.

Units: `observe` takes S-RSSI per subchannel in dBm and PSSCH-RSRP in dBm (the radio's |sample|^2 unit
is 1 mW: `observe_mw` takes a receiver's S-RSSI as it is, `sensing_report`). Subframes are integers, 1 ms each.

Simplifications:
- no HARQ blind retransmission (SF_gap = 0): every resource is one single-subframe R_{x,y};
- every subframe is in the pool (t_k^SL = k: no SLSS subframes, bitmap all ones, FDD);
- one RSRP threshold for every (prio_TX, prio_RX) pair instead of the 64-entry Th_{a,b} table;
- step 5 applies to our own transmissions only: a subframe never reported (before the MAC started,
  or skipped by the caller) is not treated as unmonitored, it just gives no SCI and no S-RSSI
  sample; a candidate with no S-RSSI sample at all (the first 100 ms) gets the lowest E of the
  others, so it ranks with the best known, ties at random (the vehicle reports every subframe it did
  not transmit in, idle ones at the receiver's noise floor, node.stack.VehicleStack.hear);
- if raising Th cannot free 20 % (half duplex alone excludes too much) S_B is what is left, and if
  nothing is left every candidate; ties in E are broken at random;
- a newer packet replaces one still waiting (status updates: only the newest is worth sending);
- L_subCH is fixed by the configuration (no check that a packet fits it), no CBR/CR congestion
  control, no sl-ReselectAfter, no re-evaluation or pre-emption (Rel-16);
- T2 <= RRI for RRI < 100 ms: 36.213 only asks T2 to meet the latency requirement, and a packet made
  every RRI must go before the next one;
- 10 ms is not an LTE reservation period (Table 14.2.1-2 starts at 20 ms), so rri_ms rejects it,
  unless `allow_nonstandard_rri` (NOT 3GPP: the paper's §4 highway): then rri_ms = 10 with
  T1 <= T2 <= 10, the SCI carries it in a code the table leaves reserved (radio.sidelink.sci), the
  counter is drawn from [25, 75] (the 38.321 formula, which floors the RRI at 20 ms), and 10 ms joins
  the periods step 5 projects our own transmissions by (unless allowed_reservations_ms is given).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np
from numba import njit

from radio.channel.link import dbm_to_mw
from radio.sidelink.sci import NONSTANDARD_RESERVATION_CODE_TO_MS, STANDARD_RESERVATION_CODE_TO_MS

P_STEP = 100  # Table 14.1.1-1, FDD
CBR_WINDOW_MS = 100  # 36.214 §5.1.30: CBR over subframes [n-100, n-1]
RESERVATIONS_MS = tuple(sorted(ms for ms in STANDARD_RESERVATION_CODE_TO_MS.values() if ms))  # Table 14.2.1-2: 20, 50, 100..1000
NONSTANDARD_RESERVATIONS_MS = tuple(sorted(NONSTANDARD_RESERVATION_CODE_TO_MS.values()))  # 10: allow_nonstandard_rri
UNUSED_RELEASE_MS = 1000  # 36.321 §5.14.1.1: no transmission on the grant during the last second


def counter_range(rri_ms: int) -> tuple[int, int]:
    """SL_RESOURCE_RESELECTION_COUNTER interval for a reservation interval (36.321 §5.14.1.1)."""
    scale = math.ceil(P_STEP / max(20, rri_ms))  # 1 for >= 100 ms, 2 for 50 ms, 5 for 20 ms
    return 5 * scale, 15 * scale


@dataclass(frozen=True)
class MacConfig:
    """SPS parameters (36.213 §14.1.1.6, 36.321 §5.14.1.1); t1, t2 in subframes, powers in dBm."""

    rri_ms: int = 100  # P_rsvp_TX, resource reservation interval
    priority: int = 0  # SCI priority field, '000' = priority 1
    t1: int = 1  # selection window start n+T1: 1 <= T1 <= 4 (>= 1: TX_k is built when grant(k) returns)
    t2: int = 100  # selection window end n+T2 and latency budget: 20 <= T2 <= 100, T2 <= RRI if RRI < 100
    rsrp_threshold_dbm: float = -110.0  # Th at the start of step 4
    prob_keep: float = 0.0  # probResourceKeep, 0 .. 0.8
    sensing: bool = True  # False: uniform random selection over all candidates (the baseline)
    subchannels_per_tx: int = 1  # L_subCH
    sensing_window_ms: int = 10 * P_STEP  # step 2: t_{n-10 P_step} .. t_{n-1}
    # restrictResourceReservationPeriod (step 5); None: every period of Table 14.2.1-2, and 10 ms with
    # allow_nonstandard_rri
    allowed_reservations_ms: tuple[int, ...] | None = None
    cbr_threshold_dbm: float = -94.0  # sl-ThresS-RSSI-CBR (36.331: -112..-16 dBm in 2 dB steps)
    allow_nonstandard_rri: bool = False  # NOT 3GPP: rri_ms = 10 (the paper's §4), T2 <= 10

    def __post_init__(self) -> None:
        periods = RESERVATIONS_MS + (NONSTANDARD_RESERVATIONS_MS if self.allow_nonstandard_rri is True else ())
        if self.allowed_reservations_ms is None:
            object.__setattr__(self, "allowed_reservations_ms", tuple(sorted(periods)))
        valid_rri = self.rri_ms in periods
        short = valid_rri and self.rri_ms < min(RESERVATIONS_MS)  # the non-standard 10 ms
        t2_min, t2_max = (self.t1, self.rri_ms) if short else (20, min(100, self.rri_ms) if valid_rri else 100)
        rri_rule = (f"must be one of {periods} (36.213 Table 14.2.1-2, and the non-standard {NONSTANDARD_RESERVATIONS_MS})"
                    if self.allow_nonstandard_rri is True else f"must be one of {RESERVATIONS_MS} (36.213 Table "
                    f"14.2.1-2), or {NONSTANDARD_RESERVATIONS_MS} with allow_nonstandard_rri = true (not 3GPP)")
        checks = (
            ("allow_nonstandard_rri", isinstance(self.allow_nonstandard_rri, bool), "must be a bool"),
            ("rri_ms", valid_rri, rri_rule),
            ("priority", 0 <= self.priority <= 7, "must be in 0..7"),
            ("t1", 1 <= self.t1 <= 4, "must be in 1..4"),
            ("t2", t2_min <= self.t2 <= t2_max,
             f"must be in {t2_min}..{t2_max} (T1..RRI for the non-standard RRI)" if short else
             f"must be in 20..{t2_max} (100, or the RRI if shorter)"),
            ("rsrp_threshold_dbm", math.isfinite(self.rsrp_threshold_dbm), "must be finite"),
            ("prob_keep", 0.0 <= self.prob_keep <= 0.8, "must be in 0..0.8 (probResourceKeep)"),
            ("sensing", isinstance(self.sensing, bool), "must be a bool"),
            ("subchannels_per_tx", self.subchannels_per_tx >= 1, "must be at least 1"),
            ("sensing_window_ms", self.sensing_window_ms >= P_STEP, f"must be at least {P_STEP}"),
            ("allowed_reservations_ms", len(self.allowed_reservations_ms) > 0
             and all(p in periods for p in self.allowed_reservations_ms),
             f"must be a non-empty subset of {periods}"),
        )
        for name, ok, message in checks:
            if not ok:
                raise ValueError(f"MacConfig.{name} {message}, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class Grant:
    """Transmit in `subframe` on subchannels subchannel .. subchannel + n_subchannels - 1."""

    subframe: int
    subchannel: int
    n_subchannels: int
    reservation_ms: int  # the SCI's resource reservation: the RRI, or 0 (one-shot, or last use)
    priority: int
    one_shot: bool


@dataclass(frozen=True)
class Reservation:
    """The configured sidelink grant: its next reserved subframe and the reselection counter."""

    subframe: int
    subchannel: int
    n_subchannels: int
    counter: int


@dataclass(frozen=True)
class CandidateReport:
    """36.213 §14.1.1.6 at subframe n: S_A after exclusion, S_B reported, rows (subframe, subchannel)."""

    s_a_mask: np.ndarray  # per flat candidate (y - n - T1) n_x + x, whether it is in S_A
    s_b: np.ndarray
    threshold_dbm: float  # Th after the 3 dB steps
    m_total: int
    y0: int  # n + T1
    n_x: int  # candidate subchannels per subframe

    @property
    def s_a(self) -> np.ndarray:
        """S_A as rows (subframe, subchannel): worked out when asked (a selection needs only S_B)."""
        return _resource_rows(self.y0, self.n_x, np.flatnonzero(self.s_a_mask))


@dataclass
class MacStats:
    """Event counts of one MAC, for results and tests."""

    selections: int = 0  # semi-persistent selections
    one_shots: int = 0
    keeps: int = 0  # counter expiries that kept the resource
    reselections: int = 0  # counter expiries that released it
    released_unused: int = 0
    dropped: int = 0  # packets that missed their deadline (only if grant() skipped subframes)


@dataclass(frozen=True)
class SensingBuffers:
    """What the MAC remembers of its sensing window (36.213 §14.1.1.6 step 2): ring buffers, row k % w,
    a row holding subframe k's sensing only if its sensed_k is k (-1: never). The leading axis is one
    per vehicle: a lone SpsMac has its own (1, ...) buffers, the system level keeps every vehicle's in
    one array and writes a subframe's sensing for all of them at once (`record_sensing`)."""

    sensed_k: np.ndarray  # (V, w) int64: the subframe a row's sensing is of
    tx_k: np.ndarray  # (V, w) int64: the subframe a row's own transmission was in
    rssi_mw: np.ndarray  # (V, w, n_subchannels) S-RSSI, linear
    sci_len: np.ndarray  # (V, w, n_subchannels) L_subCH of an SCI starting in the subchannel, 0 = none
    sci_rsv: np.ndarray  # (V, w, n_subchannels) its reservation (ms)
    sci_rsrp: np.ndarray  # (V, w, n_subchannels) its PSSCH-RSRP (dBm)

    @classmethod
    def empty(cls, n_vehicles: int, window_ms: int, n_subchannels: int) -> "SensingBuffers":
        shape = (n_vehicles, window_ms, n_subchannels)
        return cls(np.full(shape[:2], -1, np.int64), np.full(shape[:2], -1, np.int64), np.zeros(shape),
                   np.zeros(shape, np.int64), np.zeros(shape, np.int64), np.full(shape, -np.inf))

    def transmitted(self, vehicle: int, k: int) -> None:
        """Vehicle `vehicle` transmitted in subframe k: its row k % w holds that, and no sensing of k."""
        row = k % self.sensed_k.shape[1]
        self.tx_k[vehicle, row], self.sensed_k[vehicle, row] = k, -1


_NO_SCI = (np.zeros(0, np.int64),) * 4 + (np.zeros(0),)


def record_sensing(buffers: SensingBuffers, vehicles, k: int, s_rssi_mw, scis=None) -> None:
    """Subframe k's sensing of `vehicles` (indices into the buffers' first axis): S-RSSI per subchannel
    (len(vehicles), n_subchannels) in mW and the SCIs they decoded, scis = (vehicle, subchannel, L_subCH,
    reservation_ms, pssch_rsrp_dbm) arrays. A vehicle that transmitted in k senses nothing (half duplex)."""
    if scis is None or not len(scis[0]):
        scis = _NO_SCI
    vehicle, subchannel, length, reservation = (np.asarray(a, np.int64) for a in scis[:4])
    _record_sensing(buffers.sensed_k, buffers.tx_k, buffers.rssi_mw, buffers.sci_len, buffers.sci_rsv,
                    buffers.sci_rsrp, k, np.asarray(vehicles, np.int64), np.asarray(s_rssi_mw, np.float64),
                    vehicle, subchannel, length, reservation, np.asarray(scis[4], np.float64))


@njit(cache=True)
def _record_sensing(sensed_k, tx_k, rssi_mw, sci_len, sci_rsv, sci_rsrp, k, vehicles, s_rssi_mw,
                    sci_vehicle, sci_subchannel, sci_length, sci_reservation, sci_rsrp_dbm):
    """record_sensing into ring row k % w: the listeners' S-RSSI (their old SCIs cleared), then the SCIs."""
    row = k % sensed_k.shape[1]
    for i in range(vehicles.size):
        v = vehicles[i]
        if tx_k[v, row] != k:
            sensed_k[v, row] = k
            rssi_mw[v, row] = s_rssi_mw[i]
            sci_len[v, row] = 0
    for i in range(sci_vehicle.size):
        v, x = sci_vehicle[i], sci_subchannel[i]
        if tx_k[v, row] != k:
            sci_len[v, row, x], sci_rsv[v, row, x], sci_rsrp[v, row, x] = (
                sci_length[i], sci_reservation[i], sci_rsrp_dbm[i])


def warm_up(config: MacConfig, n_subchannels: int) -> None:
    """Load the MAC's compiled kernels (compile them, with numba's cache cold: ~20 s) with a throw-away
    MAC: numba does that at a function's first call, which belongs to a vehicle's start-up (the IQ
    vehicles' turn-taking warm-up, node.process), not to its first selection in the run."""
    mac = SpsMac(config, n_subchannels, rng_seed=0)
    mac.observe(0, np.full(n_subchannels, -100.0), [(0, config.subchannels_per_tx, config.rri_ms, 0, -90.0)])
    mac.grant(1, 1)  # a selection: 36.213 §14.1.1.6 steps 1-9
    mac.channel_busy_ratio(2)
    channel_busy_ratios(mac.buffers, [0], 2, [mac.cbr_threshold_mw])


def sensing_report(reception) -> tuple[np.ndarray, list[tuple[int, int, int, int, float]]]:
    """(S-RSSI per subchannel in mW, SCIs with their PSSCH-RSRP in dBm) of a
    radio.sidelink.receiver.SubframeReception, whose powers are linear in |sample|^2 = mW; for
    `SpsMac.observe_mw(k, *sensing_report(reception))`."""
    scis = [(d.subchannel, d.n_subchannels, d.sci.reservation_ms, d.sci.priority,
             10 * math.log10(d.pssch_rsrp) if d.pssch_rsrp > 0 else -math.inf) for d in reception.decoded]
    return np.asarray(reception.s_rssi, dtype=np.float64).ravel(), scis


class SpsMac:
    """Sensing-based SPS of one vehicle (36.213 §14.1.1.6, 36.321 §5.14.1.1); randomness from one seed."""

    def __init__(self, config: MacConfig, n_subchannels: int, rng_seed: int,
                 buffers: SensingBuffers | None = None, index: int = 0):
        if n_subchannels < config.subchannels_per_tx:
            raise ValueError(f"n_subchannels {n_subchannels} is below MacConfig.subchannels_per_tx "
                             f"{config.subchannels_per_tx}")
        self.config = config
        self.n_subchannels = n_subchannels
        self.stats = MacStats()
        self._rng = np.random.default_rng(rng_seed)
        w = config.sensing_window_ms
        # The sensing window's ring buffers (SensingBuffers): this vehicle's own, or its row of shared ones.
        if buffers is None:
            buffers, index = SensingBuffers.empty(1, w, n_subchannels), 0
        if buffers.rssi_mw.shape[1:] != (w, n_subchannels):
            raise ValueError(f"buffers hold {buffers.rssi_mw.shape[1:]} (window, subchannels), the MAC needs "
                             f"({w}, {n_subchannels})")
        self.buffers, self.index = buffers, index
        self._sensed_k, self._tx_k = buffers.sensed_k[index], buffers.tx_k[index]
        self._rssi_mw, self._sci_len = buffers.rssi_mw[index], buffers.sci_len[index]
        self._sci_rsv, self._sci_rsrp = buffers.sci_rsv[index], buffers.sci_rsrp[index]
        self._step = config.rri_ms  # P'_rsvp_TX (P_step = 100)
        self._allowed = np.array(config.allowed_reservations_ms, np.int64)
        self.cbr_threshold_mw = 10.0 ** (config.cbr_threshold_dbm / 10.0)
        self._next: int | None = None  # next reserved subframe of the configured grant
        self._subchannel = 0
        self._counter = 0
        self._last_used = 0
        self._pending: int | None = None  # arrival subframe of the packet waiting for a resource
        self._one_shot: tuple[int, int] | None = None

    # -- sensing input ---------------------------------------------------------------------------

    def observe(self, k: int, s_rssi_dbm, scis: Iterable[tuple[int, int, int, int, float]] = ()) -> None:
        """Record subframe k's S-RSSI per subchannel (dBm) and decoded SCIs (subchannel, n_subchannels,
        reservation_ms, priority, pssch_rsrp_dbm). Ignored for a subframe we transmitted in (half duplex)."""
        s = np.asarray(s_rssi_dbm, dtype=float)
        if s.shape != (self.n_subchannels,):
            raise ValueError(f"s_rssi_dbm must have {self.n_subchannels} entries, got shape {s.shape}")
        self.observe_mw(k, dbm_to_mw(s), scis)

    def observe_mw(self, k: int, s_rssi_mw, scis: Iterable[tuple[int, int, int, int, float]] = ()) -> None:
        """`observe` with the S-RSSI in mW, as a receiver measures it (sensing_report)."""
        s = np.asarray(s_rssi_mw, dtype=np.float64)
        if s.shape != (self.n_subchannels,):
            raise ValueError(f"s_rssi_mw must have {self.n_subchannels} entries, got shape {s.shape}")
        scis = list(scis)
        for subchannel, length, _reservation_ms, _priority, _rsrp_dbm in scis:  # one Th for every priority
            if not (0 <= subchannel and length >= 1 and subchannel + length <= self.n_subchannels):
                raise ValueError(f"SCI allocation {subchannel}+{length} is outside {self.n_subchannels} subchannels")
        columns = tuple(zip(*scis)) if scis else None
        record_sensing(self.buffers, [self.index], k, s[None, :],
                       None if columns is None else ([self.index] * len(scis), columns[0], columns[1], columns[2],
                                                     columns[4]))

    def channel_busy_ratio(self, k: int) -> float:
        """CBR at subframe k (36.214 §5.1.30): the share of the pool's subchannels whose S-RSSI exceeded
        cbr_threshold_dbm over the subframes k-100 .. k-1 this vehicle sensed (not its own transmissions,
        which it could not measure); NaN if it sensed none."""
        return _busy_ratio(self._sensed_k, self._rssi_mw, k, self.cbr_threshold_mw)

    def monitored(self, k: int) -> bool:
        """Whether subframe k's sensing is held (observed, not ours, still within the window)."""
        return k >= 0 and bool(self._sensed_k[k % self.config.sensing_window_ms] == k)

    @property
    def reservation(self) -> Reservation | None:
        if self._next is None:
            return None
        return Reservation(self._next, self._subchannel, self.config.subchannels_per_tx, self._counter)

    # -- per-subframe grant ----------------------------------------------------------------------

    def grant(self, k: int, packet_bytes: int | None = None) -> Grant | None:
        """Whether and where to transmit in subframe k; packet_bytes: the size of a packet that arrived
        in k (None: none). Call once per subframe, before building TX_k."""
        cfg = self.config
        if self._next is not None and self._next < k:  # reserved subframes grant() was not called for
            self._next += -(-(k - self._next) // self._step) * self._step
        if self._pending is not None and k > self._pending + cfg.t2:
            self._pending, self._one_shot = None, None
            self.stats.dropped += 1
        if packet_bytes is not None:
            self._pending = k
            if self._one_shot is None:
                if self._next is None:
                    self._select_semi_persistent(k)
                elif self._next > k + cfg.t2:
                    report = self.candidate_resources(k, reservation_ms=0, c_resel=1)
                    y, x = report.s_b[self._rng.integers(len(report.s_b))]
                    self._one_shot = (int(y), int(x))
                    self.stats.one_shots += 1
        out = None
        if self._one_shot is not None and self._one_shot[0] == k:
            out = Grant(k, self._one_shot[1], cfg.subchannels_per_tx, 0, cfg.priority, True)
            self._one_shot, self._pending = None, None
        if self._next == k:
            if out is None and self._pending is not None:
                out = self._use_reservation(k)
            elif k - self._last_used >= UNUSED_RELEASE_MS:
                self._next = None
                self.stats.released_unused += 1
            if self._next is not None:
                self._next += self._step
        if out is not None:
            self.buffers.transmitted(self.index, k)
        return out

    def only_waits(self, d: int) -> bool:
        """Whether a packet arriving in subframe d (no call of grant before it) would only wait for the
        configured grant's next reserved subframe: grant(d, size) would set it pending and do nothing
        else (no selection, no one-shot, no transmission in d), so a caller may hand it over late, in
        that reserved subframe, before that subframe's own call (node.stack.VehicleStack.wakeup)."""
        return (self._one_shot is None and self._pending is None and self._next is not None
                and d < self._next <= d + self.config.t2)

    def next_event(self, k: int) -> int | None:
        """The first subframe >= k at which `grant` acts without a new packet (a reserved subframe, a
        one-shot's); None: none. grant(k', None) for any k' before it changes nothing that a later call
        would not see the same way (a late reserved subframe is caught up, a lapsed packet dropped), so
        a caller with no packet may skip to it."""
        event = self._next
        if self._one_shot is not None and (event is None or self._one_shot[0] < event):
            event = self._one_shot[0]
        return None if event is None else max(event, k)

    def _use_reservation(self, k: int) -> Grant:
        """Transmit on the configured grant; counter and keep/reselect per 36.321 §5.14.1.1."""
        cfg = self.config
        reservation_ms = cfg.rri_ms
        self._counter -= 1
        if self._counter == 0:
            if self._rng.random() <= cfg.prob_keep:
                self._counter = self._draw_counter()
                self.stats.keeps += 1
            else:
                reservation_ms = 0  # the last transmission announces no further reservation
                self.stats.reselections += 1
        out = Grant(k, self._subchannel, cfg.subchannels_per_tx, reservation_ms, cfg.priority, False)
        if reservation_ms == 0:
            self._next = None
        self._pending = None
        self._last_used = k
        return out

    def _draw_counter(self) -> int:
        lo, hi = counter_range(self.config.rri_ms)
        return int(self._rng.integers(lo, hi + 1))

    def _select_semi_persistent(self, n: int) -> None:
        self._counter = self._draw_counter()
        report = self.candidate_resources(n, reservation_ms=self.config.rri_ms, c_resel=10 * self._counter)
        y, x = report.s_b[self._rng.integers(len(report.s_b))]
        self._next, self._subchannel, self._last_used = int(y), int(x), n
        self.stats.selections += 1

    # -- 36.213 §14.1.1.6 ------------------------------------------------------------------------

    def candidate_resources(self, n: int, reservation_ms: int | None = None, c_resel: int = 1) -> CandidateReport:
        """S_A and S_B for a selection requested in subframe n (36.213 §14.1.1.6 steps 1-9) with
        P_rsvp_TX = reservation_ms (default the configured RRI; 0 = one-shot) and C_resel."""
        cfg = self.config
        p_tx = cfg.rri_ms if reservation_ms is None else reservation_ms
        step = p_tx if p_tx else P_STEP  # P'_rsvp_TX; a one-shot has C_resel = 1, so only j = 0 counts
        n_x = self.n_subchannels - cfg.subchannels_per_tx + 1
        y0, n_y = n + cfg.t1, cfg.t2 - cfg.t1 + 1  # step 1: R_{x,y}, y = n+T1 .. n+T2, flat (y - y0) n_x + x
        m_total = n_y * n_x
        if not cfg.sensing:
            every = np.ones(m_total, np.bool_)
            return CandidateReport(every, _resource_rows(y0, n_x, np.arange(m_total)), cfg.rsrp_threshold_dbm, m_total,
                                   y0, n_x)
        period = P_STEP if p_tx >= P_STEP or p_tx == 0 else p_tx  # step 8's
        # Steps 5-9 in one compiled call; ties in E at random: by a uniform key per candidate.
        s_a, chosen, threshold = _select_resources(
            self._tx_k, self._sensed_k, self._rssi_mw, self._sci_len, self._sci_rsv, self._sci_rsrp, n,
            cfg.sensing_window_ms, y0, n_y, cfg.subchannels_per_tx, step, c_resel, self._allowed,
            cfg.rsrp_threshold_dbm, period, self._rng.random(m_total))
        return CandidateReport(s_a, _resource_rows(y0, n_x, chosen), threshold, m_total, y0, n_x)

    def average_s_rssi_mw(self, n: int, reservation_ms: int | None = None) -> np.ndarray:
        """Step 8 of 36.213 §14.1.1.6 for a selection in subframe n: E_{x,y} (mW), the linear mean
        S-RSSI of subchannels x .. x+L-1 over the monitored subframes y - P_step j (P_TX >= 100 ms or a
        one-shot) or y - P'_TX j (P_TX < 100 ms) in the sensing window; shape (T2 - T1 + 1, n_x), rows
        y = n+T1 .. n+T2. Every monitored subframe counts, idle ones too (the node reports those at
        its noise floor); a candidate with no monitored instant gets the lowest E of the others."""
        cfg = self.config
        p_tx = cfg.rri_ms if reservation_ms is None else reservation_ms
        period = P_STEP if p_tx >= P_STEP or p_tx == 0 else p_tx
        return _average_s_rssi_mw(self._sensed_k, self._rssi_mw, n, cfg.sensing_window_ms, n + cfg.t1,
                                  cfg.t2 - cfg.t1 + 1, cfg.subchannels_per_tx, period)


# -- 36.213 §14.1.1.6, one kernel per step over a vehicle's SensingBuffers rows ---------------------------
# Candidate R_{x,y} is flat index (y - y0) n_x + x, y0 = n + T1; the sensing window is the subframes
# max(n - w, 0) .. n - 1, the one of ring row r being sensed_k[r] (tx_k[r] for our own transmissions;
# -1 in either: none, which subframe -1, before the run, must not be taken for).


@njit(cache=True)
def _reserved_js(target: int, y0: int, n_y: int, step: int, c_resel: int) -> tuple[int, int]:
    """(j_lo, j_hi): every 0 <= j < C_resel with y + j P'_TX == target for a candidate subframe y in
    y0 .. y0 + n_y - 1, i.e. the candidates whose reservations include subframe `target` (steps 5, 6)."""
    return max(0, -((y0 + n_y - 1 - target) // step)), min(c_resel - 1, (target - y0) // step)


@njit(cache=True)
def _own_transmission_exclusion(tx_k, n, w, y0, n_y, step, c_resel, allowed):
    """Step 5: per candidate subframe, whether a subframe z we transmitted in (so did not monitor) excludes
    it: y + j P'_TX = z + P_step k q for some j < C_resel, k in the allowed periods, q = 1..Q, with Q =
    1/k if k < 1 and n - z <= P_step k, else 1 (`allowed` in ms, P_step k)."""
    excluded = np.zeros(n_y, np.bool_)
    r = (max(n - w, 0) - 1) % w
    for z in range(max(n - w, 0), n):  # the run's first subframe is 0: nothing was sent before it
        r = r + 1 if r < w - 1 else 0  # z % w
        if tx_k[r] != z:
            continue
        for p in allowed:
            q_max = P_STEP // p if p < P_STEP and n - z <= p else 1
            for q in range(1, q_max + 1):
                j_lo, j_hi = _reserved_js(z + p * q, y0, n_y, step, c_resel)
                for j in range(j_lo, j_hi + 1):
                    excluded[z + p * q - j * step - y0] = True
    return excluded


@njit(cache=True)
def _reserved_by_others(sensed_k, sci_len, sci_rsv, sci_rsrp, n, w, y0, n_y, width, step, c_resel):
    """Step 6, for every Th at once: per candidate the highest PSSCH-RSRP of the SCIs received in the
    window whose reservations overlap it, -inf if none. An SCI received in m on subchannels x'..x'+L'-1
    with reservation P_RX > 0 overlaps R_{x,y} if R_{x, y + j P'_TX} (j < C_resel) shares a subchannel
    with it in m + q P_RX, q = 1..Q, Q = 100/P_RX if P_RX < 100 ms and n - m <= P_RX, else 1. Th
    excludes R_{x,y} iff that RSRP is above Th."""
    n_sub = sci_len.shape[1]
    n_x = n_sub - width + 1
    reserved = np.full(n_y * n_x, -np.inf)
    r = (max(n - w, 0) - 1) % w
    for m in range(max(n - w, 0), n):
        r = r + 1 if r < w - 1 else 0  # m % w
        if sensed_k[r] != m:
            continue
        for first in range(n_sub):
            length, rsv, rsrp = sci_len[r, first], sci_rsv[r, first], sci_rsrp[r, first]
            if length <= 0 or rsv <= 0:
                continue
            q_max = P_STEP // rsv if rsv < P_STEP and n - m <= rsv else 1
            if m + q_max * rsv < y0:  # reserves nothing from n+T1 on (most SCIs of a full window)
                continue
            for q in range(1, q_max + 1):
                j_lo, j_hi = _reserved_js(m + q * rsv, y0, n_y, step, c_resel)
                for j in range(j_lo, j_hi + 1):
                    row = (m + q * rsv - j * step - y0) * n_x
                    for x in range(max(0, first - width + 1), min(n_x, first + length)):  # x..x+L-1 meets it
                        if rsrp > reserved[row + x]:
                            reserved[row + x] = rsrp
    return reserved


@njit(cache=True)
def _raise_threshold(half_duplex, reserved_rsrp, threshold, need):
    """Steps 4 and 7: S_A (per candidate) = not excluded by step 5 and no overlapping reservation above Th;
    Th += 3 dB until S_A holds `need` = 20 % of M_total or no overlapping reservation is above Th any
    more (raising it further frees nothing); (S_A, Th). If nothing is left, every candidate
    (see the module's simplifications)."""
    n_x = reserved_rsrp.size // half_duplex.size
    loudest = reserved_rsrp.max()
    s_a = np.empty(reserved_rsrp.size, np.bool_)
    while True:
        left = 0
        for c in range(s_a.size):
            s_a[c] = not half_duplex[c // n_x] and not reserved_rsrp[c] > threshold
            left += s_a[c]
        if left >= need or not loudest > threshold:
            break
        threshold += 3.0
    if left == 0:
        s_a[:] = True
    return s_a, threshold


@njit(cache=True)
def _average_s_rssi_mw(sensed_k, rssi_mw, n, w, y0, n_y, width, period):
    """Step 8 (SpsMac.average_s_rssi_mw): E per candidate, shape (n_y, n_x). The sums in one fixed order
    (step 9 compares E exactly, ties included): per subchannel over the instants y - period j, j = 1,
    2, ..., then a running sum over the subchannels whose differences are the L-wide bands (the order of
    the numpy code this replaced, for two or more subchannels)."""
    n_sub = rssi_mw.shape[1]
    n_x = n_sub - width + 1
    band = np.empty((n_y, n_x))
    count = np.zeros(n_y, np.int64)
    per_sub = np.empty(n_sub)
    running = np.empty(n_sub + 1)
    lowest, known = np.inf, False
    for i in range(n_y):
        per_sub[:] = 0.0
        r = (y0 + i) % w
        for j in range(1, w // period + 2):
            t = y0 + i - period * j
            r = r - period if r >= period else r - period + w  # t % w (period <= P_STEP <= w)
            if max(n - w, 0) <= t < n and sensed_k[r] == t:
                count[i] += 1
                for s in range(n_sub):
                    per_sub[s] += rssi_mw[r, s]
        running[0] = 0.0
        for s in range(n_sub):
            running[s + 1] = running[s] + per_sub[s]
        for x in range(n_x):
            band[i, x] = running[x + width] - running[x]
            if count[i]:
                e = band[i, x] / (count[i] * width)
                if not known or e < lowest:
                    lowest, known = e, True
    # No monitored instant (the first 100 ms of a run): no information, so as good as the best
    # candidate known, ties at random. E = 0 would rank the unknown first and crowd every early
    # selection into the near end of the window, where the run began.
    e_mw = np.empty((n_y, n_x))
    for i in range(n_y):
        for x in range(n_x):
            e_mw[i, x] = band[i, x] / count[i] / width if count[i] else (lowest if known else 0.0)
    return e_mw


@njit(cache=True)
def _select_resources(tx_k, sensed_k, rssi_mw, sci_len, sci_rsv, sci_rsrp, n, w, y0, n_y, width, step, c_resel,
                      allowed, threshold, period, tie_keys):
    """Steps 5-9 for one vehicle's sensing rows (SpsMac.candidate_resources): S_A (per flat candidate),
    S_B (sorted flat indices) and Th after the 3 dB steps."""
    half_duplex = _own_transmission_exclusion(tx_k, n, w, y0, n_y, step, c_resel, allowed)
    reserved_rsrp = _reserved_by_others(sensed_k, sci_len, sci_rsv, sci_rsrp, n, w, y0, n_y, width, step, c_resel)
    m_total = reserved_rsrp.size
    need = -(-m_total // 5)
    s_a, threshold = _raise_threshold(half_duplex, reserved_rsrp, threshold, need)
    metric = _average_s_rssi_mw(sensed_k, rssi_mw, n, w, y0, n_y, width, period).ravel()
    return s_a, _lowest(metric, np.flatnonzero(s_a), tie_keys, need), threshold


@njit(cache=True)
def _lowest(metric, candidates, tie_keys, need):
    """Step 9: the `need` candidates (flat indices) with the lowest metric, ties broken by the lower
    tie key (a uniform draw per candidate: ties at random), as sorted indices: every one below the
    need-th lowest value, then those equal to it in tie-key order."""
    chosen = np.zeros(metric.size, np.bool_)
    if need >= candidates.size:
        chosen[candidates] = True
        return np.flatnonzero(chosen)
    kth = np.partition(metric[candidates], need - 1)[need - 1]
    taken = 0
    for c in candidates:
        if metric[c] < kth:
            chosen[c] = True
            taken += 1
    equal = candidates[metric[candidates] == kth]
    for c in equal[np.argsort(tie_keys[equal], kind="mergesort")][:need - taken]:
        chosen[c] = True
    return np.flatnonzero(chosen)


@njit(cache=True)
def _resource_rows(y0, n_x, candidates):
    """(subframe y, subchannel x) rows of flat candidate indices."""
    rows = np.empty((candidates.size, 2), np.int64)
    for c in range(candidates.size):
        rows[c, 0], rows[c, 1] = y0 + candidates[c] // n_x, candidates[c] % n_x
    return rows


def channel_busy_ratios(buffers: SensingBuffers, vehicles, k: int, threshold_mw) -> np.ndarray:
    """SpsMac.channel_busy_ratio of these vehicles (indices into the buffers' first axis) at once, each
    with its MAC's cbr threshold (mW): for a caller that senses for many vehicles (the system level)."""
    return _busy_ratios(buffers.sensed_k, buffers.rssi_mw, np.asarray(vehicles, np.int64), k,
                        np.asarray(threshold_mw, np.float64))


@njit(cache=True)
def _busy_ratios(sensed_k, rssi_mw, vehicles, k, threshold_mw):
    out = np.empty(vehicles.size)
    for i in range(vehicles.size):
        out[i] = _busy_ratio(sensed_k[vehicles[i]], rssi_mw[vehicles[i]], k, threshold_mw[i])
    return out


@njit(cache=True)
def _busy_ratio(sensed_k, rssi_mw, k, threshold_mw):
    """SpsMac.channel_busy_ratio (36.214 §5.1.30) over one vehicle's ring rows: those of k-100 .. k-1
    (a subframe m is only ever held in row m % w)."""
    rows = busy = 0
    for m in range(max(k - CBR_WINDOW_MS, 0), k):
        r = m % sensed_k.size
        if sensed_k[r] == m:
            rows += 1
            for x in range(rssi_mw.shape[1]):
                busy += rssi_mw[r, x] > threshold_mw
    return busy / (rows * rssi_mw.shape[1]) if rows else np.nan
