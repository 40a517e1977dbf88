"""Subframe transmitter and receiver speed at 20 MHz, one core.

Receiver: SC-FDMA demodulation, blind PSCCH decoding on both subchannels, one PSSCH at 64QAM (Rel-15
format 1) carrying a 300-byte payload. Goal: receive <= 0.5 ms, transmit <= 0.3 ms. The baseline is a
subframe with nothing decodable (demodulation and PSCCH search only), measured in the same run.

    python benchmarks/bench_sidelink.py [--stages]

--stages also times the receiver's and transmitter's stages one by one on the paper-pool subframe
(each repeated on its own, so with warmer caches than inside a whole subframe: the sum comes out
below the subframe time).
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, as hil/launcher.py runs the nodes

import numpy as np  # noqa: E402

from radio.channel.noise import awgn  # noqa: E402
from radio.dmrs import pscch_dmrs, pssch_dmrs  # noqa: E402
from radio.estimation import cfo_and_std_checked, equalize_data, estimate_data_channel  # noqa: E402
from radio.numerology import SUBCARRIERS_PER_RB  # noqa: E402
from radio.ofdm import check_subframe_samples  # noqa: E402
from radio.sidelink import pscch, pssch  # noqa: E402
from radio.sidelink.pool import PAPER_POOL, SubchannelConfig  # noqa: E402
from radio.sidelink.receiver import SidelinkReceiver  # noqa: E402
from radio.sidelink.sci import pack  # noqa: E402
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission, pssch_format  # noqa: E402


CLOCK = time.perf_counter


def best_of(fn, repeats=200, rounds=5):
    """Median over `rounds` of the mean time of `repeats` calls, in microseconds (CLOCK: wall or CPU)."""
    fn()
    times = []
    for _ in range(rounds):
        start = CLOCK()
        for _ in range(repeats):
            fn()
        times.append((CLOCK() - start) / repeats * 1e6)
    return float(np.median(times))


def stages(pool, tx, samples) -> None:
    """Per-stage times of receiving `samples` (one transmission on air) and of transmitting `tx`."""
    tx_chain, rx_chain = SidelinkTransmitter(pool=pool), SidelinkReceiver(pool=pool)
    num = rx_chain.numerology
    x = check_subframe_samples(samples, num)
    grid = rx_chain._demodulator._demodulate(x)  # as the receiver holds it: (14, N_FFT)
    n_subchannels, fmt = pssch_format(pool, tx.sci)
    control_first = pool.pscch_first_prb(tx.subchannel) * SUBCARRIERS_PER_RB
    data_first = pool.pssch_first_prb(tx.subchannel, n_subchannels) * SUBCARRIERS_PER_RB
    _, n_id_x = pscch.encode(pack(tx.sci, pool.riv_bits))
    control_ref, data_ref = pscch_dmrs(tx.pscch_cyclic_shift), pssch_dmrs(n_id_x, 0, fmt.n_prb)
    h_c, nv_c, _, ev_c = estimate_data_channel(grid, control_first, control_ref)
    nv_c = nv_c + ev_c
    y_c, nv_c = equalize_data(grid, control_first, h_c, nv_c)
    h_d, nv_d, _, ev_d = estimate_data_channel(grid, data_first, data_ref)
    nv_d = nv_d + ev_d
    y_d, nv_d = equalize_data(grid, data_first, h_d, nv_d)
    empty = next(m for m in range(pool.n_subchannels) if m != tx.subchannel)
    tx_grid = tx_chain.grid([tx], 0)
    rows = [
        ("receive: validation of the samples", lambda: check_subframe_samples(samples, num)),
        ("receive: SC-FDMA demodulation (13 FFTs of 2048)", lambda: rx_chain._demodulator._demodulate(x)),
        ("receive: CP CFO estimate", lambda: cfo_and_std_checked(x, num)),
        ("receive: S-RSSI", lambda: rx_chain._s_rssi(grid)),
        ("receive: PSCCH search, empty subchannel", lambda: rx_chain._decode_pscch(grid, empty)),
        ("receive: PSCCH found and decoded", lambda: rx_chain._decode_pscch(grid, tx.subchannel)),
        ("receive:   of which channel estimate", lambda: estimate_data_channel(grid, control_first, control_ref)),
        ("receive:   of which equalisation", lambda: equalize_data(grid, control_first, h_c, nv_c)),
        ("receive:   of which SCI decoding", lambda: pscch.decode(y_c, nv_c)),
        ("receive: PSSCH channel estimate", lambda: estimate_data_channel(grid, data_first, data_ref)),
        ("receive: PSSCH equalisation", lambda: equalize_data(grid, data_first, h_d, nv_d)),
        ("receive: PSSCH demapping .. turbo decoding .. CRC", lambda: pssch.decode(
            y_d, nv_d, fmt, n_id_x, 0, tx.sci.retransmission, rx_chain.turbo_iterations)),
        ("transmit: resource grid (PSCCH + PSSCH encoding)", lambda: tx_chain.grid([tx], 0)),
        ("transmit:   of which PSSCH encoding", lambda: pssch.encode(tx.transport_block, fmt, n_id_x, 0)),
        ("transmit: SC-FDMA modulation (13 IFFTs of 2048)", lambda: tx_chain._modulator.modulate(tx_grid)),
    ]
    for name, fn in rows:
        print(f"  {name:58s} {best_of(fn, repeats=100):8.1f} us")


def failed_pssch(pool, tx, rng, rounds=7) -> None:
    """A subframe whose SCI decodes but whose PSSCH fails its CRC (64QAM at 8 dB): the receiver with and
    without the decision-directed re-estimations it runs only then, and a decodable subframe with them
    enabled and disabled (they must cost nothing there). The two settings alternate over `rounds`
    rounds and the best of each is kept, so that a loaded machine's slow spells hit both alike."""
    tx_chain = SidelinkTransmitter(pool=pool)
    clean = tx_chain.transmit([tx], 0)
    bad = awgn(clean, 10 ** (-8 / 10), rng)
    good = awgn(clean, 10 ** (-25 / 10), rng)
    settings = (0, SidelinkReceiver().decision_directed_iterations)
    receivers = [SidelinkReceiver(pool=pool, decision_directed_iterations=n) for n in settings]
    for rx_chain in receivers:
        (decoded,) = rx_chain.receive(bad, 0).decoded
        assert decoded.transport_block is None, "the failed-PSSCH subframe must fail"
    best = {n: [np.inf, np.inf] for n in settings}
    for _ in range(rounds):
        for n, rx_chain in zip(settings, receivers):
            t_bad = best_of(lambda: rx_chain.receive(bad, 0), repeats=10, rounds=1)
            t_good = best_of(lambda: rx_chain.receive(good, 0), repeats=100, rounds=1)
            best[n] = [min(best[n][0], t_bad), min(best[n][1], t_good)]
    for n, (t_bad, t_good) in best.items():
        print(f"rx, {n} decision-directed re-estimations: PSSCH CRC failed {t_bad:8.1f} us, "
              f"decoded {t_good:8.1f} us (best of {rounds} alternating rounds)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stages", action="store_true", help="also time the stages of the paper-pool case")
    parser.add_argument("--cpu", action="store_true", help="process CPU time instead of wall time (loaded machine)")
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.process_time if args.cpu else time.perf_counter
    rng = np.random.default_rng(0)
    payload = rng.integers(0, 256, 300, dtype=np.uint8).tobytes()
    cases = [
        ("paper pool (2 x 26 RB), 24 PRB, MCS 21 64QAM, TBS 8248", PAPER_POOL, 21),
        ("10 x 10 RB pool, 8 PRB, MCS 22 64QAM, TBS 2536", SubchannelConfig(n_subchannels=10, subchannel_size_rb=10), 22),
    ]
    print(f"{'case':58s} {'tx us':>8s} {'rx us':>8s} {'rx idle-air us':>15s}")
    first_case = None
    for name, pool, mcs in cases:
        tx_chain, rx_chain = SidelinkTransmitter(pool=pool), SidelinkReceiver(pool=pool)
        tx = make_transmission(pool, payload, 1, mcs=mcs, transmission_format=1)
        samples = awgn(tx_chain.transmit([tx], 0), 10 ** (-25 / 10), rng)
        (decoded,) = rx_chain.receive(samples, 0).decoded
        assert decoded.transport_block is not None, "benchmark subframe must decode"
        first_case = first_case or (pool, tx, samples)
        noise = awgn(np.zeros_like(samples), 1e-3, rng)
        t_tx = best_of(lambda: tx_chain.transmit([tx], 0))
        t_rx = best_of(lambda: rx_chain.receive(samples, 0))
        t_noise = best_of(lambda: rx_chain.receive(noise, 0))
        print(f"{name:58s} {t_tx:8.1f} {t_rx:8.1f} {t_noise:15.1f}")
    print("goals: transmit <= 300 us, receive <= 500 us (one core)")
    failed_pssch(*first_case[:2], rng)
    if args.stages:
        print(f"stages, {cases[0][0]}:")
        stages(*first_case)


if __name__ == "__main__":
    main()
