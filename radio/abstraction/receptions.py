"""One subframe's receptions without IQ samples: the system level's counterpart of the channel emulator
plus every vehicle's SidelinkReceiver (ARCHITECTURE.md, "Two levels of detail, one vehicle").

The links are the scene's (radio.channel.scene: half duplex, path loss + shadowing, which links a
receiver hears at all, the same FadingChannel per ordered link as the emulator's), so both levels see
the same large scale and, with fading on, the same fading realisation. What the IQ level does with
waveforms is done here with powers per resource block (RB):

- Transmit power per resource element (RE): the emulator brings a subframe to tx_power_dbm over its
  occupied REs, PSSCH REs at unit energy and the PSCCH's at PSCCH_AMPLITUDE^2 (+3 dB), so a PSSCH RE
  carries P / (n_pssch_subcarriers + 24 A^2) and a PSCCH RE A^2 times that.
- Received power per RE and RB: that times the link's mean received power share and |H(f_rb, t)|^2,
  H the link's FadingChannel at the RB's centre frequency at the middle of each DMRS symbol (2, 5, 8,
  11: FADING_SYMBOLS), so a channel that changes within the subframe is seen at four instants.
- SINR per (instant, RB) of a transmission at a receiver: its own power over the noise per RE
  (kTB + NF over the sample rate, spread over N_FFT subcarriers, as the emulator's noise) plus every
  other transmitter's power on that RB in that subframe (collisions happen where allocations overlap).
  In-band emission (leakage into RBs a transmitter does not occupy) is not modelled: a named
  simplification (the IQ level has it physically, through the SC-FDMA spectrum).
- On a fading link, its own inter-carrier interference joins the interference: the share of its power
  the Doppler spread moves off each subcarrier (radio.abstraction.doppler, from the link's f_d).
- Decoding: per instant, the SC-FDMA post-MMSE SINR of the allocation's RBs (the DFT spreading gives
  every data symbol one SINR), then MIESM over the instants (radio.abstraction.mutual_information);
  the PSCCH's at the PSSCH's power density through the PSCCH table, then, if the SCI got through, the
  PSSCH's through the table of its (MCS, format, PRB count) (radio.abstraction.tables); each a
  Bernoulli draw from one seeded generator, in a fixed order.
- Measurements for the MAC's sensing, as SidelinkReceiver reports them: S-RSSI per subchannel (the
  power of every RE of the subchannel, noise included, 36.214 §5.1.28), PSSCH-RSRP of a decoded SCI
  (mean received power per PSSCH RE, noise excluded, §5.1.29); a receiver that hears nobody reports
  the noise floor, as the IQ receiver does for an IDLE subframe.
"""
from __future__ import annotations

import numpy as np

from radio.abstraction.doppler import ici_power_fraction
from radio.abstraction.mutual_information import pscch_effective_sinr_db, pssch_effective_sinr_db
from radio.abstraction.tables import pscch_bler, pssch_bler
from radio.channel.scene import ChannelScene
from radio.modulation import BITS_PER_SYMBOL
from radio.numerology import DMRS_SYMBOLS, SUBCARRIER_SPACING_HZ, SUBCARRIERS_PER_RB, Numerology
from radio.sidelink import pscch
from radio.sidelink.pool import PSCCH_PRBS, SubchannelConfig
from radio.sidelink.receiver import DecodedTransmission, SubframeReception
from radio.sidelink.transmitter import PSCCH_AMPLITUDE, SidelinkTransmission, pssch_format

__all__ = ["SubframeAbstraction", "FADING_SYMBOLS", "ABSTRACTION_STREAM"]

FADING_SYMBOLS = tuple(DMRS_SYMBOLS)
ABSTRACTION_STREAM = 0x4142535452  # SeedSequence tag of the decoding draws


class SubframeAbstraction:
    """Per subframe: {node id: (SidelinkTransmission, tx_power_dbm)} and positions in, every node's
    SubframeReception out (None for a node that transmitted: half duplex)."""

    def __init__(self, scene: ChannelScene, pool: SubchannelConfig, numerology: Numerology):
        self.scene = scene
        self.pool = pool
        self.numerology = numerology
        self.n_rb = numerology.n_rb
        self.noise_re_mw = scene.noise_mw / numerology.n_fft
        # RB centre frequencies (Hz) from the carrier centre; the half-subcarrier shift leaves |H|^2 alone.
        centre = (np.arange(self.n_rb) * SUBCARRIERS_PER_RB + SUBCARRIERS_PER_RB / 2 - numerology.n_subcarriers / 2)
        self._rb_hz = centre * SUBCARRIER_SPACING_HZ
        # The middle of each FADING_SYMBOLS symbol's FFT window, in samples from the subframe start.
        self._fading_offsets = np.array([numerology.symbol_start(s) + numerology.cp_length(s) + numerology.n_fft // 2
                                         for s in FADING_SYMBOLS])
        self._rng = np.random.default_rng(np.random.SeedSequence((scene.spec.seed, ABSTRACTION_STREAM)))
        self._noise_floor = SubframeReception(
            [], np.full(pool.n_subchannels, self.noise_re_mw * pool.subchannel_size_rb * SUBCARRIERS_PER_RB))
        self._subchannel_rbs = [np.arange(pool.subchannel_subcarriers(m).start // SUBCARRIERS_PER_RB,
                                          pool.subchannel_subcarriers(m).stop // SUBCARRIERS_PER_RB)
                                for m in range(pool.n_subchannels)]
        self.last_active_links = 0
        self._layouts: dict = {}
        self._ici_share: dict = {}
        self._quiet: SubframeOutcome | None = None  # the outcome of a subframe nobody transmits in

    def _layout(self, tx: SidelinkTransmission):
        """(power share per RE per RB over the carrier (n_rb,), PSCCH RBs, PSSCH RBs, L_subCH, PSSCH
        format) of a transmission; cached, since a vehicle sends the same allocation for seconds."""
        key = (tx.subchannel, tx.sci.riv, tx.sci.mcs, tx.sci.transmission_format)
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = self._make_layout(tx)
        return layout

    def _make_layout(self, tx: SidelinkTransmission):
        n_subchannels, fmt = pssch_format(self.pool, tx.sci)
        pscch_first = self.pool.pscch_first_prb(tx.subchannel)
        pssch_first = self.pool.pssch_first_prb(tx.subchannel, n_subchannels)
        pscch_rbs = np.arange(pscch_first, pscch_first + PSCCH_PRBS)
        pssch_rbs = np.arange(pssch_first, pssch_first + fmt.n_prb)
        unit = 1.0 / (fmt.n_subcarriers + pscch.PSCCH_SUBCARRIERS * PSCCH_AMPLITUDE ** 2)
        share = np.zeros(self.n_rb)
        share[pssch_rbs] = unit
        share[pscch_rbs] = unit * PSCCH_AMPLITUDE ** 2
        return share, pscch_rbs, pssch_rbs, n_subchannels, fmt

    def _rb_gains(self, i: int, j: int, subframe: int) -> np.ndarray:
        """|H|^2 of link i -> j per (fading instant, RB)."""
        fading = self.scene.fading(i, j)
        start = subframe * self.numerology.samples_per_subframe
        g = fading.tap_gains(start + self._fading_offsets)  # (taps, instants)
        tau = fading.tap_delays_samples / fading.sample_rate_hz
        steering = np.exp(-2j * np.pi * tau[:, None] * self._rb_hz[None, :])  # (taps, RB)
        return np.abs(g.T @ steering) ** 2

    def _ici(self, i: int, j: int) -> float:
        """The share of link i -> j's power its Doppler spread moves off each subcarrier (cached)."""
        share = self._ici_share.get((i, j))
        if share is None:
            f = self.scene.fading(i, j)
            share = self._ici_share[(i, j)] = float(ici_power_fraction(f.doppler_hz, f.doppler_spectrum,
                                                                        f.v2v_speed_ratio))
        return share

    def receptions(self, subframe: int, transmissions: dict, positions, velocities=None) -> "SubframeOutcome":
        """What every node heard in subframe k from {node id: (SidelinkTransmission, tx_power_dbm)}; all
        receivers at once."""
        scene = self.scene
        scene.observe_velocities(velocities)
        self.last_active_links = 0
        if not transmissions:  # the air is quiet: every node hears the noise floor (and its positions are not needed)
            if self._quiet is None:
                self._quiet = SubframeOutcome(self, [], np.arange(len(scene.ids)))
            return self._quiet
        pos = scene.check_positions(positions)
        on_air = sorted((scene.index[node], tx, float(power)) for node, (tx, power) in transmissions.items())
        transmitting = np.array([t[0] for t in on_air], np.int64)
        receivers = scene.receivers(transmitting)
        outcome = SubframeOutcome(self, on_air, receivers)
        if not on_air or not receivers.size:
            return outcome
        budget = scene.budget(pos, transmitting, receivers, [t[2] for t in on_air])
        heard = scene.heard(budget.power_mw)  # (T, R)
        self.last_active_links = int(heard.sum())
        layouts = [self._layout(t[1]) for t in on_air]
        share = np.stack([layout[0] for layout in layouts])  # (T, RB) power per RE over the transmit power
        # Received power per RE, (T, R, instants, RB); without fading one instant says it all.
        power = (budget.power_mw * heard)[:, :, None, None] * share[:, None, None, :]
        ici = np.zeros(heard.shape)
        if scene.spec.fading != "none":
            power = np.repeat(power, len(FADING_SYMBOLS), axis=2)
            for t, c in zip(*np.nonzero(heard)):
                power[t, c] *= self._rb_gains(on_air[t][0], receivers[c], subframe)
                ici[t, c] = self._ici(on_air[t][0], receivers[c])
        total = power.sum(axis=0) + self.noise_re_mw  # (R, instants, RB)
        found = []  # (receiver column, transmission, CRC passed, PSSCH-RSRP) per decoded SCI
        for t, (_, tx, _) in enumerate(on_air):
            _, pscch_rbs, pssch_rbs, _, fmt = layouts[t]
            rows = np.flatnonzero(heard[t])
            own = power[t][rows]  # (n, instants, RB)
            # SINR per (instant, RB): the other transmitters and the noise, plus on a fading link its own
            # inter-carrier interference (radio.abstraction.doppler, a share of its own power).
            sinr = own / (total[rows] - own + own * ici[t][rows][:, None, None])
            # The PSCCH's SINR at the PSSCH's power density, as its table's axis (it undoes the boost).
            sci_ok = self._rng.random(rows.size) >= pscch_bler(
                pscch_effective_sinr_db(sinr[:, :, pscch_rbs] / PSCCH_AMPLITUDE ** 2, per_symbol=True))
            rows, sinr = rows[sci_ok], sinr[sci_ok]
            n = rows.size
            if not n:
                continue
            bler = pssch_bler(tx.sci.mcs, fmt.n_prb, tx.sci.transmission_format, pssch_effective_sinr_db(
                sinr[:, :, pssch_rbs], BITS_PER_SYMBOL[fmt.scheme], per_symbol=True))
            crc_ok = self._rng.random(n) >= bler
            rsrp = power[t][rows][:, :, pssch_rbs].reshape(n, -1).mean(axis=1)
            found.append((rows, np.full(n, t), crc_ok, rsrp))
        mean_total = total.mean(axis=1)  # (R, RB)
        outcome.s_rssi_mw = np.stack([mean_total[:, rbs].sum(axis=1) for rbs in self._subchannel_rbs],
                                     axis=1) * SUBCARRIERS_PER_RB
        outcome.idle = ~heard.any(axis=0)  # nobody heard: the emulator answers IDLE
        outcome.s_rssi_mw[outcome.idle] = self._noise_floor.s_rssi
        if found:
            rx, t, ok, rsrp = (np.concatenate(a) for a in zip(*found))
            sub = np.array([on_air[i][1].subchannel for i in t.tolist()])
            # Per receiver by subchannel; of two SCIs decoded on one subchannel only the stronger counts,
            # as the IQ receiver decodes one PSCCH per subchannel (the best cyclic shift).
            order = np.lexsort((-rsrp, sub, rx))
            rx, t, ok, rsrp, sub = rx[order], t[order], ok[order], rsrp[order], sub[order]
            first = np.ones(rx.size, bool)
            first[1:] = (rx[1:] != rx[:-1]) | (sub[1:] != sub[:-1])
            outcome.rx, outcome.tx, outcome.crc_ok, outcome.rsrp_mw = rx[first], t[first], ok[first], rsrp[first]
        outcome.layouts = layouts
        return outcome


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
        self.s_rssi_mw = np.broadcast_to(abstraction._noise_floor.s_rssi, (n, abstraction.pool.n_subchannels))
        self.rx = self.tx = np.zeros(0, np.int64)
        self.crc_ok = np.zeros(0, bool)
        self.rsrp_mw = np.zeros(0)
        self.layouts = []
        self._noise_floor = abstraction._noise_floor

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
            decoded.append(DecodedTransmission(tx.subchannel, self.layouts[t][3], tx.sci,
                                               tx.transport_block if ok else None, rsrp, tx.pscch_cyclic_shift))
        return SubframeReception(decoded, self.s_rssi_mw[c])
