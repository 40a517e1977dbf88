"""Front ends over real loopback sockets: the emulator front end against a fake emulator (a ROUTER
written here), the raw front end against itself, and one baseband loop that runs unchanged on both."""
import threading

import msgpack
import numpy as np
import pytest
import zmq

from radio.iq.frontend import EmulatorFrontEnd, FrontEnd, RawZmqFrontEnd, Received, routing_id, spin_until_readable
from radio.iq.native import IDLE, SILENT, FrontEndTimeout, IqFormatError, IqHeader, decode, encode
from radio.sidelink.pool import PAPER_POOL
from radio.sidelink.receiver import SidelinkReceiver
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission

N = 30720
NOISE_DBM = -95.0
RNG = np.random.default_rng(5)


class FakeEmulator:
    """A ROUTER that answers each TX_k with RX_k: IDLE for SILENT, else the samples times `gain`.

    `script(header)` may return a list of replies (header, samples) to send instead, for bad peers.
    """

    def __init__(self, gain=0.25, script=None, reply=True):
        self.context = zmq.Context()
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        port = self.socket.bind_to_random_port("tcp://127.0.0.1")
        self.address = f"tcp://127.0.0.1:{port}"
        self.gain, self.script, self.reply = gain, script, reply
        self.seen = []  # (routing id, header)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            if not self.socket.poll(20):
                continue
            identity, *frames = self.socket.recv_multipart()
            header, samples = decode(frames)
            self.seen.append((identity, header))
            if not self.reply:
                continue
            if self.script is not None:
                replies = self.script(header, samples)
            elif header.silent:
                replies = [(IqHeader(node=header.node, subframe=header.subframe, flags=IDLE, noise_power_dbm=NOISE_DBM), None)]
            else:
                replies = [(IqHeader(node=header.node, subframe=header.subframe), samples * self.gain)]
            for h, x in replies:
                frames = h if isinstance(h, list) else encode(h, x)
                self.socket.send_multipart([identity, *frames])

    def close(self):
        self.stop.set()
        self.thread.join(5)
        self.socket.close(0)
        self.context.term()


@pytest.fixture
def emulator():
    fake = FakeEmulator()
    yield fake
    fake.close()


def _subframe():
    return (RNG.standard_normal(N) + 1j * RNG.standard_normal(N)).astype(np.complex64)


def test_tx_then_rx_for_the_same_subframe(emulator):
    x = _subframe()
    with EmulatorFrontEnd(3, emulator.address, center_frequency_hz=5.92e9) as fe:
        fe.transmit(40, x, tx_power_dbm=23.0)
        got = fe.receive(40, timeout_s=5.0)
        fe.transmit(41, None, tx_power_dbm=23.0)
        idle = fe.receive(41, timeout_s=5.0)
    np.testing.assert_array_equal(got.samples, x * np.float32(0.25))
    assert not got.idle
    assert idle == Received(None, True, NOISE_DBM)
    (id0, h0), (id1, h1) = emulator.seen
    assert id0 == id1 == routing_id(3) == b"node-3"
    assert (h0.node, h0.subframe, h0.flags, h0.tx_power_dbm, h0.n_samples) == (3, 40, 0, 23.0, N)
    assert (h0.sample_rate_hz, h0.center_frequency_hz) == (30.72e6, 5.92e9)
    assert (h1.subframe, h1.flags, h1.n_samples) == (41, SILENT, 0)


def test_receive_times_out_naming_the_emulator():
    fake = FakeEmulator(reply=False)
    try:
        with EmulatorFrontEnd(1, fake.address) as fe:
            fe.transmit(0, None, 0.0)
            with pytest.raises(FrontEndTimeout, match=f"node 1: no RX for subframe 0 from the emulator at {fake.address}") as err:
                fe.receive(0, timeout_s=0.1)
            assert fake.address in err.value.peer
    finally:
        fake.close()


def test_transmit_times_out_when_the_emulator_is_gone():
    with zmq.Context() as ctx, ctx.socket(zmq.ROUTER) as probe:
        port = probe.bind_to_random_port("tcp://127.0.0.1")
    address = f"tcp://127.0.0.1:{port}"  # nobody listens here any more
    with EmulatorFrontEnd(6, address, send_timeout_s=0.05) as fe:
        with pytest.raises(FrontEndTimeout, match=f"node 6: the emulator at {address} does not take TX"):
            for k in range(100):  # a few fit the small send queue, then it must say so
                fe.transmit(k, _subframe(), 0.0)
        assert k < 20


def test_a_late_reply_to_an_earlier_subframe_is_dropped():
    def late_then_current(header, samples):
        stale = IqHeader(node=header.node, subframe=header.subframe - 1, flags=IDLE, noise_power_dbm=-90.0)
        return [(stale, None), (IqHeader(node=header.node, subframe=header.subframe), samples)]

    fake = FakeEmulator(script=late_then_current)
    try:
        with EmulatorFrontEnd(2, fake.address) as fe:
            x = _subframe()
            fe.transmit(7, x, 10.0)
            np.testing.assert_array_equal(fe.receive(7, 5.0).samples, x)
            assert fe.stale_dropped == 1
    finally:
        fake.close()


def _header_map(**overrides):
    m = IqHeader(node=2, subframe=7, flags=IDLE).to_map()
    m.update(overrides)
    return [msgpack.packb(m), b""]


@pytest.mark.parametrize(
    "reply,words",
    [
        (lambda h, x: [(IqHeader(node=5, subframe=h.subframe), x)], "from node 5: unexpected node id 5"),
        (lambda h, x: [(IqHeader(node=h.node, subframe=h.subframe + 1), x)], "future subframe 8"),
        (lambda h, x: [(IqHeader(node=h.node, subframe=h.subframe), x[:1000])], "n_samples is 1000"),
        (lambda h, x: [(IqHeader(node=h.node, subframe=h.subframe, flags=SILENT), None)], "answered subframe 7 SILENT"),
        (lambda h, x: [(_header_map(version=9), None)], "'version' is 9"),
    ],
)
def test_bad_replies_raise_iq_format_error(reply, words):
    fake = FakeEmulator(script=reply)
    try:
        with EmulatorFrontEnd(2, fake.address) as fe:
            fe.transmit(7, _subframe(), 0.0)
            with pytest.raises(IqFormatError, match=words):
                fe.receive(7, 5.0)
    finally:
        fake.close()


def test_bad_arguments():
    with pytest.raises(ValueError, match="node_id"):
        EmulatorFrontEnd(-1, "tcp://127.0.0.1:1")
    with EmulatorFrontEnd(0, "tcp://127.0.0.1:1") as fe, pytest.raises(ValueError, match="30720 samples"):
        fe.transmit(0, np.zeros(100, np.complex64), 0.0)


def test_raw_front_end_keeps_the_stream_continuous_across_silent_and_skipped_subframes():
    a, b = _subframe(), _subframe()
    with RawZmqFrontEnd("tcp://127.0.0.1:*", None) as tx:
        with RawZmqFrontEnd(None, tx.tx_endpoint) as rx:
            tx.transmit(100, a, 23.0)
            tx.transmit(101, None, 23.0)  # silent: zeros on the stream
            tx.transmit(104, b, 23.0)  # 102 and 103 skipped: zeros too
            np.testing.assert_array_equal(rx.receive(100, 5.0).samples, a)
            got = rx.receive(101, 5.0)
            assert not got.idle and not got.samples.any() and got.noise_power_dbm is None
            np.testing.assert_array_equal(rx.receive(104, 5.0).samples, b)  # 102, 103 discarded
            assert tx.server.samples_sent == 5 * N
            with pytest.raises(ValueError, match="before the next one"):
                rx.receive(104, 5.0)
            with pytest.raises(ValueError, match="before the next one"):
                tx.transmit(104, b, 23.0)


def test_raw_front_end_receive_timeout():
    with RawZmqFrontEnd("tcp://127.0.0.1:*", None) as tx, RawZmqFrontEnd(None, tx.tx_endpoint) as rx:
        with pytest.raises(FrontEndTimeout, match=tx.tx_endpoint):
            rx.receive(0, 0.1)


def test_raw_front_end_close_releases_the_port():
    fe = RawZmqFrontEnd("tcp://127.0.0.1:*", None)
    endpoint = fe.tx_endpoint
    fe.close()
    again = RawZmqFrontEnd(endpoint, None)  # same port: binding fails if it were still held
    assert again.tx_endpoint == endpoint
    with again:
        pass
    ctx = zmq.Context()
    s = ctx.socket(zmq.REP)
    s.bind(endpoint)  # released by __exit__ too
    s.close(0)
    ctx.term()


# One baseband loop, written against the FrontEnd protocol only.
PAYLOADS = [b"leader status 1", None, b"correction 7", b"calibration 3"]


def _transmit_all(fe: FrontEnd, first_subframe: int) -> None:
    tx = SidelinkTransmitter()
    for i, payload in enumerate(PAYLOADS):
        k = first_subframe + i
        if payload is None:
            fe.transmit(k, None, 23.0)
        else:
            fe.transmit(k, tx.transmit([make_transmission(PAPER_POOL, payload, i % 2, mcs=5)], k % 10), 23.0)


def _receive_all(fe: FrontEnd, first_subframe: int, transmit=None) -> list:
    rx = SidelinkReceiver()
    got = []
    for i in range(len(PAYLOADS)):
        k = first_subframe + i
        if transmit is not None:
            transmit(k)
        r = fe.receive(k, 10.0)
        if r.idle:
            got.append(None)
            continue
        decoded = rx.receive(r.samples, k % 10).decoded
        got.append(None if not decoded else bytes(np.packbits(decoded[0].transport_block)))
    return got


def _strip(got):
    return [None if g is None else g.rstrip(b"\x00") for g in got]


def test_the_same_baseband_runs_over_the_emulator_front_end(emulator):
    tx_chain = SidelinkTransmitter()
    with EmulatorFrontEnd(4, emulator.address) as fe:

        def transmit(k):
            payload = PAYLOADS[k - 20]
            samples = None if payload is None else tx_chain.transmit(
                [make_transmission(PAPER_POOL, payload, (k - 20) % 2, mcs=5)], k % 10
            )
            fe.transmit(k, samples, 23.0)

        assert _strip(_receive_all(fe, 20, transmit)) == PAYLOADS


def test_the_same_baseband_runs_over_the_raw_front_end():
    with RawZmqFrontEnd("tcp://127.0.0.1:*", None) as a, RawZmqFrontEnd(None, a.tx_endpoint) as b:
        _transmit_all(a, 20)
        got = _strip(_receive_all(b, 20))
    # A raw link has no IDLE: the silent subframe arrives as zeros, in which nothing decodes.
    assert got == PAYLOADS


def test_spin_until_readable_sees_a_message_from_another_thread_and_gives_up_on_silence():
    context = zmq.Context()
    pull = context.socket(zmq.PULL)
    port = pull.bind_to_random_port("tcp://127.0.0.1")
    push = context.socket(zmq.PUSH)
    push.connect(f"tcp://127.0.0.1:{port}")
    try:
        assert not spin_until_readable(pull, 0.01)  # nothing sent: gives up after the spin
        assert not spin_until_readable(pull, 0.0)
        sender = threading.Timer(0.02, lambda: push.send(b"x"))
        sender.start()
        assert spin_until_readable(pull, 2.0)
        assert pull.recv(zmq.NOBLOCK) == b"x"
        sender.join()
        poller = zmq.Poller()
        poller.register(pull, zmq.POLLIN)
        push.send(b"y")
        assert spin_until_readable(poller, 2.0)  # a Poller works the same
    finally:
        push.close(0)
        pull.close(0)
        context.term()


def test_emulator_front_end_spinning_receives_the_same(emulator):
    front = EmulatorFrontEnd(5, emulator.address, spin_s=0.002)
    try:
        x = _subframe()
        front.transmit(0, x, 23.0)
        got = front.receive(0, timeout_s=5.0)
        np.testing.assert_array_equal(got.samples, x * np.float32(emulator.gain))
    finally:
        front.close()
    with pytest.raises(ValueError, match="spin_s"):
        EmulatorFrontEnd(5, emulator.address, spin_s=2.0)
