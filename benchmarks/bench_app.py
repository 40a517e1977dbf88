"""Per-subframe cost of the layers above the radio: the Mode 4 MAC (observe + grant), the parallel
communications source and destination, the whole platoon application at leader and follower, against
the subframe receiver they run beside (same process, same run).

    python benchmarks/bench_app.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from node.app import AppConfig, VehicleApp, split_frames  # noqa: E402
from node.control import Cacc  # noqa: E402
from node.mac import MacConfig, SpsMac  # noqa: E402
from node.predictive import Destination, PredictiveConfig, Source  # noqa: E402
from sumo_bridge.protocol import WorldState  # noqa: E402

N_MS = 20_000


def per_ms_us(fn, n=N_MS) -> float:
    t0 = time.perf_counter()
    for k in range(n):
        fn(k)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    rng = np.random.default_rng(1)
    mac = SpsMac(MacConfig(t2=20), 2, 1)
    s_rssi = np.array([-95.0, -97.0])
    scis = [(0, 1, 100, 0, -80.0)]

    def mac_ms(k):
        mac.observe(k, s_rssi + rng.normal(), scis if k % 100 == 3 else ())
        mac.grant(k, 80 if k % 37 == 0 else None)

    config = PredictiveConfig(lms_ridge=100.0, confirmation_timeout_ms=50)
    source, destination = Source(config, 2, 1), Destination(config)

    def predictive_ms(k):
        t = k / 1000
        v = 10.0 + 0.5 * np.sin(t)
        packets = source.step(k, (10.0 + 0.1 * np.cos(t), v, 0.5 * np.cos(t)))
        for p in destination.step(k):
            source.on_packet(k, p)
        for p in packets:
            destination.on_packet(k, p)
        destination.estimate(2, k)

    app_config = AppConfig(mode="predictive", leader=1, platoon=(1, 2, 3), predictive=config,
                           cacc=Cacc(5.0, (-2.94, 4.0)))
    apps = [VehicleApp(app_config, v, 1) for v in (1, 2, 3)]

    def state(k):
        t = k / 1000
        v = 10.0 + 0.5 * np.sin(t)
        return WorldState(k=k, ids=np.array([1, 2, 3], np.int32), position_m=np.zeros((3, 3)),
                          velocity_mps=np.zeros((3, 3)), speed_mps=np.array([v, v, v]),
                          accel_mps2=np.full(3, 0.5 * np.cos(t)), heading_rad=np.zeros(3),
                          lane=np.zeros(3, np.int32), gap_m=np.array([np.nan, 5.0, 5.0]),
                          front=np.array([-1, 1, 2], np.int32))

    def app_ms(k):
        s = state(k)
        out = [app.step(k, s) for app in apps]
        for sender, frames in enumerate(out):
            for data in frames:
                for kind, body in split_frames(data):
                    for i, app in enumerate(apps):
                        if i != sender:
                            app.on_frame(k, kind, body, apps[sender].vehicle_id)
        for app in apps:
            app.log_rows(k)

    t_state = per_ms_us(state)
    results = {
        "MAC observe + grant (2 subchannels, selections included)": per_ms_us(mac_ms),
        "parallel communications: source + destination of one follower": per_ms_us(predictive_ms),
        "platoon application, leader + 2 followers (CACC, frames, logs)": per_ms_us(app_ms) - t_state,
    }
    from radio.numerology import numerology_for_bandwidth
    from radio.sidelink.pool import PAPER_POOL
    from radio.sidelink.receiver import SidelinkReceiver

    receiver = SidelinkReceiver(numerology_for_bandwidth(20), PAPER_POOL)
    noise = (rng.normal(size=30720) + 1j * rng.normal(size=30720)).astype(np.complex64) * 1e-6
    receiver.receive(noise, 0)
    rx_us = per_ms_us(lambda k: receiver.receive(noise, k % 10), 300)
    for name, us in results.items():
        print(f"{name:<66} {us:7.1f} us per ms  ({us / rx_us * 100:4.1f} % of one receiver subframe)")
    print(f"{'baseline: subframe receiver, noise only (same process)':<66} {rx_us:7.1f} us")


if __name__ == "__main__":
    main()
