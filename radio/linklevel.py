"""Link-level Monte Carlo: BER/BLER of uncoded modulation, the raw TBCC and turbo codes, and the whole
PSCCH and PSSCH chains through IQ, over AWGN or fading.

The IQ chains decode with the real receiver (DMRS channel estimation) or, with receiver="genie", with
the fading generator's true channel per symbol and subcarrier through the same equaliser and decoders
(genie_channel): the reference that separates channel estimation from the rest of the receiver.

Reproducible: frame batch b of SNR point p draws from SeedSequence(seed, spawn_key=(p, b)), and batches
are consumed in order, so the result is the same whatever the number of worker processes.
"""
from __future__ import annotations

import math
import os
import signal
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from functools import cache

import numpy as np

from radio import modulation
from radio.channel.fading import DOPPLER_SPECTRA, FADING_MODELS, FadingChannel, doppler_hz, fading_channel
from radio.channel.noise import awgn
from radio.numerology import NUMEROLOGY_20MHZ, SUBCARRIERS_PER_RB
from radio.sidelink.pool import PAPER_POOL, SubchannelConfig
from radio.sidelink.receiver import DECISION_DIRECTED_ITERATIONS

EXPERIMENTS = ("uncoded", "tbcc", "turbo", "pscch", "pssch")
RECEIVERS = ("estimated", "genie")
CHANNELS = ("awgn", *FADING_MODELS)
CARRIER_HZ = 5.9e9
# Consecutive frames of one batch are this far apart, like a periodic status message (fading decorrelates).
FRAME_SPACING_MS = 10


@dataclass(frozen=True)
class LinkConfig:
    """One link-level experiment. The SNR axis is Eb/N0 for uncoded and raw codes, and the SNR per
    resource element (Es/N0 of a PSSCH RE) for the IQ chains."""

    experiment: str = "pssch"
    scheme: str = "QPSK"  # uncoded only
    block_size: int | None = None  # raw codes: K (default 40 for TBCC, 6144 for turbo)
    iterations: int = 8  # turbo
    algorithm: str = "maxlog"  # turbo: maxlog or logmap
    mcs: int = 10  # PSSCH
    transmission_format: int = 0  # PSSCH: 1 = Rel-15 (64QAM, TBS scaling)
    payload_bytes: int | None = None  # PSSCH: None = the whole TBS
    n_subchannels: int = 1
    pool: SubchannelConfig = PAPER_POOL
    channel: str = "awgn"
    speed_mps: float = 0.0  # relative speed for the Doppler at 5.9 GHz
    k_factor_db: float = 10.0  # rician only
    cfo_hz: float = 0.0  # IQ chains: carrier frequency offset of the transmitter
    delay_samples: int = 0  # IQ chains: propagation delay (integer samples)
    doppler_spectrum: str = "clarke"  # fading: "clarke" (one end moving) or "v2v" (both ends, radio.channel.fading)
    receiver: str = "estimated"  # IQ chains: "estimated" (DMRS) or "genie" (the fading generator's true channel)
    frames_per_batch: int = 20
    # IQ chains, "estimated": PSSCH channel re-estimations from decisions after a failed CRC (receiver.py)
    decision_directed_iterations: int = DECISION_DIRECTED_ITERATIONS

    def __post_init__(self) -> None:
        if self.experiment not in EXPERIMENTS:
            raise ValueError(f"experiment must be one of {EXPERIMENTS}, got {self.experiment!r}")
        if self.channel not in CHANNELS:
            raise ValueError(f"channel must be one of {CHANNELS}, got {self.channel!r}")
        if self.experiment in ("uncoded", "tbcc", "turbo") and self.channel not in ("awgn", "rayleigh", "rician"):
            raise ValueError(f"multipath channel {self.channel!r} applies to the IQ chains (pscch, pssch) only")
        if self.scheme not in modulation.BITS_PER_SYMBOL:
            raise ValueError(f"scheme must be one of {sorted(modulation.BITS_PER_SYMBOL)}, got {self.scheme!r}")
        if self.algorithm not in ("maxlog", "logmap"):
            raise ValueError(f"algorithm must be maxlog or logmap, got {self.algorithm!r}")
        if self.speed_mps < 0 or self.frames_per_batch < 1 or self.iterations < 1:
            raise ValueError("speed_mps must be >= 0, frames_per_batch and iterations >= 1")
        if self.delay_samples < 0:
            raise ValueError(f"delay_samples must be >= 0, got {self.delay_samples}")
        if self.doppler_spectrum not in DOPPLER_SPECTRA:
            raise ValueError(f"doppler_spectrum must be one of {DOPPLER_SPECTRA}, got {self.doppler_spectrum!r}")
        if self.receiver not in RECEIVERS:
            raise ValueError(f"receiver must be one of {RECEIVERS}, got {self.receiver!r}")
        if self.receiver == "genie" and (self.experiment not in ("pscch", "pssch") or self.cfo_hz or self.delay_samples):
            raise ValueError("receiver 'genie' applies to the pscch/pssch chains with cfo_hz = 0 and delay_samples = 0")

    @property
    def snr_axis(self) -> str:
        return "ebn0_db" if self.experiment in ("uncoded", "tbcc", "turbo") else "snr_db"

    @property
    def k(self) -> int:
        if self.block_size is not None:
            return self.block_size
        return 40 if self.experiment == "tbcc" else 6144


@dataclass
class PointResult:
    """Counts at one SNR point."""

    snr_db: float
    frames: int = 0
    frame_errors: int = 0
    bits: int = 0
    bit_errors: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def bler(self) -> float:
        return self.frame_errors / self.frames if self.frames else math.nan

    @property
    def ber(self) -> float:
        return self.bit_errors / self.bits if self.bits else math.nan

    def add(self, other: "PointResult") -> None:
        self.frames += other.frames
        self.frame_errors += other.frame_errors
        self.bits += other.bits
        self.bit_errors += other.bit_errors
        for key, value in other.extra.items():
            self.extra[key] = self.extra.get(key, 0) + value

    def as_row(self) -> dict:
        return {"snr_db": self.snr_db, "frames": self.frames, "frame_errors": self.frame_errors,
                "bler": self.bler, "bits": self.bits, "bit_errors": self.bit_errors, "ber": self.ber, **self.extra}


def pssch_format_of(config: LinkConfig):
    """The PSSCH format (PRBs, modulation, TBS) the configuration transmits."""
    from radio.sidelink.pssch import PsschFormat

    return PsschFormat.from_mcs(config.mcs, config.pool.pssch_n_prb(config.n_subchannels), config.transmission_format)


def spectral_efficiency(config: LinkConfig) -> float:
    """Information bits per transmitted data resource element (9 symbols x 12 N_PRB) of the PSSCH."""
    fmt = pssch_format_of(config)
    return fmt.tbs / (9 * SUBCARRIERS_PER_RB * fmt.n_prb)


def shannon_snr_db(efficiency: float) -> float:
    """The AWGN Shannon bound: the least SNR carrying `efficiency` bit/s/Hz, 10 log10(2^eta - 1)."""
    return 10 * math.log10(2**efficiency - 1)


# --- frame simulators (run in worker processes) -------------------------------------------------


# Symbol-level experiments send one symbol per SC-FDMA symbol time (1 ms / 14), as on one subcarrier,
# so a frame spans many fades at vehicular Doppler and the BER averages over the fading distribution.
SYMBOL_LEVEL_RATE_HZ = 14_000.0


def _flat_gains(config: LinkConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """Per-symbol flat fading gains for the symbol-level experiments."""
    if config.channel == "awgn":
        return np.ones(n, dtype=np.complex64)
    k_factor = config.k_factor_db if config.channel == "rician" else None
    channel = FadingChannel("flat", doppler_hz(config.speed_mps, CARRIER_HZ), SYMBOL_LEVEL_RATE_HZ,
                            rng, k_factor_db=k_factor)
    return channel.apply(np.ones(n, dtype=np.complex64))


def _uncoded_batch(config: LinkConfig, ebn0_db: float, rng: np.random.Generator) -> PointResult:
    q = modulation.BITS_PER_SYMBOL[config.scheme]
    n_bits = 8640 // q * q
    noise_var = 1.0 / (q * 10 ** (ebn0_db / 10))
    result = PointResult(ebn0_db)
    for _ in range(config.frames_per_batch):
        bits = rng.integers(0, 2, n_bits, dtype=np.uint8)
        x = modulation.modulate(bits, config.scheme)
        h = _flat_gains(config, x.size, rng)
        y = awgn(h * x, noise_var, rng)
        llr = modulation.demodulate(y / h, config.scheme, noise_var / np.abs(h) ** 2)
        errors = int(np.count_nonzero((llr < 0) != bits))
        result.add(PointResult(ebn0_db, 1, int(errors > 0), n_bits, errors))
    return result


def _bpsk_llr(coded: np.ndarray, rate: float, ebn0_db: float, config: LinkConfig, rng) -> np.ndarray:
    """LLRs of BPSK-modulated coded bits over the configured channel, perfect CSI."""
    sigma2 = 1.0 / (2 * rate * 10 ** (ebn0_db / 10))  # per real dimension, Es = 1
    x = 1.0 - 2.0 * coded.reshape(-1).astype(np.float64)
    h = _flat_gains(config, x.size, rng)
    noise = np.sqrt(sigma2) * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))
    y = h * x + noise
    return (2 * np.real(np.conj(h) * y) / sigma2).reshape(coded.shape)


def _raw_code_batch(config: LinkConfig, ebn0_db: float, rng: np.random.Generator) -> PointResult:
    from radio.coding import tbcc, turbo

    k = config.k
    result = PointResult(ebn0_db)
    for _ in range(config.frames_per_batch):
        c = rng.integers(0, 2, k, dtype=np.uint8)
        if config.experiment == "tbcc":
            coded = tbcc.encode(c)
            decoded = tbcc.decode(_bpsk_llr(coded, 1 / 3, ebn0_db, config, rng))
        else:
            coded = turbo.encode(c)
            llr = _bpsk_llr(coded, k / coded.size, ebn0_db, config, rng)
            decoded = turbo.decode(llr, iterations=config.iterations, algorithm=config.algorithm)
        errors = int(np.count_nonzero(decoded != c))
        result.add(PointResult(ebn0_db, 1, int(errors > 0), k, errors))
    return result


@cache
def _chain(config: LinkConfig):
    from radio.sidelink.receiver import SidelinkReceiver
    from radio.sidelink.transmitter import SidelinkTransmitter

    numerology = NUMEROLOGY_20MHZ
    return SidelinkTransmitter(numerology, config.pool), SidelinkReceiver(
        numerology, config.pool, decision_directed_iterations=config.decision_directed_iterations)


def _iq_channel(config: LinkConfig, rng: np.random.Generator):
    if config.channel == "awgn":
        return None
    return fading_channel(config.channel, doppler_hz(config.speed_mps, CARRIER_HZ), NUMEROLOGY_20MHZ.sample_rate_hz,
                          rng, config.k_factor_db, doppler_spectrum=config.doppler_spectrum)


# Points per FFT window at which the genie averages the channel (midpoint rule: the window's mean
# channel is what multiplies each subcarrier; the rest of its variation is inter-carrier interference).
_GENIE_POINTS = 8


@cache
def _genie_layout(numerology) -> tuple[np.ndarray, np.ndarray]:
    """Sample offsets (14, _GENIE_POINTS) in the subframe where the genie evaluates the channel of each
    SC-FDMA symbol's FFT window, and the baseband frequency of every grid subcarrier in cycles per sample."""
    from radio.ofdm import ScFdmaDemodulator

    advance = ScFdmaDemodulator(numerology).window_advance
    n = numerology.n_fft
    starts = np.array([numerology.symbol_start(l) + numerology.cp_length(l) - advance for l in range(14)])
    offsets = starts[:, None] + ((np.arange(_GENIE_POINTS) + 0.5) * n / _GENIE_POINTS).astype(np.int64)[None, :]
    k = np.arange(numerology.n_subcarriers)
    return offsets, (k - numerology.n_subcarriers / 2 + 0.5) / n


def genie_channel(channel: FadingChannel | None, numerology, start_sample: int) -> np.ndarray:
    """The true channel (14, 12 N_RB) of every SC-FDMA symbol and subcarrier of the subframe that starts
    at absolute sample start_sample: each tap's gain averaged over the symbol's FFT window (the
    demodulator's window, N_CP/4 into the CP, whose phase it compensates), then
    H[l, k] = sum_d h_d exp(-j 2 pi f_k d) with f_k the subcarrier's frequency (half-subcarrier shift
    included). All ones for AWGN."""
    if channel is None:
        return np.ones((14, numerology.n_subcarriers), np.complex64)
    offsets, f = _genie_layout(numerology)
    h = channel.impulse_response(start_sample + offsets.reshape(-1))  # (14 * points, delays)
    h = h.reshape(14, _GENIE_POINTS, -1).mean(axis=1)[:, channel.delays_samples]
    steering = np.exp(-2j * np.pi * np.outer(channel.delays_samples, f))
    return (h @ steering).astype(np.complex64)


def _genie_receive(transmitter, receiver, tx, n_ssf, grid, h_true, noise_var, residual):
    """Decode tx from a demodulated grid with the true channel h_true (14, K) in place of the DMRS
    estimate, through the receiver's own equaliser, demapper and decoders. The noise variance of each
    symbol is noise_var plus the mean power of `residual` (the noise-free grid minus h_true times the
    sent grid: inter-carrier and inter-symbol interference) over the allocation's REs of that symbol.
    Returns (sci_ok, transport block or None)."""
    from radio.estimation import equalize_data
    from radio.numerology import DATA_SYMBOLS
    from radio.sidelink import pscch, pssch
    from radio.sidelink.transmitter import PSCCH_AMPLITUDE, _pack, pssch_format

    pool = transmitter.pool
    rows = list(DATA_SYMBOLS)

    def equalise(first, m, gain):
        cols = slice(first, first + m)
        nv = noise_var + np.mean(np.abs(residual[rows, cols]) ** 2, axis=1) / gain ** 2
        return equalize_data(grid, first, np.ascontiguousarray(gain * h_true[rows, cols]), gain ** 2 * nv)

    first = pool.pscch_first_prb(tx.subchannel) * SUBCARRIERS_PER_RB
    bits, n_id_x = pscch.decode(*equalise(first, pscch.PSCCH_SUBCARRIERS, PSCCH_AMPLITUDE))
    if bits is None or not np.array_equal(bits, _pack(tx.sci, pool.riv_bits)):
        return False, None
    n_subchannels, fmt = pssch_format(pool, tx.sci)
    first = pool.pssch_first_prb(tx.subchannel, n_subchannels) * SUBCARRIERS_PER_RB
    symbols, nv = equalise(first, fmt.n_subcarriers, 1.0)
    return True, pssch.decode(symbols, nv, fmt, n_id_x, n_ssf, tx.sci.retransmission, receiver.turbo_iterations,
                              receiver.turbo_algorithm)


def _chain_batch(config: LinkConfig, snr_db: float, rng: np.random.Generator, observe=None) -> PointResult:
    from radio.sidelink.transmitter import make_transmission

    transmitter, receiver = _chain(config)
    fmt = pssch_format_of(config)
    payload_bytes = config.payload_bytes if config.payload_bytes is not None else fmt.tbs // 8
    noise_var = 10 ** (-snr_db / 10)
    channel = _iq_channel(config, rng)
    n = transmitter.numerology.samples_per_subframe
    time = np.arange(n) / transmitter.numerology.sample_rate_hz
    result = PointResult(snr_db, extra={"sci_errors": 0})
    for i in range(config.frames_per_batch):
        payload = rng.integers(0, 256, payload_bytes, dtype=np.uint8).tobytes()
        tx = make_transmission(config.pool, payload, 0, config.n_subchannels, config.mcs, config.transmission_format,
                               pscch_cyclic_shift=int(rng.choice((0, 3, 6, 9))))
        n_ssf = i % 10
        x = transmitter.transmit([tx], n_ssf)
        start = i * FRAME_SPACING_MS * n
        if channel is not None:
            x = channel.apply(x, start_sample=start)
        if config.cfo_hz:
            x = (x * np.exp(2j * np.pi * config.cfo_hz * time)).astype(np.complex64)
        if config.delay_samples:
            x = np.concatenate([np.zeros(config.delay_samples, np.complex64), x[: n - config.delay_samples]])
        y = awgn(x, noise_var, rng)
        if config.receiver == "genie":
            demodulate = receiver._demodulator._demodulate
            h_true = genie_channel(channel, transmitter.numerology, start)
            k = transmitter.numerology.n_subcarriers
            residual = demodulate(x)[:, :k] - h_true * transmitter.grid([tx], n_ssf)
            sci_ok, tb = _genie_receive(transmitter, receiver, tx, n_ssf, demodulate(y), h_true, noise_var, residual)
        else:
            match = [d for d in receiver.receive(y, n_ssf).decoded if d.subchannel == 0]
            sci_ok = bool(match) and match[0].sci == tx.sci
            tb = match[0].transport_block if sci_ok else None
        if config.experiment == "pscch":
            ok, bits, errors = sci_ok, 32, 0 if sci_ok else 32
        else:
            ok = sci_ok and tb is not None and np.array_equal(tb, tx.transport_block)
            bits, errors = fmt.tbs, 0 if ok else fmt.tbs
        result.add(PointResult(snr_db, 1, int(not ok), bits, errors, {"sci_errors": int(not sci_ok)}))
        if observe is not None:  # per-frame records of the PHY abstraction's validation
            observe(channel=channel, start_sample=start, sci_ok=sci_ok, ok=ok)
    return result


def run_batch(config: LinkConfig, snr_db: float, seed: int, point: int, batch: int, observe=None) -> PointResult:
    """Simulate one batch of frames at one SNR point, seeded by (seed, point, batch). IQ chains only:
    observe(channel=, start_sample=, sci_ok=, ok=) is called after each frame (FadingChannel or None)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(point, batch)))
    if config.experiment == "uncoded":
        return _uncoded_batch(config, snr_db, rng)
    if config.experiment in ("tbcc", "turbo"):
        return _raw_code_batch(config, snr_db, rng)
    return _chain_batch(config, snr_db, rng, observe)


# --- the sweep -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class StopRule:
    """A point ends once it has counted `min_frame_errors` frame errors or run `max_frames` frames;
    the sweep ends after the first point whose BLER falls below `min_bler`."""

    min_frame_errors: int = 100
    max_frames: int = 10_000
    min_bler: float = 0.0


def leave_ctrl_c_to_the_parent() -> None:
    """A pool worker ignores SIGINT: the terminal's Ctrl-C reaches the whole process group, and a worker
    interrupted inside the pool's queue can leave its lock held and the parent's shutdown waiting on it
    for good (seen under load). The parent stops the pool itself, after the batches in flight."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def sweep(
    config: LinkConfig,
    snrs_db: list[float],
    seed: int = 1,
    stop: StopRule = StopRule(),
    workers: int | None = None,
    progress=None,
) -> Iterator[PointResult]:
    """Yield one PointResult per SNR point as soon as it is complete. `progress(frames_done)` is
    called after every batch. Uses `workers` processes (default: every core)."""
    workers = workers or os.cpu_count() or 1
    max_batches = math.ceil(stop.max_frames / config.frames_per_batch)
    executor = ProcessPoolExecutor(workers, initializer=leave_ctrl_c_to_the_parent) if workers > 1 else None
    try:
        for p, snr in enumerate(snrs_db):
            result = PointResult(float(snr), extra={"sci_errors": 0} if config.experiment in ("pscch", "pssch") else {})
            pending: list = []
            next_batch = 0
            while result.frame_errors < stop.min_frame_errors and result.frames < stop.max_frames:
                # Keep a bounded window in flight and consume it in order, for reproducibility.
                while executor and len(pending) < 2 * workers and next_batch < max_batches:
                    pending.append(executor.submit(run_batch, config, snr, seed, p, next_batch))
                    next_batch += 1
                if executor:
                    if not pending:
                        break
                    batch = pending.pop(0).result()
                else:
                    if next_batch >= max_batches:
                        break
                    batch = run_batch(config, snr, seed, p, next_batch)
                    next_batch += 1
                result.add(batch)
                if progress:
                    progress(batch.frames)
            for future in pending:
                future.cancel()
            yield result
            if result.frames and result.bler < stop.min_bler:
                break
    finally:
        if executor:
            executor.shutdown(wait=True, cancel_futures=True)


def config_summary(config: LinkConfig) -> dict:
    """A JSON-friendly description of the configuration, with the PSSCH format when relevant."""
    summary = asdict(config)
    summary["pool"] = asdict(config.pool)
    if config.experiment in ("pscch", "pssch"):
        fmt = pssch_format_of(config)
        summary.update(tbs=fmt.tbs, n_prb=fmt.n_prb, modulation=fmt.scheme, code_rate=fmt.code_rate)
        if config.experiment == "pssch":
            eta = spectral_efficiency(config)
            summary.update(spectral_efficiency=eta, shannon_snr_db=shannon_snr_db(eta))
    return summary


__all__ = ["LinkConfig", "PointResult", "StopRule", "sweep", "run_batch", "spectral_efficiency", "shannon_snr_db",
           "config_summary", "genie_channel", "EXPERIMENTS", "CHANNELS", "RECEIVERS"]
