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
- Decoding: the PSCCH by MIESM effective SINR over its 2 RBs and the PSCCH BLER table, then, if the
  SCI got through, the PSSCH by MIESM over its RBs at its modulation and the PSSCH BLER table of its
  (MCS, format, PRB count); each a Bernoulli draw from one seeded generator, in a fixed order.
- Measurements for the MAC's sensing, as SidelinkReceiver reports them: S-RSSI per subchannel (the
  power of every RE of the subchannel, noise included, 36.214 §5.1.28), PSSCH-RSRP of a decoded SCI
  (mean received power per PSSCH RE, noise excluded, §5.1.29); a receiver that hears nobody reports
  the noise floor, as the IQ receiver does for an IDLE subframe.
"""
from __future__ import annotations

import numpy as np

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
PSCCH_BITS_PER_SYMBOL = BITS_PER_SYMBOL["QPSK"]  # the PSCCH is always QPSK (36.211 §9.4.2)


class SubframeAbstraction:
    """Per subframe: {node id: (SidelinkTransmission, tx_power_dbm)} and positions in, every node's
    SubframeReception out (None for a node that transmitted: half duplex)."""

    def __init__(self, scene: ChannelScene, pool: SubchannelConfig, numerology: Numerology,
                 effective_sinr_db=None, pssch_bler=None, pscch_bler=None):
        from radio import abstraction

        self.scene = scene
        self.pool = pool
        self.numerology = numerology
        self.n_rb = numerology.n_rb
        self.effective_sinr_db = effective_sinr_db or abstraction.effective_sinr_db
        self.pssch_bler = pssch_bler or abstraction.pssch_bler
        self.pscch_bler = pscch_bler or abstraction.pscch_bler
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

    def _layout(self, tx: SidelinkTransmission):
        """(power share per RE per RB over the carrier (n_rb,), PSCCH RBs, PSSCH RBs, PSSCH format)."""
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

    def _audible(self, power_mw: np.ndarray) -> np.ndarray:
        """(T, R) bool: the links each receiver hears (scene.audible, column by column)."""
        heard = np.zeros(power_mw.shape, bool)
        for c in range(power_mw.shape[1]):
            heard[self.scene.audible(power_mw[:, c]), c] = True
        return heard

    def receptions(self, subframe: int, transmissions: dict, positions, velocities=None) -> dict:
        """{node id: SubframeReception, or None for a transmitter} of subframe k; all receivers at once."""
        scene = self.scene
        pos = scene.check_positions(positions)
        scene.observe_velocities(velocities)
        on_air = sorted((scene.index[node], tx, float(power)) for node, (tx, power) in transmissions.items())
        transmitting = [t[0] for t in on_air]
        receivers = scene.receivers(transmitting)
        out = {scene.ids[i]: None for i in transmitting}
        self.last_active_links = 0
        if not on_air or not receivers.size:
            out.update({scene.ids[j]: self._noise_floor for j in receivers})
            return out
        budget = scene.budget(pos, transmitting, receivers, [t[2] for t in on_air])
        heard = self._audible(budget.power_mw)  # (T, R)
        self.last_active_links = int(heard.sum())
        layouts = [self._layout(t[1]) for t in on_air]
        share = np.stack([layout[0] for layout in layouts])  # (T, RB) power per RE over the transmit power
        # Received power per RE, (T, R, instants, RB); without fading one instant says it all.
        power = (budget.power_mw * heard)[:, :, None, None] * share[:, None, None, :]
        if scene.spec.fading != "none":
            power = np.repeat(power, len(FADING_SYMBOLS), axis=2)
            for t, c in zip(*np.nonzero(heard)):
                power[t, c] *= self._rb_gains(on_air[t][0], receivers[c], subframe)
        total = power.sum(axis=0) + self.noise_re_mw  # (R, instants, RB)
        decoded: list[list] = [[] for _ in receivers]
        for t, (_, tx, _) in enumerate(on_air):
            _, pscch_rbs, pssch_rbs, n_subchannels, fmt = layouts[t]
            sinr = power[t] / (total - power[t])  # (R, instants, RB)
            rows = np.flatnonzero(heard[t])
            n = rows.size
            sci_ok = self._rng.random(n) >= self.pscch_bler(
                self.effective_sinr_db(sinr[rows][:, :, pscch_rbs].reshape(n, -1), PSCCH_BITS_PER_SYMBOL))
            rows = rows[sci_ok]
            n = rows.size
            if not n:
                continue
            bler = self.pssch_bler(tx.sci.mcs, fmt.n_prb, tx.sci.transmission_format, self.effective_sinr_db(
                sinr[rows][:, :, pssch_rbs].reshape(n, -1), BITS_PER_SYMBOL[fmt.scheme]))
            crc_ok = self._rng.random(n) >= bler
            rsrp = power[t][rows][:, :, pssch_rbs].reshape(n, -1).mean(axis=1)
            for c, ok, p in zip(rows.tolist(), crc_ok.tolist(), rsrp.tolist()):
                decoded[c].append(DecodedTransmission(tx.subchannel, n_subchannels, tx.sci,
                                                      tx.transport_block if ok else None, p, tx.pscch_cyclic_shift))
        mean_total = total.mean(axis=1)  # (R, RB)
        s_rssi = np.stack([mean_total[:, rbs].sum(axis=1) for rbs in self._subchannel_rbs], axis=1) * SUBCARRIERS_PER_RB
        for c, j in enumerate(receivers):
            if not heard[:, c].any():
                out[scene.ids[j]] = self._noise_floor  # IDLE, as the emulator answers
                continue
            found = sorted(decoded[c], key=lambda d: d.subchannel)  # the IQ receiver reports in subchannel order
            out[scene.ids[j]] = SubframeReception(found, s_rssi[c])
        return out
