"""One subframe's receptions without IQ samples: the system level's counterpart of the channel emulator
plus every vehicle's SidelinkReceiver (ARCHITECTURE.md, "Two levels of detail, one vehicle").

The links are the scene's (radio.channel.scene: half duplex, path loss + shadowing, which links a
receiver hears at all, the same FadingChannel per ordered link as the emulator's), so both levels see
the same large scale and, with fading on, the same fading realisation. What the IQ level does with
waveforms is done here with powers per resource element:

- Transmit power per resource element (RE): the emulator brings a subframe to tx_power_dbm over its
  occupied REs, PSSCH REs at unit energy and the PSCCH's at PSCCH_AMPLITUDE^2 (+3 dB), so a PSSCH RE
  carries P / (n_pssch_subcarriers + 24 A^2) and a PSCCH RE A^2 times that.
- Received power per RE: that times the link's mean received power share and, on a fading link,
  |H(f, t)|^2, H the link's FadingChannel at every subcarrier at the middle of each data symbol
  (FADING_SYMBOLS); without fading one value per RB holds for the whole subframe.
- SINR per (data symbol, subcarrier or RB) of a transmission at a receiver: its own power over the
  noise per RE (kTB + NF over the sample rate, spread over N_FFT subcarriers, as the emulator's noise)
  plus every other transmitter's power there in that subframe (collisions happen where allocations
  overlap). With `inband_emission`, every transmitter also leaks into the RBs it does not occupy
  (radio.abstraction.inband_emission, 36.101's model as the V2X evaluations use it), at its mean
  received power (not faded on a fading link: a named simplification, the leakage being 20-50 dB
  down); off by default, as the IQ level's transmitters are ideal.
- On a fading link, what its Doppler makes noise joins the interference: inter-carrier interference and
  our DMRS receiver's estimation error, a share of its mean received power (radio.abstraction.doppler,
  from the link's f_d; the estimation term is calibrated on our IQ receiver); and every link's ICI
  reaches the other subcarriers too, c / k^2 of its mean power per RE k subcarriers away (c = E[f^2]
  T^2, Li & Cimini to second order): a near transmitter at speed leaks into a far one's subchannel.
- A carrier frequency offset f = (ppm_tx - ppm_rx) 1e-6 f_c (with the scene's CFO on, fading or not):
  our receiver's loss to the apparent offset f + nu (nu the fading realisation's mean Doppler over the
  subframe) comes off each effective SINR, plus on a fading link a speed term in f_d^2 fitted to the
  IQ receiver at 220 km/h (radio.abstraction.cfo, calibrated on our IQ receiver).
- Decoding: per data symbol, the SC-FDMA post-MMSE SINR of the allocation (the DFT spreading gives
  every data symbol one SINR), then MIESM over the symbols (radio.abstraction.mutual_information);
  the PSCCH's at the PSSCH's power density through the PSCCH table, then, if the SCI got through, the
  PSSCH's through the table of its (MCS, format, PRB count) (radio.abstraction.tables); each a
  Bernoulli draw from one seeded generator, in a fixed order.
- Measurements for the MAC's sensing, as SidelinkReceiver reports them: S-RSSI per subchannel (the
  power of every RE of the subchannel, noise included, 36.214 §5.1.28), PSSCH-RSRP of a decoded SCI
  (mean received power per PSSCH RE, noise excluded, §5.1.29); a receiver that hears nobody reports
  the noise floor, as the IQ receiver does for an IDLE subframe.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from radio.abstraction.cfo import cfo_penalty_db
from radio.abstraction.doppler import doppler_noise_fraction, leakage_coefficient, leakage_matrix, leakage_on_grid
from radio.abstraction.inband_emission import EVM_LIMIT, leakage_per_rb
from radio.abstraction.mutual_information import pscch_effective_sinr_db, pssch_effective_sinr_db, sc_fdma_of_mean
from radio.abstraction.tables import bler_at, default_tables, pscch_bler, pssch_bler
from radio.channel.scene import ChannelScene
from radio.modulation import BITS_PER_SYMBOL
from radio.numerology import DATA_SYMBOLS, SUBCARRIER_SPACING_HZ, SUBCARRIERS_PER_RB, Numerology
from radio.sidelink import pscch
from radio.sidelink.pscch import PSCCH_BOOST_DB
from radio.sidelink.pool import PSCCH_PRBS, SubchannelConfig
from radio.sidelink.receiver import DecodedTransmission, SubframeReception
from radio.sidelink.transmitter import PSCCH_AMPLITUDE, SidelinkTransmission, pssch_format

__all__ = ["SubframeAbstraction", "FADING_SYMBOLS", "ABSTRACTION_STREAM"]

FADING_SYMBOLS = tuple(DATA_SYMBOLS)
ABSTRACTION_STREAM = 0x4142535452  # SeedSequence tag of the decoding draws


class Layout(NamedTuple):
    """What the abstraction needs of one allocation (SubframeAbstraction._layout)."""

    share: np.ndarray  # (n_bins,) power per RE per frequency bin, over the transmit power
    pscch_bins: np.ndarray
    pssch_bins: np.ndarray
    n_subchannels: int  # L_subCH
    fmt: object  # radio.sidelink.pssch.PsschFormat
    leak: np.ndarray | None  # in-band emission's share per RE per bin (0 in the allocation); None: off
    levels: np.ndarray  # the PSSCH table's SNR at each BLER level (radio.abstraction.tables)
    spans: tuple  # (PSCCH first bin, end, PSSCH first bin, end)
    row: int  # its row in the abstraction's layout table (SubframeAbstraction._table)


class SubframeAbstraction:
    """Per subframe: {node id: (SidelinkTransmission, tx_power_dbm)} and positions in, every node's
    SubframeReception out (None for a node that transmitted: half duplex)."""

    def __init__(self, scene: ChannelScene, pool: SubchannelConfig, numerology: Numerology,
                 inband_emission: bool = False, tx_power_dbm: float = 23.0):
        self.scene = scene
        self.inband_emission = inband_emission
        self.tx_power_dbm = tx_power_dbm
        self.pool = pool
        self.numerology = numerology
        self.noise_re_mw = scene.noise_mw / numerology.n_fft
        # Frequency bins: every subcarrier on fading links (EVA's delay spread varies |H|^2 within an RB;
        # per RB is 0.35 / 1.5 / 2.1 dB optimistic for QPSK / 16QAM / 64QAM, radio.abstraction's
        # validation), else whole RBs (a flat channel has one value per RB anyway).
        self.fading = scene.spec.fading != "none"
        self.bin_subcarriers = 1 if self.fading else SUBCARRIERS_PER_RB
        n_bins = numerology.n_subcarriers // self.bin_subcarriers
        centre = np.arange(n_bins) * self.bin_subcarriers + self.bin_subcarriers / 2 - numerology.n_subcarriers / 2
        self._bin_hz = centre * SUBCARRIER_SPACING_HZ  # from the carrier centre; the half-subcarrier shift leaves |H|^2
        self.n_bins = n_bins
        # The middle of each data symbol's FFT window, in samples from the subframe start: a fading
        # channel is seen per data symbol (one value per subframe is 1.5-4.7 dB optimistic at 60-140 km/h).
        self._instants = np.array([numerology.symbol_start(s) + numerology.cp_length(s) + numerology.n_fft // 2
                                   for s in FADING_SYMBOLS]) if self.fading else np.zeros(1, np.int64)
        self._rng = np.random.default_rng(np.random.SeedSequence((scene.spec.seed, ABSTRACTION_STREAM)))
        self._pscch_levels = default_tables().pscch_levels()
        self._noise_floor = SubframeReception(
            [], np.full(pool.n_subchannels, self.noise_re_mw * pool.subchannel_size_rb * SUBCARRIERS_PER_RB))
        self._subchannel_spans = np.array([(pool.subchannel_subcarriers(m).start // self.bin_subcarriers,
                                            pool.subchannel_subcarriers(m).stop // self.bin_subcarriers)
                                           for m in range(pool.n_subchannels)], np.int64)
        self._subchannel_bins = [np.arange(lo, hi) for lo, hi in self._subchannel_spans.tolist()]
        self.last_active_links = 0
        self._layouts: dict = {}
        # Every layout made so far as rows of arrays, for the flat path's kernels to index by row
        # (stacking a subframe's layouts would cost more than the kernels): its share per bin (in-band
        # emission's leakage included), spans and PSSCH table levels.
        self._table: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._doppler_noise: dict = {}
        self._leakage_blocks: dict = {}
        self._steering: dict = {}
        self._quiet: SubframeOutcome | None = None  # the outcome of a subframe nobody transmits in
        self._floor_rows: dict = {}
        self._quiet_present = None  # ... for this presence mask
        # Per node, its oscillator's offset in Hz at the carrier (radio.channel.link.cfo_hz of a link is
        # the difference); None when the scene has no CFO.
        ppm = np.array(scene.spec.cfo_ppm, float) if scene.spec.cfo_ppm else np.zeros(len(scene.ids))
        self._oscillator_hz = ppm * 1e-6 * scene.carrier_hz if scene.spec.cfo and np.any(ppm) else None
        # One-symbol pairs of FADING_SYMBOLS, for the realisation's mean Doppler (_gains).
        inst = self._instants
        self._pairs = np.flatnonzero(np.diff(np.array(FADING_SYMBOLS)) == 1) if self.fading else np.zeros(0, np.int64)
        self._pair_s = float(np.mean(inst[self._pairs + 1] - inst[self._pairs])) / numerology.sample_rate_hz if self.fading else 1.0

    def prepare(self) -> None:
        """Load the compiled kernels now (the scene's too), not in the first subframes of a run: one
        transmission heard by one receiver through the flat path's kernels."""
        self.scene.prepare()
        power, share, row = np.full((1, 1), 1e-12), np.zeros((1, self.n_bins)), np.zeros(1, np.int64)
        spans = np.array([[0, 1, 1, 2]])
        for every_bin in (False, True):
            _flat_on_segments(power, share, spans, row, self.noise_re_mw, self._subchannel_spans, self.bin_subcarriers,
                              every_bin, every_bin)
        heard = np.ones((1, 1), bool)
        _flat_blers(heard, np.ones((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.zeros((2, 0)), 0.0,
                    self._pscch_levels, self._pscch_levels[None, :], row, np.ones(1))
        zero = np.zeros(1, np.int64)
        _by_receiver_and_subchannel(zero, zero, np.ones(1, np.bool_), np.ones(1), zero, 1)

    def _noise_floor_rows(self, n: int) -> np.ndarray:
        """The S-RSSI of n receivers that hear nobody, (n, subchannels), read-only (cached: one per n)."""
        rows = self._floor_rows.get(n)
        if rows is None:
            rows = self._floor_rows[n] = np.broadcast_to(self._noise_floor.s_rssi, (n, self.pool.n_subchannels))
        return rows

    def _layout(self, tx: SidelinkTransmission) -> "Layout":
        """A transmission's Layout; cached, since a vehicle sends the same allocation for seconds."""
        key = (tx.subchannel, tx.sci.riv, tx.sci.mcs, tx.sci.transmission_format)
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = self._make_layout(tx, len(self._layouts))
            rows = self._layouts.values()
            self._table = (np.stack([r.share if r.leak is None else r.share + r.leak for r in rows]),
                           np.array([r.spans for r in rows], np.int64), np.stack([r.levels for r in rows]))
        return layout

    def _make_layout(self, tx: SidelinkTransmission, row: int):
        n_subchannels, fmt = pssch_format(self.pool, tx.sci)
        per_rb = SUBCARRIERS_PER_RB // self.bin_subcarriers
        pscch_first = self.pool.pscch_first_prb(tx.subchannel) * per_rb
        pssch_first = self.pool.pssch_first_prb(tx.subchannel, n_subchannels) * per_rb
        pscch_bins = np.arange(pscch_first, pscch_first + PSCCH_PRBS * per_rb)
        pssch_bins = np.arange(pssch_first, pssch_first + fmt.n_prb * per_rb)
        unit = 1.0 / (fmt.n_subcarriers + pscch.PSCCH_SUBCARRIERS * PSCCH_AMPLITUDE ** 2)
        share = np.zeros(self.n_bins)
        share[pssch_bins] = unit
        share[pscch_bins] = unit * PSCCH_AMPLITUDE ** 2
        leak = None
        if self.inband_emission:
            # One contiguous allocation (PSCCH adjacent to PSSCH); its leakage per RB is relative to
            # its mean power per RB, so per RE it is that over its REs (its shares sum to 1).
            first_rb, n_rb = pscch_first // per_rb, PSCCH_PRBS + fmt.n_prb
            if pssch_first // per_rb != first_rb + PSCCH_PRBS:
                raise ValueError("in-band emission needs the PSCCH adjacent to its PSSCH (pool.adjacent)")
            leak = np.repeat(leakage_per_rb(self.numerology.n_rb, first_rb, n_rb, self.tx_power_dbm,
                                            EVM_LIMIT[fmt.modulation_order]), per_rb) / (n_rb * SUBCARRIERS_PER_RB)
        levels = default_tables().pssch_levels(tx.sci.mcs, fmt.n_prb, tx.sci.transmission_format)
        spans = (pscch_bins[0], pscch_bins[-1] + 1, pssch_bins[0], pssch_bins[-1] + 1)
        return Layout(share, pscch_bins, pssch_bins, n_subchannels, fmt, leak, levels, spans, row)

    def _gains(self, i: int, j: int, subframe: int, bins: np.ndarray) -> tuple[np.ndarray, float]:
        """|H|^2 of link i -> j per (data symbol, frequency bin of `bins`), from its FadingChannel (the
        emulator's), and the realisation's mean Doppler in Hz (its rotation between adjacent data
        symbols, as the receiver's cyclic-prefix estimate sees it: radio.abstraction.cfo)."""
        fading = self.scene.fading(i, j)
        g = fading.tap_gains(subframe * self.numerology.samples_per_subframe + self._instants)  # (taps, symbols)
        delays = tuple(fading.tap_delays_samples.tolist())
        steering = self._steering.get(delays)
        if steering is None:  # per tap delay profile: exp(-j 2 pi f tau), (taps, bins)
            tau = fading.tap_delays_samples / fading.sample_rate_hz
            steering = self._steering[delays] = np.exp(-2j * np.pi * tau[:, None] * self._bin_hz[None, :])
        h = g.T @ steering[:, bins]
        rotation = np.sum(h[self._pairs + 1] * h[self._pairs].conj())
        return np.abs(h) ** 2, float(np.angle(rotation)) / (2 * np.pi * self._pair_s)

    def _doppler(self, i: int, j: int) -> tuple[float, float, float]:
        """Link i -> j's Doppler terms (cached, radio.abstraction.doppler): the share of its power that
        becomes noise at our receiver (inter-carrier interference and the DMRS estimate's error), the
        leakage coefficient of its ICI onto other subcarriers, and its maximum Doppler (Hz)."""
        terms = self._doppler_noise.get((i, j))
        if terms is None:
            f = self.scene.fading(i, j)
            terms = self._doppler_noise[(i, j)] = (
                float(doppler_noise_fraction(f.doppler_hz, f.doppler_spectrum, f.v2v_speed_ratio)),
                float(leakage_coefficient(f.doppler_hz, f.doppler_spectrum, f.v2v_speed_ratio)), float(f.doppler_hz))
        return terms

    def _cfo_penalty(self, channel: str, offset: tuple, eff_db: np.ndarray):
        """What the links' CFO costs our receiver, in dB of effective SINR (radio.abstraction.cfo);
        offset = (CFO, the fading realisation's mean Doppler, the link's f_d), Hz per link."""
        if self._oscillator_hz is None:
            return 0.0
        cfo, nu, f_d = offset
        return cfo_penalty_db(channel, cfo, nu, eff_db, f_d)

    def _leakage_block(self, own_bins: np.ndarray, used: np.ndarray) -> np.ndarray:
        """leakage_matrix of an allocation's subcarriers (positions own_bins in used), cached."""
        subcarriers = used[own_bins]
        key = subcarriers.tobytes()
        block = self._leakage_blocks.get(key)
        if block is None:
            block = self._leakage_blocks[key] = leakage_matrix(subcarriers)
        return block

    def _cfo(self, i: int, receivers: np.ndarray) -> np.ndarray:
        """The CFO (Hz) of links i -> receivers (radio.channel.link.cfo_hz), 0 without the scene's CFO."""
        return self._cfo_pairs(np.full(receivers.size, i), receivers)

    def _cfo_pairs(self, transmitters: np.ndarray, receivers: np.ndarray) -> np.ndarray:
        """The CFO (Hz) of the links transmitters[n] -> receivers[n], 0 without the scene's CFO."""
        if self._oscillator_hz is None:
            return np.zeros(np.shape(receivers))
        return self._oscillator_hz[transmitters] - self._oscillator_hz[receivers]

    def receptions(self, subframe: int, transmissions: dict, positions, velocities=None,
                   present=None) -> "SubframeOutcome":
        """What every node heard in subframe k from {node id: (SidelinkTransmission, tx_power_dbm)}; all
        receivers at once (`present`: the nodes on the road, ChannelScene.receivers)."""
        scene = self.scene
        scene.observe_velocities(velocities, present)
        self.last_active_links = 0
        if not transmissions:  # the air is quiet: every node hears the noise floor (and its positions are not needed)
            if self._quiet is None or self._quiet_present is not present:
                self._quiet = SubframeOutcome(self, [], scene.receivers((), present))
                self._quiet_present = present
            return self._quiet
        pos = scene.check_positions(positions)
        on_air = sorted((scene.index[node], tx, float(power)) for node, (tx, power) in transmissions.items())
        transmitting = np.array([t[0] for t in on_air], np.int64)
        receivers = scene.receivers(transmitting, present)
        outcome = SubframeOutcome(self, on_air, receivers)
        if not on_air or not receivers.size:
            return outcome
        budget = scene.budget(pos, transmitting, receivers, [t[2] for t in on_air])
        heard = scene.heard(budget.power_mw)  # (T, R)
        self.last_active_links = int(heard.sum())
        layouts = [self._layout(t[1]) for t in on_air]
        if not self.fading:
            return self._flat(outcome, on_air, layouts, budget.power_mw * heard, heard)
        share = np.stack([layout.share for layout in layouts])  # (T, bins) power per RE over the transmit power
        # Fading: per (data symbol, subcarrier), on the subcarriers someone transmits on (elsewhere there
        # is only noise), received power per RE (T, R, symbols, used).
        used = np.flatnonzero(share.any(axis=0))
        power = np.repeat(((budget.power_mw * heard)[:, :, None] * share[:, None, used])[:, :, None, :],
                          len(FADING_SYMBOLS), axis=2)
        doppler = np.zeros(heard.shape)
        leaking = np.zeros(heard.shape)  # leakage coefficient of each link's ICI
        max_doppler = np.zeros(heard.shape)
        mean_doppler = np.zeros(heard.shape)  # of each link's fading realisation in this subframe
        for t, c in zip(*np.nonzero(heard)):
            gains, mean_doppler[t, c] = self._gains(on_air[t][0], receivers[c], subframe, used)
            power[t, c] *= gains
            doppler[t, c], leaking[t, c], max_doppler[t, c] = self._doppler(on_air[t][0], receivers[c])
        # Every link's ICI onto the other subcarriers, c / k^2 of its mean power per RE over the
        # subframe (radio.abstraction.doppler.leakage_coefficient): what a near transmitter at speed
        # puts into a far one's subchannel. Its own in-band part is in `doppler` already (own_leak).
        mean_power = power.mean(axis=2)  # (T, R, used)
        grid = np.zeros((receivers.size, self.n_bins))
        grid[:, used] = np.einsum("tru,tr->ru", mean_power, leaking)
        ici = leakage_on_grid(grid)[:, used]  # (R, used)
        total = power.sum(axis=0) + ici[:, None, :] + self.noise_re_mw  # (R, symbols, used)
        leakage = self._leakage(layouts, budget.power_mw * heard)  # (R, bins) or None
        if leakage is not None:
            total += leakage[:, None, used]
        found = []  # (receiver column, transmission, CRC passed, PSSCH-RSRP) per decoded SCI
        for t, (_, tx, _) in enumerate(on_air):
            pscch_bins, pssch_bins, fmt = layouts[t].pscch_bins, layouts[t].pssch_bins, layouts[t].fmt
            pscch_bins, pssch_bins = np.searchsorted(used, pscch_bins), np.searchsorted(used, pssch_bins)
            rows = np.flatnonzero(heard[t])
            own = power[t][rows]  # (n, symbols, used)
            # SINR per (symbol, subcarrier): the other transmitters and the noise, plus what the link's
            # Doppler makes noise, a share of its mean received power (radio.abstraction.doppler).
            mean_own = own[..., pssch_bins].mean(axis=(1, 2), keepdims=True) * doppler[t][rows][:, None, None]
            own_bins = np.concatenate([pscch_bins, pssch_bins])
            own_leak = np.zeros((rows.size, 1, used.size))
            own_leak[:, 0, own_bins] = ((mean_power[t][rows][:, own_bins] * leaking[t][rows][:, None])
                                        @ self._leakage_block(own_bins, used))
            sinr = own / (total[rows] - own - own_leak + mean_own)
            # CFO, nu and f_d (Hz) of each link
            offset = (self._cfo(on_air[t][0], receivers[rows]), mean_doppler[t][rows], max_doppler[t][rows])
            # The PSCCH's SINR at the PSSCH's power density, as its table's axis (it undoes the boost).
            eff = pscch_effective_sinr_db(sinr[..., pscch_bins] / PSCCH_AMPLITUDE ** 2, per_symbol=True)
            sci_ok = self._rng.random(rows.size) >= pscch_bler(eff - self._cfo_penalty("pscch", offset, eff))
            rows, sinr, offset = rows[sci_ok], sinr[sci_ok], tuple(o[sci_ok] for o in offset)
            n = rows.size
            if not n:
                continue
            eff = pssch_effective_sinr_db(sinr[..., pssch_bins], BITS_PER_SYMBOL[fmt.scheme], per_symbol=True)
            bler = pssch_bler(tx.sci.mcs, fmt.n_prb, tx.sci.transmission_format,
                              eff - self._cfo_penalty("pssch", offset, eff))
            crc_ok = self._rng.random(n) >= bler
            rsrp = power[t][rows][:, :, pssch_bins].reshape(n, -1).mean(axis=1)
            found.append((rows, np.full(n, t), crc_ok, rsrp))
        mean_total = np.full((receivers.size, self.n_bins), self.noise_re_mw)
        if leakage is not None:
            mean_total += leakage
        mean_total[:, used] = total.mean(axis=1)
        return self._finish(outcome, on_air, layouts, heard, mean_total, found)

    def _flat(self, outcome, on_air, layouts, power_mw, heard):
        """`receptions` without fading: the SINRs, RSRPs and S-RSSIs in one compiled pass (_flat_subframe);
        one SINR per RB for the subframe, so the effective SINR is the SC-FDMA one (MIESM over one
        symbol is the identity)."""
        rows = np.array([layout.row for layout in layouts], np.int64)
        pscch_lin, pssch_lin, rsrp, s_rssi = self._flat_powers(power_mw, rows, layouts[0].leak is not None)
        penalties = np.zeros((2, 0))
        if self._oscillator_hz is not None:  # what the links' CFO costs, per link heard (no fading Doppler)
            t, rows = np.nonzero(heard)
            offset = (self._cfo_pairs(np.array([entry[0] for entry in on_air])[t], outcome.receivers[rows]),
                      np.zeros(t.size), np.zeros(t.size))
            eff = 10.0 * np.log10(pscch_lin[t, rows]) - PSCCH_BOOST_DB
            eff_db = 10.0 * np.log10(pssch_lin[t, rows])
            penalties = np.stack([self._cfo_penalty("pscch", offset, eff), self._cfo_penalty("pssch", offset, eff_db)])
        # Each link heard draws for its SCI, each SCI decoded for its PSSCH (numpy's Generator: passing it
        # into a compiled function costs ~0.1 ms of typing per call).
        links, data_bler, rsrp = _flat_blers(heard, pscch_lin, pssch_lin, rsrp, penalties, PSCCH_BOOST_DB,
                                             self._pscch_levels, self._table[2], rows,
                                             self._rng.random(self.last_active_links))
        crc_ok = self._rng.random(data_bler.size) >= data_bler
        outcome.s_rssi_mw = s_rssi
        found = [(links[:, 1], links[:, 0], crc_ok, rsrp)] if data_bler.size else []
        return self._finish(outcome, on_air, layouts, heard, None, found)

    def _flat_powers(self, power_mw, rows, leaking: bool, segments: bool = True):
        """_flat_subframe's (PSCCH SINR, PSSCH SINR, PSSCH-RSRP) (T, R) and S-RSSI (R, subchannels)
        of received powers (T, R) of the layouts in these table rows. Without fading every power is
        constant between the edges of the allocations and subchannels, so the kernel works on those
        segments of RBs (segments=False: on every RB); leaking (in-band emission): every transmission
        reaches every bin."""
        share, spans, _ = self._table
        return _flat_on_segments(power_mw, share, spans, rows, self.noise_re_mw, self._subchannel_spans,
                                 self.bin_subcarriers, not segments or leaking, leaking)

    def _leakage(self, layouts, power_mw):
        """In-band emission's power per RE per bin at each receiver (R, bins) from the received mean
        powers (T, R); None without it."""
        if layouts[0].leak is None:
            return None
        return power_mw.T @ np.stack([layout.leak for layout in layouts])

    def _finish(self, outcome, on_air, layouts, heard, mean_total, found):
        """The outcome's measurements and decoded SCIs from the mean power per bin (R, bins; None: the
        outcome's S-RSSI is already there) and the [(receiver columns, transmissions, CRC passed, RSRP)]
        decoded."""
        if mean_total is not None:
            outcome.s_rssi_mw = np.stack([mean_total[:, bins].sum(axis=1) for bins in self._subchannel_bins],
                                         axis=1) * self.bin_subcarriers
        outcome.idle = ~heard.any(axis=0)  # nobody heard: the emulator answers IDLE
        outcome.s_rssi_mw[outcome.idle] = self._noise_floor.s_rssi
        if found:
            rx, t, ok, rsrp = (np.concatenate(a) if len(found) > 1 else a[0] for a in zip(*found))
            # Per receiver by subchannel; of two SCIs decoded on one subchannel only the stronger counts,
            # as the IQ receiver decodes one PSCCH per subchannel (the best cyclic shift).
            outcome.rx, outcome.tx, outcome.crc_ok, outcome.rsrp_mw = _by_receiver_and_subchannel(
                rx, t, ok, rsrp, np.array([tx.subchannel for _, tx, _ in on_air], np.int64), heard.shape[1])
        outcome.layouts = layouts
        return outcome


@njit(cache=True, nogil=True)
def _flat_blers(heard, pscch_lin, pssch_lin, rsrp, penalties, pscch_boost_db, pscch_levels, pssch_levels, rows,
                u_sci):
    """The links heard ((T, R), row-major order: (transmission, receiver column) pairs) whose SCI was
    decoded, the n-th link heard's PSCCH decoding if u_sci[n] >= its BLER (from the PSCCH table at its
    effective SINR, on the PSSCH-RE axis: the boost undone), and for each of those its PSSCH's BLER
    from its transmission's table, pssch_levels[rows[t]], and its RSRP; CFO penalties (2, links
    heard) in dB, or (2, 0) for none."""
    n_tx, n_rx = heard.shape
    links = np.empty((u_sci.size, 2), np.int64)
    data = np.empty(u_sci.size)
    kept_rsrp = np.empty(u_sci.size)
    penalised = penalties.shape[1] > 0
    # Without penalties, outside a table's range (most links of a dense road are far below it or far
    # above) the BLER (1 or 0) is decided on the linear SINR, with no logarithm: _linear_range.
    sci_lo, sci_hi = _linear_range(pscch_levels, pscch_boost_db)
    n = kept = 0
    for t in range(n_tx):
        data_levels = pssch_levels[rows[t]]
        data_lo, data_hi = _linear_range(data_levels, 0.0)
        for r in range(n_rx):
            if not heard[t, r]:
                continue
            x, x_data = pscch_lin[t, r], pssch_lin[t, r]
            if penalised:
                sci = bler_at(pscch_levels, 10.0 * np.log10(x) - pscch_boost_db - penalties[0, n])
            else:
                sci = 1.0 if x < sci_lo else 0.0 if x > sci_hi else bler_at(pscch_levels, 10.0 * np.log10(x) - pscch_boost_db)
            if u_sci[n] >= sci:
                links[kept, 0], links[kept, 1] = t, r
                kept_rsrp[kept] = rsrp[t, r]
                if penalised:
                    data[kept] = bler_at(data_levels, 10.0 * np.log10(x_data) - penalties[1, n])
                else:
                    data[kept] = (1.0 if x_data < data_lo else 0.0 if x_data > data_hi
                                  else bler_at(data_levels, 10.0 * np.log10(x_data)))
                kept += 1
            n += 1
    return links[:kept], data[:kept], kept_rsrp[:kept]


# Outside this relative margin of a table's first and last level a linear SINR's BLER (1 or 0) is
# decided without its logarithm; within it bler_at decides, so the result is bler_at's exactly.
_LEVEL_MARGIN = 1e-9


@njit(cache=True, nogil=True)
def _linear_range(levels, offset_db):
    """The linear SINRs below which bler_at(levels, 10 log10 x - offset_db) is surely 1 and above which
    it is surely 0 (inf, inf for a format that never decodes)."""
    if np.isinf(levels[0]):
        return np.inf, np.inf
    return (10.0 ** ((levels[0] + offset_db) / 10.0) * (1.0 - _LEVEL_MARGIN),
            10.0 ** ((levels[-1] + offset_db) / 10.0) * (1.0 + _LEVEL_MARGIN))


@njit(cache=True, nogil=True)
def _by_receiver_and_subchannel(rx, t, ok, rsrp, subchannel_of_t, n_rx):
    """The decoded SCIs (receiver column rx, transmission t, CRC passed, RSRP) grouped by receiver, in
    subchannel order (transmission t's first subchannel), the strongest of each (receiver, subchannel)
    only: a counting sort by receiver, then an insertion sort of each receiver's few (at most one per
    transmission on air); the four arrays of those kept."""
    sub = np.empty(rx.size, np.int64)
    for n in range(rx.size):
        sub[n] = subchannel_of_t[t[n]]
    count = np.zeros(n_rx + 1, np.int64)
    for n in range(rx.size):
        count[rx[n] + 1] += 1
    for r in range(n_rx):
        count[r + 1] += count[r]
    order = np.empty(rx.size, np.int64)
    fill = count[:-1].copy()
    for n in range(rx.size):
        order[fill[rx[n]]] = n
        fill[rx[n]] += 1
    kept = np.empty(rx.size, np.int64)
    n_kept = 0
    for r in range(n_rx):
        lo, hi = count[r], count[r + 1]
        for a in range(lo + 1, hi):  # by (subchannel, -RSRP)
            x = order[a]
            b = a - 1
            while b >= lo and (sub[order[b]] > sub[x] or (sub[order[b]] == sub[x] and rsrp[order[b]] < rsrp[x])):
                order[b + 1] = order[b]
                b -= 1
            order[b + 1] = x
        for a in range(lo, hi):
            if a == lo or sub[order[a]] != sub[order[a - 1]]:
                kept[n_kept] = order[a]
                n_kept += 1
    kept = kept[:n_kept]
    return rx[kept], t[kept], ok[kept], rsrp[kept]


@njit(cache=True, nogil=True)
def _flat_on_segments(power_mw, table_share, table_spans, rows, noise_re, subchannel_spans, bin_subcarriers,
                      every_bin, leaking):
    """_flat_subframe on the segments of bins between the edges of the allocations (spans) and of the
    subchannels, every power being constant within one (every_bin: one segment per bin); transmission t
    has the share and spans of layout table row rows[t], and reaches its own bins, or every bin when it
    is leaking (in-band emission)."""
    n_bins = table_share.shape[1]
    spans = np.empty((rows.size, 4), np.int64)
    for t in range(rows.size):
        spans[t] = table_spans[rows[t]]
    reach = np.empty((spans.shape[0], 2), np.int64)
    for t in range(spans.shape[0]):
        reach[t, 0] = 0 if leaking else min(spans[t, 0], spans[t, 2])
        reach[t, 1] = n_bins if leaking else max(spans[t, 1], spans[t, 3])
    is_edge = np.zeros(n_bins + 1, np.bool_)
    is_edge[0] = is_edge[n_bins] = True
    if every_bin:
        is_edge[:] = True
    for b in spans.ravel():
        is_edge[b] = True
    for b in reach.ravel():
        is_edge[b] = True
    for b in subchannel_spans.ravel():
        is_edge[b] = True
    edges = np.flatnonzero(is_edge)
    segment = np.zeros(n_bins + 1, np.int64)  # at an edge bin: the segment starting there
    segment[edges] = np.arange(edges.size)
    width = np.diff(edges).astype(np.float64)
    seg_share = np.empty((rows.size, width.size))
    for t in range(rows.size):
        for i in range(width.size):
            seg_share[t, i] = table_share[rows[t], edges[i]]
    seg_spans = np.empty_like(spans)
    for t in range(spans.shape[0]):
        for c in range(spans.shape[1]):
            seg_spans[t, c] = segment[spans[t, c]]
    seg_reach = np.empty_like(reach)
    for t in range(reach.shape[0]):
        for c in range(2):
            seg_reach[t, c] = segment[reach[t, c]]
    seg_subchannels = np.empty_like(subchannel_spans)
    for m in range(subchannel_spans.shape[0]):
        for c in range(2):
            seg_subchannels[m, c] = segment[subchannel_spans[m, c]]
    return _flat_subframe(power_mw, seg_share, width, noise_re, seg_spans, seg_reach, seg_subchannels,
                          bin_subcarriers)


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _flat_subframe(power_mw, share, width, noise_re, spans, reach, subchannel_spans, bin_subcarriers):
    """Per (transmission, receiver) heard (power_mw > 0, (T, R)): the SC-FDMA post-MMSE SINR, linear
    (sc_fdma_sinr), over the PSCCH's and the PSSCH's bins and the PSSCH-RSRP; per receiver the S-RSSI
    of each subchannel. On segments of bins over which every power is constant: each transmission's
    power share per RE per bin (T, segments), the segments' widths in bins, spans[t] = its (PSCCH
    first, end, PSSCH first, end) segments, reach[t] the (first, end) of its nonzero shares,
    subchannel_spans[m] the subchannel's (first, end)."""
    n_tx, n_rx = power_mw.shape
    n_seg = width.size
    pscch = np.zeros((n_tx, n_rx))
    pssch = np.zeros((n_tx, n_rx))
    rsrp = np.zeros((n_tx, n_rx))
    s_rssi = np.empty((n_rx, subchannel_spans.shape[0]))
    total = np.empty(n_seg)
    for r in range(n_rx):
        total[:] = noise_re
        for t in range(n_tx):
            p = power_mw[t, r]
            if p > 0.0:
                for i in range(reach[t, 0], reach[t, 1]):
                    total[i] += p * share[t, i]
        for m in range(subchannel_spans.shape[0]):
            acc = 0.0
            for i in range(subchannel_spans[m, 0], subchannel_spans[m, 1]):
                acc += total[i] * width[i]
            s_rssi[r, m] = acc * bin_subcarriers
        for t in range(n_tx):
            p = power_mw[t, r]
            if p <= 0.0:
                continue
            # A bin's x / (1 + x), x = own / (total - own) its SINR, is own / total.
            for c in range(2):
                acc = 0.0
                n = 0.0
                for i in range(spans[t, 2 * c], spans[t, 2 * c + 1]):
                    acc += width[i] * share[t, i] / total[i]
                    n += width[i]
                if c == 0:
                    pscch[t, r] = sc_fdma_of_mean(p * acc / n)
                else:
                    pssch[t, r] = sc_fdma_of_mean(p * acc / n)
            rsrp[t, r] = p * share[t, spans[t, 2]]
    return pscch, pssch, rsrp, s_rssi


class SubframeOutcome:
    """One subframe's receptions as arrays (the system level writes the sensing and the logs of many
    receivers at once), and each receiver's SubframeReception on demand (for a vehicle stack).

    receivers: node indices that could listen (not transmitting); idle, s_rssi_mw: per receiver;
    rx, tx, crc_ok, rsrp_mw: one entry per SCI decoded (receiver column, index into `on_air`, whether the
    PSSCH passed its CRC, PSSCH-RSRP per RE), grouped by receiver in subchannel order."""

    def __init__(self, abstraction: SubframeAbstraction, on_air: list, receivers: np.ndarray):
        self.on_air = on_air  # [(node index, SidelinkTransmission, tx_power_dbm)], node order
        self.receivers = receivers
        n = receivers.size
        self.idle = np.ones(n, bool)
        self.s_rssi_mw = abstraction._noise_floor_rows(n)  # until the subframe's receptions replace it
        self.rx = self.tx = np.zeros(0, np.int64)
        self.crc_ok = np.zeros(0, bool)
        self.rsrp_mw = np.zeros(0)
        self.layouts = []
        self._noise_floor = abstraction._noise_floor

    def deliveries(self) -> dict[int, list[bytes]]:
        """{node index: the transport blocks it decoded with their CRC passed, as bytes (np.packbits of
        each, as a vehicle stack delivers a SubframeReception's), in reception order} for every node that
        decoded one; each block packed once however many decode it."""
        out: dict[int, list[bytes]] = {}
        blocks: dict[int, bytes] = {}  # packed, by transmission
        ok = self.crc_ok
        for node, t in zip(self.receivers[self.rx[ok]].tolist(), self.tx[ok].tolist()):
            block = blocks.get(t)
            if block is None:
                block = blocks[t] = np.packbits(self.on_air[t][1].transport_block).tobytes()
            out.setdefault(node, []).append(block)
        return out

    def crc_failures(self) -> dict[int, int]:
        """{node index: how many SCIs it decoded whose PSSCH failed its CRC} for every node with one (the
        `pssch_crc_fail` rows a vehicle stack writes of a SubframeReception)."""
        nodes, counts = np.unique(self.receivers[self.rx[~self.crc_ok]], return_counts=True)
        return dict(zip(nodes.tolist(), counts.tolist()))

    def reception(self, node_index: int) -> SubframeReception | None:
        """What one node received (None: it transmitted, half duplex), as the IQ receiver reports it."""
        c = int(np.searchsorted(self.receivers, node_index))
        if c == self.receivers.size or self.receivers[c] != node_index:
            return None
        if self.idle[c]:
            return self._noise_floor
        lo, hi = np.searchsorted(self.rx, [c, c + 1])
        decoded = []
        for t, ok, rsrp in zip(self.tx[lo:hi].tolist(), self.crc_ok[lo:hi].tolist(), self.rsrp_mw[lo:hi].tolist()):
            tx = self.on_air[t][1]
            decoded.append(DecodedTransmission(tx.subchannel, self.layouts[t].n_subchannels, tx.sci,
                                               tx.transport_block if ok else None, rsrp, tx.pscch_cyclic_shift))
        return SubframeReception(decoded, self.s_rssi_mw[c])
