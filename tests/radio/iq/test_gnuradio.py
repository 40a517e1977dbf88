"""Interoperability with real GNU Radio: vehicle A -> GNU Radio flowgraph -> vehicle B, over the raw format.

The flowgraph (gnuradio_relay.py, run by the system Python as its own process) is
ZMQ REQ Source (pulls from A's RawZmqFrontEnd) -> Multiply Const 0.5 -> ZMQ REP Sink (B pulls from it).
GNU Radio cuts the stream wherever its buffers happen to end; B must still get whole 30,720-sample
subframes in order, each exactly 0.5 times what A sent, and decode A's packets.

Skipped, saying why, when /usr/bin/python3 cannot import GNU Radio (CI installs the Debian package).
"""
import os
import selectors
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from radio.iq.frontend import RawZmqFrontEnd
from radio.sidelink.pool import PAPER_POOL
from radio.sidelink.receiver import SidelinkReceiver
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission

SYSTEM_PYTHON = "/usr/bin/python3"
RELAY = Path(__file__).with_name("gnuradio_relay.py")
GAIN = 0.5  # exact in float32: the relayed samples must be exactly half
START_TIMEOUT_S = 30.0
TEST_TIMEOUT_S = 60.0
N = 30720
_SYSTEM_ENV = {**os.environ, "PYTHONPATH": ""}  # the system Python must not see the venv's packages


def _gnuradio_missing() -> str | None:
    if not os.access(SYSTEM_PYTHON, os.X_OK):
        return f"{SYSTEM_PYTHON} not found"
    try:
        probe = subprocess.run(
            [SYSTEM_PYTHON, "-c", "from gnuradio import gr, blocks, zeromq"],
            capture_output=True,
            text=True,
            timeout=60,
            env=_SYSTEM_ENV,
        )
    except subprocess.TimeoutExpired:
        return f"{SYSTEM_PYTHON} took over 60 s to import gnuradio"
    if probe.returncode:
        last = (probe.stderr.strip().splitlines() or ["?"])[-1]
        return f"{SYSTEM_PYTHON} cannot import gnuradio ({last}); install it with: apt-get install -y gnuradio"
    return None


_MISSING = _gnuradio_missing()
pytestmark = [pytest.mark.processes, pytest.mark.skipif(_MISSING is not None, reason=str(_MISSING))]

# Vehicle A's subframes: packets with distinct payloads on both subchannels, silent subframes between.
PLAN = [
    (b"leader status k=0", 0, 5),
    None,
    (b"calibration #1", 1, 8),
    (bytes(range(60)), 0, 12),
    None,
    None,
    (b"correction after the turn", 1, 5),
    (b"confirmation 0xBEEF", 0, 10),
]
FIRST = 1000  # subframe index of PLAN[0]


def _read_ready_line(proc: subprocess.Popen, timeout_s: float, log: Path) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    line = b""
    try:
        while not line.endswith(b"\n"):
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(left):
                raise TimeoutError(f"GNU Radio relay printed no READY line within {timeout_s} s")
            chunk = os.read(proc.stdout.fileno(), 1)
            if not chunk:
                raise RuntimeError(f"GNU Radio relay exited with {proc.wait(5)} before READY: {log.read_text()[-2000:]}")
            line += chunk
    finally:
        sel.close()
    text = line.decode().strip()
    assert text.startswith("READY tcp://"), text
    return text.split()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    for pipe in (proc.stdin, proc.stdout):
        if pipe:
            pipe.close()


def test_packets_cross_a_gnuradio_flowgraph_sample_exactly(tmp_path):
    started = time.monotonic()
    tx_chain, rx_chain = SidelinkTransmitter(), SidelinkReceiver()
    sent = []
    for i, entry in enumerate(PLAN):
        k = FIRST + i
        if entry is None:
            sent.append(None)
        else:
            payload, subchannel, mcs = entry
            sent.append(tx_chain.transmit([make_transmission(PAPER_POOL, payload, subchannel, mcs=mcs)], k % 10))

    a = RawZmqFrontEnd("tcp://127.0.0.1:*", None)  # vehicle A: served stream, wildcard port
    source_endpoint = a.tx_endpoint
    log = tmp_path / "relay.log"
    with log.open("wb") as stderr:  # a file, not a pipe: GNU Radio's logging can never block the relay
        proc = subprocess.Popen(
            [SYSTEM_PYTHON, str(RELAY), source_endpoint, "tcp://127.0.0.1:*", str(GAIN)],
            stdin=subprocess.PIPE,  # the relay exits when this closes, so it cannot outlive the test
            stdout=subprocess.PIPE,
            stderr=stderr,
            env=_SYSTEM_ENV,
        )
    b = None
    try:
        sink_endpoint = _read_ready_line(proc, START_TIMEOUT_S, log)
        b = RawZmqFrontEnd(None, sink_endpoint)  # vehicle B
        for i, samples in enumerate(sent):
            a.transmit(FIRST + i, samples, 23.0)  # None: silent, zeros on the stream
        received, decoded = [], []
        for i in range(len(PLAN)):
            left = TEST_TIMEOUT_S - (time.monotonic() - started)
            r = b.receive(FIRST + i, timeout_s=max(1.0, left))
            assert r.samples.shape == (N,) and r.samples.dtype == np.complex64
            received.append(r.samples)
            for d in rx_chain.receive(r.samples, (FIRST + i) % 10).decoded:
                decoded.append((i, d.subchannel, d.transport_block))
        assert proc.poll() is None, f"the relay died mid-stream: {log.read_text()[-2000:]}"
    finally:
        if b is not None:
            b.close()
        a.close()
        _stop(proc)

    # The relay is sample-exact: every subframe boundary in place, every sample exactly GAIN times A's.
    for i, samples in enumerate(sent):
        expected = np.zeros(N, np.complex64) if samples is None else samples * np.float32(GAIN)
        np.testing.assert_array_equal(received[i], expected)
    # B decodes exactly A's packets, in order, on their subchannels, and nothing in silent subframes.
    want = [(i, subchannel, payload) for i, (payload, subchannel, _) in ((i, e) for i, e in enumerate(PLAN) if e)]
    got = [(i, m, None if tb is None else bytes(np.packbits(tb))) for i, m, tb in decoded]
    assert [(i, m) for i, m, _ in got] == [(i, m) for i, m, _ in want]
    for (i, _, block), (_, _, payload) in zip(got, want):
        assert block is not None, f"subframe {FIRST + i}: PSSCH failed its CRC"
        assert block[: len(payload)] == payload and not any(block[len(payload) :])  # zero padding to the TBS

    # Nothing left behind: the relay is gone and A's port can be bound again.
    assert proc.returncode is not None
    ctx = zmq.Context()
    try:
        s = ctx.socket(zmq.REP)
        s.bind(source_endpoint)
        s.close(0)
    finally:
        ctx.term()
