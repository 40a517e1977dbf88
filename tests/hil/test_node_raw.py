"""`hil node --frontend raw`: a vehicle process serving raw IQ, as a GNU Radio REQ Source / USRP would
pull it, decoded by an independent receiver."""
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest

from node.traffic import parse_payload
from radio.iq import RawReqClient
from radio.sidelink.pool import PAPER_POOL
from radio.sidelink.receiver import SidelinkReceiver

pytestmark = pytest.mark.processes


def test_vehicle_process_over_raw_zmq(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[run]\nduration_ms = 100000\n[traffic]\nperiod_ms = 5\noffset_ms = 0\n"
                    "[[vehicles]]\nid = 7\n[[vehicles]]\nid = 8\n")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    node = subprocess.Popen([sys.executable, "-m", "hil.cli", "node", str(path), "--id", "7", "--frontend", "raw",
                             "--raw-tx", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path)],
                            stderr=subprocess.PIPE, text=True)
    try:
        receiver = SidelinkReceiver(pool=PAPER_POOL)
        got = []
        with RawReqClient(f"tcp://127.0.0.1:{port}", samples_per_subframe=30720) as client:
            for k in range(40):
                samples = client.receive_subframe(timeout_s=120.0)  # a cold numba cache compiles first
                for d in receiver.receive(samples, k % 10).decoded:
                    got.append((k, parse_payload(np.packbits(d.transport_block).tobytes())))
        assert [k for k, _ in got] == [0, 5, 10, 15, 20, 25, 30, 35]
        assert [origin[:2] for _, origin in got] == [(7, seq) for seq in range(8)]
    finally:
        node.send_signal(signal.SIGTERM)
        _, err = node.communicate(timeout=30)
    assert node.returncode == 130, err
    assert (tmp_path / "vehicle-7.csv").read_text().count(",tx,") >= 8
