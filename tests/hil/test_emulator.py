"""The channel emulator: the core against the radio's own receiver and the link budget, the process over
real ZMQ sockets with the real node-side front end."""
from __future__ import annotations

import json
import math
import socket
import threading
import time

import numpy as np
import pytest
import zmq

from hil.emulator import (
    EXIT_BAD_SCENARIO,
    EXIT_LOCKSTEP_LOST,
    EXIT_OK,
    EXIT_PEER_TIMEOUT,
    EmulatorCore,
    emulator_main,
    position_at,
    positions_at,
    run_emulator,
)
from hil.scenario import load
from radio.channel.link import SPEED_OF_LIGHT_MPS, transmitted_samples
from radio.channel.pathloss import get_path_loss_model
from radio.iq import IDLE, SILENT, EmulatorFrontEnd, IqHeader, decode, encode, routing_id
from radio.numerology import NUMEROLOGY_20MHZ
from radio.sidelink.pool import PAPER_POOL
from radio.sidelink.receiver import SidelinkReceiver
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission

N = NUMEROLOGY_20MHZ.samples_per_subframe
FS = NUMEROLOGY_20MHZ.sample_rate_hz
FC = 5.9e9
ACTIVE = transmitted_samples(NUMEROLOGY_20MHZ)  # samples before the guard symbol
PAYLOAD_A = bytes(range(100))
PAYLOAD_B = bytes(range(100, 200))


def scenario(xs, *, duration_ms=10, seed=7, ppm=None, run=None, **channel):
    """Vehicles with ids 1..len(xs) on the x axis at xs (m), everything else default unless given."""
    vehicles = [{"id": i + 1, "position_m": [float(x), 0.0, 1.5]} for i, x in enumerate(xs)]
    for v, p in zip(vehicles, ppm or []):
        v["cfo_ppm"] = p
    doc = {"run": {"duration_ms": duration_ms, "seed": seed, **(run or {})}, "channel": channel, "vehicles": vehicles}
    return load(doc)


@pytest.fixture(scope="module")
def frames():
    """Two real sidelink subframes (n_ssf 0) on subchannel 0, MCS 16 (16QAM), different payloads and SCIs."""
    tx = SidelinkTransmitter(NUMEROLOGY_20MHZ, PAPER_POOL)
    a = make_transmission(PAPER_POOL, PAYLOAD_A, 0, mcs=16, priority=1, pscch_cyclic_shift=0)
    b = make_transmission(PAPER_POOL, PAYLOAD_B, 0, mcs=16, priority=5, pscch_cyclic_shift=6)
    return {"a": (tx.transmit([a], 0), a.transport_block), "b": (tx.transmit([b], 0), b.transport_block)}


@pytest.fixture(scope="module")
def receiver():
    return SidelinkReceiver(NUMEROLOGY_20MHZ, PAPER_POOL)


def decoded_blocks(receiver, samples):
    return [d.transport_block for d in receiver.receive(samples, 0).decoded if d.transport_block is not None]


def has_block(blocks, tb):
    return any(np.array_equal(b, tb) for b in blocks)


def power_dbm(x):
    return 10 * math.log10(float(np.mean(np.abs(x.astype(np.complex128)) ** 2)))


# ---------------------------------------------------------------------------------------------------
# Core
# ---------------------------------------------------------------------------------------------------


def test_position_at_is_constant_velocity():
    s = load({"vehicles": [{"id": 1, "velocity_mps": [30.0, -2.0, 0.0]}, {"id": 2, "position_m": [10.0, 0.0, 1.5]}]})
    np.testing.assert_allclose(position_at(s.vehicles[0], 1500), [45.0, -3.0, 1.5])
    np.testing.assert_allclose(positions_at(s.vehicles, 0), [[0, 0, 1.5], [10, 0, 1.5]])


def test_link_at_50_m_decodes_exactly_at_the_link_budget_power(frames, receiver):
    s = scenario([0, 50], shadowing=False)
    core = EmulatorCore(s)
    x, tb = frames["a"]
    out = core.step(0, {1: (x, 23.0), 2: (None, 23.0)}, positions_at(s.vehicles, 0))
    rx = out[2]
    assert not rx.idle and not rx.half_duplex and rx.heard == (1,)
    # kTB + NF over the 30.72 MHz sample rate: -173.98 dBm/Hz + 74.87 dB + 9 dB.
    assert rx.noise_power_dbm == pytest.approx(-173.98 + 10 * math.log10(FS) + 9.0, abs=0.01)
    assert has_block(decoded_blocks(receiver, rx.samples), tb)
    expected_dbm = 23.0 - get_path_loss_model("tr36885_highway").loss_db(50.0, FC)
    noise_mw = 10 ** (rx.noise_power_dbm / 10)
    signal_mw = np.mean(np.abs(rx.samples[:ACTIVE].astype(np.complex128)) ** 2) - noise_mw
    assert 10 * math.log10(signal_mw) == pytest.approx(expected_dbm, abs=0.1)
    # The guard symbol carries no signal: there the samples are the noise floor alone (2,000 samples: +-0.3 dB).
    assert power_dbm(rx.samples[ACTIVE + 100:]) == pytest.approx(rx.noise_power_dbm, abs=0.3)


def test_half_duplex_and_idle(frames):
    s = scenario([0, 50, 80])
    core = EmulatorCore(s)
    pos = positions_at(s.vehicles, 0)
    out = core.step(0, {1: (frames["a"][0], 23.0)}, pos)
    assert out[1].half_duplex and out[1].samples is None and not out[1].idle
    assert out[2].samples is not None and out[3].samples is not None
    out = core.step(1, {1: (None, 23.0), 2: (None, 23.0)}, pos)
    for node in (1, 2, 3):
        r = out[node]
        assert r.idle and not r.half_duplex and r.samples is None
        assert r.noise_power_dbm == pytest.approx(core.noise_power_dbm)


def test_a_link_far_below_the_noise_floor_is_skipped_and_answered_idle(frames):
    # 20 km: WINNER B1 gives ~192 dB, so -169 dBm against a -90 dBm floor.
    s = scenario([0, 50, 20_000])
    out = EmulatorCore(s).step(0, {1: (frames["a"][0], 23.0)}, positions_at(s.vehicles, 0))
    assert out[2].heard == (1,)
    assert out[3].idle and out[3].samples is None and out[3].heard == ()


def test_equal_power_collision_decodes_neither(frames, receiver):
    s = scenario([0, 100, 50], shadowing=False)
    out = EmulatorCore(s).step(0, {1: (frames["a"][0], 23.0), 2: (frames["b"][0], 23.0)}, positions_at(s.vehicles, 0))
    assert out[3].heard == (1, 2)
    # Same distance, same power: SINR = 0 dB. MCS 16 on 24 PRB carries 7224 bits in 2592 REs, 2.8 bits per
    # RE, far above the 1 bit/RE that log2(1 + SINR) allows at 0 dB were the interference Gaussian.
    blocks = decoded_blocks(receiver, out[3].samples)
    assert not has_block(blocks, frames["a"][1]) and not has_block(blocks, frames["b"][1])


def test_near_transmitter_is_captured_over_a_far_one(frames, receiver):
    s = scenario([20, 500, 0], shadowing=False)
    model = get_path_loss_model("tr36885_highway")
    sinr_db = model.loss_db(500.0, FC) - model.loss_db(20.0, FC)
    assert sinr_db > 40  # the far one is an interferer 40+ dB down
    out = EmulatorCore(s).step(0, {1: (frames["a"][0], 23.0), 2: (frames["b"][0], 23.0)}, positions_at(s.vehicles, 0))
    blocks = decoded_blocks(receiver, out[3].samples)
    assert has_block(blocks, frames["a"][1]) and not has_block(blocks, frames["b"][1])


def test_cfo_and_300_m_propagation_delay_still_decode(frames, receiver):
    s = scenario([0, 300], ppm=[0.2, 0.0], path_loss="free_space", shadowing=False)
    x, tb = frames["a"]
    core = EmulatorCore(s)
    pos = positions_at(s.vehicles, 0)
    for k in range(2):  # the second subframe runs on from the first (CFO phase, delay line)
        out = core.step(k, {1: (x, 23.0)}, pos)
        assert has_block(decoded_blocks(receiver, out[2].samples), tb)


def test_propagation_delay_is_distance_over_c(frames):
    d_m = 3000.0
    s = scenario([0, d_m], path_loss="free_space", shadowing=False, cfo=False)
    x = frames["a"][0]
    y = EmulatorCore(s).step(0, {1: (x, 23.0)}, positions_at(s.vehicles, 0))[2].samples
    corr = np.fft.ifft(np.fft.fft(y) * np.conj(np.fft.fft(x)))
    assert int(np.argmax(np.abs(corr))) == round(d_m / SPEED_OF_LIGHT_MPS * FS)  # 307.4 samples


def test_same_seed_same_samples_bit_for_bit(frames):
    def run(seed):
        s = scenario([0, 40, 90, 150], seed=seed, fading="eva", ppm=[0.1, -0.1, 0.05, 0.0])
        core = EmulatorCore(s)
        vel = np.array([[30.0, 0, 0], [25.0, 0, 0], [30.0, 0, 0], [20.0, 0, 0]])
        outs = []
        for k in range(3):
            tx = {1: (frames["a"][0], 23.0)} if k != 1 else {1: (frames["a"][0], 23.0), 2: (frames["b"][0], 20.0)}
            pos = positions_at(s.vehicles, 0) + vel * k * 1e-3
            outs.append(core.step(k, tx, pos, vel))
        return outs

    a, b, c = run(7), run(7), run(8)
    for ka, kb, kc in zip(a, b, c):
        for node in ka:
            if ka[node].samples is None:
                assert kb[node].samples is None
                continue
            assert np.array_equal(ka[node].samples, kb[node].samples)
            assert not np.array_equal(ka[node].samples, kc[node].samples)


def test_receptions_stream_the_same_answers_as_step(frames):
    # What the process sends as each receiver is ready is what step returns, bit for bit: transmitters
    # (half duplex) first, then the receivers in scenario order.
    s = scenario([0, 40, 90, 150], fading="eva", ppm=[0.1, -0.1, 0.05, 0.0])
    a, b = EmulatorCore(s), EmulatorCore(s)
    pos = positions_at(s.vehicles, 0)
    for k in range(3):
        tx = {2: (frames["a"][0], 23.0)}
        whole = a.step(k, tx, pos)
        streamed = list(b.receptions(k, tx, pos))
        assert [node for node, _ in streamed] == [2, 1, 3, 4]
        assert streamed[0][1].half_duplex and b.last_active_links == a.last_active_links == 3
        for node, r in streamed[1:]:
            assert np.array_equal(r.samples, whole[node].samples) and r.heard == whole[node].heard == (2,)


def test_flat_rayleigh_links_are_independent_with_unit_mean_power(frames):
    # 24 receivers on a circle of 100 m around the transmitter: equal path loss, independent fading.
    n = 24
    angles = 2 * np.pi * np.arange(n) / n
    vehicles = [{"id": 1, "position_m": [0.0, 0.0, 1.5]}] + [
        {"id": i + 2, "position_m": [100 * math.cos(a), 100 * math.sin(a), 1.5]} for i, a in enumerate(angles)
    ]
    s = load({"run": {"seed": 3}, "channel": {"fading": "rayleigh", "shadowing": False, "propagation_delay": False},
              "vehicles": vehicles})
    out = EmulatorCore(s).step(0, {1: (frames["a"][0], 23.0)}, positions_at(s.vehicles, 0))
    expected_mw = 10 ** ((23.0 - get_path_loss_model("tr36885_highway").loss_db(100.0, FC)) / 10)
    noise_mw = 10 ** (out[2].noise_power_dbm / 10)
    gains = np.array([(np.mean(np.abs(out[i + 2].samples[:ACTIVE]) ** 2) - noise_mw) / expected_mw for i in range(n)])
    # |h|^2 ~ Exp(1): the mean of 24 has std 0.2; 4 sigma either side. Independent links spread out.
    assert 0.2 < gains.mean() < 1.8
    assert gains.std() > 0.3


def test_bad_inputs_are_value_errors(frames):
    s = scenario([0, 50])
    core = EmulatorCore(s)
    pos = positions_at(s.vehicles, 0)
    with pytest.raises(ValueError, match="node 9"):
        core.step(0, {9: (frames["a"][0], 23.0)}, pos)
    with pytest.raises(ValueError, match="positions"):
        core.step(0, {}, pos[:1])
    with pytest.raises(ValueError, match="30720 samples"):
        core.step(0, {1: (frames["a"][0][:100], 23.0)}, pos)


# ---------------------------------------------------------------------------------------------------
# Process
# ---------------------------------------------------------------------------------------------------

# Generous: the first subframe may compile numba kernels (cold cache, as in CI) on a loaded machine.
RX_TIMEOUT_S = 60.0


def free_address() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


class Emulator:
    """run_emulator in a thread; always stopped and joined on exit."""

    def __init__(self, s, out_dir):
        self.address = free_address()
        self.stop = threading.Event()
        self.code = None
        self.out_dir = out_dir
        self.thread = threading.Thread(target=self._run, args=(s,), daemon=True)

    def _run(self, s):
        self.code = run_emulator(s, self.address, self.out_dir, self.stop)

    def __enter__(self):
        self.thread.start()
        return self

    def join(self, timeout=20.0):
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the emulator did not finish"
        return self.code

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(20.0)

    def results(self):
        return json.loads((self.out_dir / "emulator.json").read_text())


def noise_like(seed):
    return np.random.default_rng(seed).standard_normal(2 * N, dtype=np.float32).view(np.complex64)


def test_process_lockstep_exchange(tmp_path, capsys):
    s = scenario([0, 50], duration_ms=4, shadowing=False, run={"progress_every_ms": 2})
    x = noise_like(1)
    with Emulator(s, tmp_path) as emu, EmulatorFrontEnd(1, emu.address) as n1, EmulatorFrontEnd(2, emu.address) as n2:
        for k in range(4):
            on_air = k % 2 == 1
            n1.transmit(k, x if on_air else None, 23.0)
            n2.transmit(k, None, 23.0)
            r1, r2 = n1.receive(k, RX_TIMEOUT_S), n2.receive(k, RX_TIMEOUT_S)
            assert r1.idle and r1.samples is None  # idle, or half duplex while it transmits
            assert r1.noise_power_dbm == pytest.approx(-90.10, abs=0.01)
            if on_air:
                assert not r2.idle and r2.samples.shape == (N,)
                expected = 23.0 - get_path_loss_model("tr36885_highway").loss_db(50.0, FC)
                signal_mw = np.mean(np.abs(r2.samples[:ACTIVE]) ** 2) - 10 ** (r2.noise_power_dbm / 10)
                assert 10 * math.log10(signal_mw) == pytest.approx(expected, abs=0.2)
            else:
                assert r2.idle and r2.samples is None
        assert emu.join() == EXIT_OK
    res = emu.results()
    assert res["status"] == "completed" and res["subframes_completed"] == 4 and res["rejected_total"] == 0
    assert res["cost"]["active_links"] == 2
    rows = (tmp_path / "occupancy.csv").read_text().splitlines()
    assert rows == ["subframe,transmitters,n_on_air", "1,1,1", "3,1,1"]
    out = capsys.readouterr().out.split("\n")
    assert "progress 2" in out and "progress 4" in out and "done 4" in out


def test_process_takes_a_vehicle_one_subframe_ahead(tmp_path):
    """Vehicle 1 sends TX_0 and TX_1 before it reads RX_0 (as vehicles do: TX_{k+1} never depends on
    RX_k); the emulator keeps TX_1 for subframe 1 and what everyone receives is unchanged."""
    s = scenario([0, 50], duration_ms=3, shadowing=False)
    x = noise_like(1)
    with Emulator(s, tmp_path) as emu, EmulatorFrontEnd(1, emu.address) as n1, EmulatorFrontEnd(2, emu.address) as n2:
        n1.transmit(0, None, 23.0)
        n1.transmit(1, x, 23.0)
        n2.transmit(0, None, 23.0)
        assert n1.receive(0, RX_TIMEOUT_S).idle and n2.receive(0, RX_TIMEOUT_S).idle
        n2.transmit(1, None, 23.0)
        assert n1.receive(1, RX_TIMEOUT_S).idle  # half duplex: it was on air
        assert n2.receive(1, RX_TIMEOUT_S).samples.shape == (N,)  # it hears vehicle 1's TX_1
        n1.transmit(2, None, 23.0)
        n2.transmit(2, None, 23.0)
        assert n1.receive(2, RX_TIMEOUT_S).idle and n2.receive(2, RX_TIMEOUT_S).idle
        assert emu.join() == EXIT_OK
    res = emu.results()
    assert res["status"] == "completed" and res["rejected_total"] == 0 and res["cost"]["active_links"] == 1


def test_process_node_that_stops_ends_the_run_naming_it(tmp_path, capsys):
    s = scenario([0, 50], duration_ms=100, run={"peer_timeout_s": 1.0})
    with Emulator(s, tmp_path) as emu, EmulatorFrontEnd(1, emu.address) as n1, EmulatorFrontEnd(2, emu.address) as n2:
        for k in range(3):
            for node in (n1, n2):
                node.transmit(k, None, 23.0)
            for node in (n1, n2):
                node.receive(k, RX_TIMEOUT_S)
        n1.transmit(3, None, 23.0)  # vehicle 2 goes quiet
        assert emu.join() == EXIT_PEER_TIMEOUT
    res = emu.results()
    assert res["status"] == "peer_timeout" and res["missing_nodes"] == [2] and res["subframes_completed"] == 3
    assert "vehicle(s) 2" in capsys.readouterr().err


def raw_tx(node, k, samples=None, header_node=None):
    header = IqHeader(node=node if header_node is None else header_node, subframe=k, flags=SILENT if samples is None else 0,
                      sample_rate_hz=FS, center_frequency_hz=FC, tx_power_dbm=23.0)
    return encode(header, samples)


def test_process_rejects_malformed_messages_and_goes_on(tmp_path, capsys):
    s = scenario([0, 50], duration_ms=4, shadowing=False)
    x = noise_like(2)
    ctx = zmq.Context()
    raw = ctx.socket(zmq.DEALER)  # plays vehicle 2 by hand
    raw.setsockopt(zmq.LINGER, 0)
    raw.setsockopt(zmq.ROUTING_ID, routing_id(2))
    stranger = ctx.socket(zmq.DEALER)
    stranger.setsockopt(zmq.LINGER, 0)
    stranger.setsockopt(zmq.ROUTING_ID, b"node-99")

    def raw_rx(k):
        assert raw.poll(int(RX_TIMEOUT_S * 1000))
        header, samples = decode(raw.recv_multipart(), None)
        assert header.node == 2 and header.subframe == k
        return header, samples

    try:
        with Emulator(s, tmp_path) as emu, EmulatorFrontEnd(1, emu.address) as n1:
            raw.connect(emu.address)
            stranger.connect(emu.address)
            stranger.send_multipart(raw_tx(99, 0))  # not a scenario vehicle
            # k = 0: garbage from vehicle 2; it is silent this subframe and still hears vehicle 1.
            raw.send_multipart([b"\xc1 not msgpack", b"xx"])
            n1.transmit(0, None, 23.0)
            assert n1.receive(0, RX_TIMEOUT_S).idle
            header, _ = raw_rx(0)
            assert header.flags & IDLE
            # The stranger's connection may come up late: wait (the emulator is waiting for TX_1) until
            # its rejection has been logged, so the counts below do not race the end of the run.
            err = ""
            for _ in range(200):
                err += capsys.readouterr().err
                if "b'node-99'" in err:
                    break
                time.sleep(0.05)
            # k = 1: a header whose node field disagrees with the routing id; vehicle 1 on air is not
            # half duplex with the rejected vehicle 2, which receives it.
            raw.send_multipart(raw_tx(2, 1, x, header_node=1))
            n1.transmit(1, x, 23.0)
            assert n1.receive(1, RX_TIMEOUT_S).idle
            header, samples = raw_rx(1)
            assert not header.flags & IDLE and samples.shape == (N,)
            # k = 2: a stale TX for subframe 1 is dropped, then the real one counts.
            raw.send_multipart(raw_tx(2, 1))
            raw.send_multipart(raw_tx(2, 2, x))
            n1.transmit(2, None, 23.0)
            assert not n1.receive(2, RX_TIMEOUT_S).idle  # it hears vehicle 2
            raw_rx(2)
            # k = 3: a future subframe: vehicle 2 lost lockstep, the run ends.
            raw.send_multipart(raw_tx(2, 5))
            n1.transmit(3, None, 23.0)
            assert emu.join() == EXIT_LOCKSTEP_LOST
    finally:
        raw.close(0)
        stranger.close(0)
        ctx.term()
    res = emu.results()
    assert res["subframes_completed"] == 3 and res["status"] == "lockstep_lost"
    assert res["rejected"] == {"format:header": 1, "node_mismatch": 1, "stale_subframe": 1, "unknown_node": 1}
    err += capsys.readouterr().err
    assert "node 2" in err and "'header'" in err and "'node'" in err and "b'node-99'" in err


def test_process_stop_event_and_paced_mode(tmp_path):
    s = scenario([0, 50], duration_ms=1_000_000, run={"mode": "paced"})
    with Emulator(s, tmp_path) as emu, EmulatorFrontEnd(1, emu.address) as n1, EmulatorFrontEnd(2, emu.address) as n2:
        for k in range(20):
            if k == 10:
                time.sleep(0.03)  # the vehicles stall: RX_10 is ready >= 29 ms after its deadline t0 + 11 ms
            n1.transmit(k, None, 23.0)
            n2.transmit(k, None, 23.0)
            n1.receive(k, RX_TIMEOUT_S)
            n2.receive(k, RX_TIMEOUT_S)
        emu.stop.set()
        assert emu.join() == EXIT_OK
    res = emu.results()
    assert res["status"] == "stopped" and res["mode"] == "paced" and res["subframes_completed"] == 20
    # Deadlines do not move after a stall (lateness is never absorbed), so subframes 10-19 are all late,
    # whatever the load (a loaded machine can only make more of them late, never fewer).
    assert res["late_subframes"] >= 10 and res["worst_lateness_ms"] >= 29.0


def test_emulator_main_bad_scenario_names_the_key(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text("[run]\nduraton_ms = 3\n[[vehicles]]\nid = 1\n[[vehicles]]\nid = 2\n")
    assert emulator_main([str(path), "--out", str(tmp_path)]) == EXIT_BAD_SCENARIO
    assert "run.duraton_ms" in capsys.readouterr().err
    path.write_text("[[vehicles]]\nid = 1\n[[vehicles]]\nid = 2\n")
    assert emulator_main([str(path), "--set", "radio.tx_power_dbm=99", "--out", str(tmp_path)]) == EXIT_BAD_SCENARIO
    assert "radio.tx_power_dbm" in capsys.readouterr().err


@pytest.mark.processes
def test_sigint_stops_the_process_with_130_and_writes_results(tmp_path):
    import signal
    import subprocess
    import sys

    path = tmp_path / "s.toml"
    path.write_text("[run]\nduration_ms = 1000\n[[vehicles]]\nid = 1\n[[vehicles]]\nid = 2\n")
    address = free_address()
    code = "import sys; from hil.emulator import emulator_main; sys.exit(emulator_main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, str(path), "--address", address, "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == f"listening {address}"
        with EmulatorFrontEnd(1, address) as n1, EmulatorFrontEnd(2, address) as n2:
            for k in range(3):
                n1.transmit(k, None, 23.0)
                n2.transmit(k, None, 23.0)
                n1.receive(k, RX_TIMEOUT_S)
                n2.receive(k, RX_TIMEOUT_S)
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    res = json.loads((tmp_path / "emulator.json").read_text())
    assert res["status"] == "interrupted" and res["subframes_completed"] == 3
    assert "done 3" in out.split("\n") and "SIGINT" in err


def test_process_mutes_an_overflowing_transmitter_and_bounds_what_it_takes(tmp_path, capsys):
    """Issue 10, part 3: vehicle 1 puts a finite but overflowing subframe on air (quiet before the
    guard symbol, 1e30 in it): vehicle 2 still gets finite samples or IDLE and the run goes on, the
    mute counted as 'on_air:peak'. A stranger's 3,000 bad messages are all counted but logged a
    bounded number of times, and a 40 MB frame (more than any subframe) is dropped by zmq before the
    emulator buffers it, so it is never even counted."""
    s = scenario([0, 50], duration_ms=3, shadowing=False)
    quiet = np.full(N, 1e-20, np.complex64)
    quiet[ACTIVE:] = 1e30
    ctx = zmq.Context()
    strangers = []
    for rid in (b"node-99", b"node-98"):
        sock = ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.ROUTING_ID, rid)
        strangers.append(sock)
    try:
        with Emulator(s, tmp_path) as emu, EmulatorFrontEnd(1, emu.address) as n1, EmulatorFrontEnd(2, emu.address) as n2:
            small, big = strangers
            big.connect(emu.address)
            big.send_multipart([raw_tx(98, 0)[0], bytes(40 << 20)])
            small.connect(emu.address)
            for _ in range(3000):
                small.send_multipart(raw_tx(99, 0))
            err = ""
            for _ in range(1200):  # until the emulator has read them all (it waits for TX_0 meanwhile)
                err += capsys.readouterr().err
                if "3000 'unknown_node'" in err or err.count("node-99") >= 3000:
                    break
                time.sleep(0.05)
            n1.transmit(0, quiet, 23.0)
            n2.transmit(0, None, 23.0)
            assert n1.receive(0, RX_TIMEOUT_S).idle
            r2 = n2.receive(0, RX_TIMEOUT_S)
            assert r2.samples is None or np.isfinite(r2.samples.view(np.float32)).all()
            for k in (1, 2):
                n1.transmit(k, noise_like(k), 23.0)
                n2.transmit(k, None, 23.0)
                n1.receive(k, RX_TIMEOUT_S)
                assert np.isfinite(n2.receive(k, RX_TIMEOUT_S).samples.view(np.float32)).all()
            assert emu.join() == EXIT_OK
    finally:
        for sock in strangers:
            sock.close(0)
        ctx.term()
    res = emu.results()
    assert res["status"] == "completed" and res["subframes_completed"] == 3
    assert res["rejected"] == {"on_air:peak": 1, "unknown_node": 3000}
    err += capsys.readouterr().err
    assert err.count("node-99") == 13  # 10 in full, then every 1000th
    assert "muted TX from node 1 at subframe 0: field 'samples'" in err


def test_process_makes_a_second_claim_of_a_routing_id_visible(tmp_path):
    """A peer that connects as node-1 while vehicle 1 is connected: zmq keeps the first and drops the
    second's messages without a word; emulator.json counts its connection (extra_connections)."""
    s = scenario([0, 50], duration_ms=3, shadowing=False)
    ctx = zmq.Context()
    impostor = ctx.socket(zmq.DEALER)
    impostor.setsockopt(zmq.LINGER, 0)
    impostor.setsockopt(zmq.ROUTING_ID, routing_id(1))
    try:
        with Emulator(s, tmp_path) as emu, EmulatorFrontEnd(1, emu.address) as n1, EmulatorFrontEnd(2, emu.address) as n2:
            for k in range(3):
                for node in (n1, n2):
                    node.transmit(k, None, 23.0)
                if k == 0:
                    n1.receive(0, RX_TIMEOUT_S)  # vehicle 1's connection is up and owns node-1
                    watch = impostor.get_monitor_socket(zmq.EVENT_HANDSHAKE_SUCCEEDED)
                    impostor.connect(emu.address)
                    assert watch.poll(int(RX_TIMEOUT_S * 1000))  # its handshake is done: the emulator counted it
                    impostor.disable_monitor()
                    watch.close(0)
                    impostor.send_multipart(raw_tx(1, 1, noise_like(3)))  # dropped by zmq
                    n2.receive(0, RX_TIMEOUT_S)
                    continue
                n1.receive(k, RX_TIMEOUT_S)
                assert n2.receive(k, RX_TIMEOUT_S).idle  # the impostor's TX never went on air
            assert emu.join() == EXIT_OK
    finally:
        impostor.close(0)
        ctx.term()
    res = emu.results()
    assert res["connections"] == 3 and res["extra_connections"] == 1 and res["rejected_total"] == 0
