"""The Mode 4 MAC's sensing (node.mac, 36.213 §14.1.1.6): µs per call on a realistic filled window.

The system level's load (issue 11: 200 vehicles on 2 km, 190 B at 10 Hz, five subchannels, a 1000 ms
sensing window): every subframe two vehicles transmit on their semi-persistent subchannels and the
others sense them, S-RSSI at a -99 dBm floor plus what reaches them (a log-distance loss over a 2 km
ring), an SCI from every transmitter heard above -110 dBm. After the window is full, per call:
record_sensing (one subframe of all 200 vehicles, as hil.system does), candidate_resources (a
semi-persistent selection, C_resel = 100) and channel_busy_ratio.
Baseline in the same process: node/mac.py as it was at --baseline (git history; the numpy version
before the compiled kernels), on the same sensing, with the ratio; its results are checked equal.

    .venv/bin/python benchmarks/bench_mac.py [--baseline ac249a8] [--repeats 300]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import types
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import median_us  # noqa: E402

import node.mac  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
N_VEHICLES, N_SUBCHANNELS, WINDOW_MS = 200, 5, 1000
FILL_MS = 1100  # the sensing window full, and then some


def sensing(n_subframes: int, seed: int = 1):
    """Per subframe: (transmitters, listeners, S-RSSI mW (listeners, subchannels), SCI columns)."""
    rng = np.random.default_rng(seed)
    position = rng.uniform(0, 2000, N_VEHICLES)
    phase = rng.permutation(N_VEHICLES) % 100  # 10 Hz: two vehicles start every subframe
    subchannel = rng.integers(0, N_SUBCHANNELS, N_VEHICLES)
    distance = np.abs(position[:, None] - position[None, :])
    distance = np.maximum(np.minimum(distance, 2000 - distance), 3.0)  # the road wraps around
    rx_dbm = 23.0 - (40.0 + 30.0 * np.log10(distance))
    out = []
    for k in range(n_subframes):
        tx = np.flatnonzero(phase == k % 100)
        listeners = np.setdiff1d(np.arange(N_VEHICLES), tx)
        rssi = np.full((len(listeners), N_SUBCHANNELS), 10 ** (-99.0 / 10))
        columns = [[], [], [], [], []]
        for t in tx.tolist():
            p_dbm = rx_dbm[listeners, t] + rng.normal(0, 3, len(listeners))
            rssi[:, subchannel[t]] += 10 ** (p_dbm / 10)
            heard = p_dbm > -110.0
            for column, values in zip(columns, (listeners[heard], np.full(heard.sum(), subchannel[t]),
                                                np.ones(heard.sum(), int), np.full(heard.sum(), 100),
                                                p_dbm[heard] - 10 * np.log10(240))):  # RSRP: per RE of 20 RB
                column.extend(values.tolist())
        out.append((tx, listeners, rssi, tuple(np.array(c) for c in columns)))
    return out


def filled(mac_module, history):
    """The module's shared buffers after `history`, and one MAC per vehicle on them."""
    buffers = mac_module.SensingBuffers.empty(N_VEHICLES, WINDOW_MS, N_SUBCHANNELS)
    for k, (tx, listeners, rssi, scis) in enumerate(history):
        buffers.tx_k[tx, k % WINDOW_MS], buffers.sensed_k[tx, k % WINDOW_MS] = k, -1  # as SpsMac.grant does
        mac_module.record_sensing(buffers, listeners, k, rssi, scis)
    macs = [mac_module.SpsMac(mac_module.MacConfig(), N_SUBCHANNELS, rng_seed=v, buffers=buffers, index=v)
            for v in range(N_VEHICLES)]
    return buffers, macs


def timings(mac_module, history, more, repeats):
    buffers, macs = filled(mac_module, history)
    n = len(history)

    def record(i):
        tx, listeners, rssi, scis = more[i % len(more)]
        mac_module.record_sensing(buffers, listeners, n + i, rssi, scis)

    reports = []
    out = {
        "candidate_resources": median_us(
            lambda i: reports.append(macs[i % N_VEHICLES].candidate_resources(n, 100, c_resel=100)), repeats),
        "channel_busy_ratio": median_us(lambda i: macs[i % N_VEHICLES].channel_busy_ratio(n), repeats),
        "record_sensing": median_us(record, min(repeats, len(more) - 1)),
    }
    return out, reports, [m.channel_busy_ratio(n) for m in macs]


def baseline_module(commit: str):
    """node/mac.py at `commit`, as a module (None if git or the commit is not there)."""
    try:
        source = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:node/mac.py"], capture_output=True,
                                text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    module = types.ModuleType("mac_baseline")
    sys.modules[module.__name__] = module  # its dataclasses look their module up
    exec(compile(source, f"{commit}:node/mac.py", "exec"), module.__dict__)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="ac249a8", help="git commit of the numpy MAC to compare with")
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()
    history = sensing(FILL_MS + 100)
    history, more = history[:FILL_MS], history[FILL_MS:]
    sci_per_subframe = np.mean([len(h[3][0]) for h in history])
    print(f"{N_VEHICLES} vehicles, {N_SUBCHANNELS} subchannels, {WINDOW_MS} ms window, "
          f"{sci_per_subframe:.0f} SCIs decoded per subframe")
    now, reports, cbr = timings(node.mac, history, more, args.repeats)
    old = baseline_module(args.baseline)
    if old is None:
        print(f"baseline {args.baseline}: not in this checkout's git history, figures alone")
        base = {}
    else:
        base, base_reports, base_cbr = timings(old, history, more, args.repeats)
        # S_B breaks ties in E its own way since the fused selection (a uniform key per candidate, not
        # a permutation of S_A): the same size, and the same S_A and Th.
        same = cbr == base_cbr and all(np.array_equal(a.s_a, b.s_a) and len(a.s_b) == len(b.s_b)
                                       and a.threshold_dbm == b.threshold_dbm for a, b in zip(reports, base_reports))
        print(f"baseline: node/mac.py at {args.baseline}; same S_A, Th, |S_B| and CBR: {same}")
    print(f"{'call':>20} {'us':>9} {'baseline us':>12} {'x faster':>9}")
    for name, us in now.items():
        b = base.get(name, float("nan"))
        print(f"{name:>20} {us:9.1f} {b:12.1f} {b / us:9.1f}")


if __name__ == "__main__":
    main()
