"""The raw IQ wire format, for srsRAN's ZMQ radio and GNU Radio's ZMQ REQ Source / REP Sink.

One ZMQ frame of little-endian interleaved float32 I/Q (the bytes of a complex64 array), exchanged over
REQ/REP: the REQ side (the receiver) asks, the REP side (the transmitter) answers with samples.

What the peers do (srsRAN_4G lib/src/phy/rf/rf_zmq_imp_rx.c / _tx.c; GNU Radio gr-zeromq
req_source_impl.cc / rep_sink_impl.cc / base_impl.cc):

- srsRAN rx (REQ) sends a 1-byte dummy request and accepts a reply of any length into a ring buffer;
  srsRAN tx (REP) reads the request (1 byte, any content) and replies with whatever block of samples
  its PHY is sending (one subframe), zeros to fill a timing gap.
- GNU Radio's ZMQ REQ Source sends a 4-byte little-endian unsigned count = free space of its output
  buffer in items, and keeps whatever part of a longer reply it cannot place yet for its next call.
- GNU Radio's ZMQ REP Sink reads a count from a request of >= 4 bytes (a shorter one means "all") and
  replies with min(count, items in its input buffer): often fewer than asked, sometimes none.
- With "pass tags" on, GNU Radio puts a tag header (magic 0x5FF0, version 1, offset and tag count:
  19 bytes, then the serialised tags) in front of the samples in the same frame, and a sink with a
  key sends it as a separate first part. `RawReqClient` rejects multipart replies and byte lengths
  that are not a multiple of 8 (which a 19-byte header without tags always gives), but a tag header
  whose length happens to be a multiple of 8 cannot be told from samples: only "pass tags = False"
  on both GNU Radio blocks is supported.

The stream has no subframe boundaries: `RawReqClient` reassembles exactly 30,720 contiguous samples
per subframe, and the transmitting side must send a continuous stream (idle subframes as zeros).
"""
from __future__ import annotations

import collections
import struct
import threading
import time

import numpy as np
import zmq

from radio.iq.native import (BYTES_PER_SAMPLE, SAMPLE_DTYPE, FrontEndTimeout, IqFormatError, all_finite,
                             max_message_bytes)
from radio.numerology import NUMEROLOGY_20MHZ

SAMPLES_PER_SUBFRAME = NUMEROLOGY_20MHZ.samples_per_subframe
COUNT_REQUEST_BYTES = 4  # GNU Radio REQ Source: uint32 LE item count
SUBFRAME_REQUEST_BYTES = 1  # srsRAN rx: one dummy byte
DEFAULT_MAX_BUFFERED_SUBFRAMES = 64
MAX_REPLY_SUBFRAMES = 4  # the REQ side's frame limit, in subframes of samples
MAX_REQUEST_BYTES = 64  # the REP side's frame limit (zmq.MAXMSGSIZE): a request is 1 or 4 bytes
GNURADIO_TAG_MAGIC = b"\xf0\x5f\x01"  # gr-zeromq tag_headers.cc: uint16 0x5FF0 LE, version 1
_POLL_MS = 20  # how often the server thread looks at its stop flag


def encode_raw(samples: np.ndarray) -> bytes:
    """One raw frame: the little-endian complex64 bytes of a 1-D sample array."""
    x = np.asarray(samples)
    if x.ndim != 1:
        raise ValueError(f"samples must be a 1-D array, got shape {x.shape}")
    x = np.ascontiguousarray(x, dtype=SAMPLE_DTYPE)
    if not all_finite(x):  # the check decode_raw makes on the other side
        raise ValueError("samples contain NaN or inf")
    return x.tobytes()


def decode_raw(frames: list, peer: str = "raw IQ peer") -> np.ndarray:
    """Samples of one raw reply (a read-only complex64 view); IqFormatError naming the peer if malformed."""
    if len(frames) != 1:
        raise IqFormatError(
            f"{peer} sent a {len(frames)}-part message; raw IQ is one frame "
            "(is 'pass tags' on in GNU Radio? turn it off)",
            field="frames",
        )
    view = memoryview(frames[0])
    nbytes = len(view)
    if nbytes % BYTES_PER_SAMPLE:
        hint = "item type must be complex, vector length 1, pass tags off"
        if bytes(view[:3]) == GNURADIO_TAG_MAGIC:
            hint = "it starts with GNU Radio's tag header (magic 0x5FF0): turn 'pass tags' off"
        raise IqFormatError(
            f"{peer} sent {nbytes} bytes, not a multiple of {BYTES_PER_SAMPLE} (complex64 samples; {hint})",
            field="samples",
        )
    x = np.frombuffer(frames[0], dtype=SAMPLE_DTYPE)
    if not all_finite(x):
        raise IqFormatError(f"{peer} sent NaN or inf samples", field="samples")
    return x


def request_count(n_samples: int) -> bytes:
    """A GNU Radio REQ Source style request: the wanted item count as 4 little-endian bytes."""
    return struct.pack("<I", n_samples)


class RawRepServer:
    """REP side of the raw format: serves a continuous sample stream to REQ peers, in request order.

    A background thread owns the socket. Each request is answered from the front of the stream:
    a 4-byte request (GNU Radio) with at most that many samples, a 1-byte request (srsRAN) with the
    rest of the current subframe (a whole subframe when aligned). When the stream is empty the
    answer waits for the next `push`, so the peer is paced by the transmitter and no zero is ever
    invented. A request of any other size is answered with an empty frame (to keep the REQ/REP
    lockstep) and recorded in `rejected`.
    """

    def __init__(
        self,
        address: str = "tcp://127.0.0.1:*",
        *,
        samples_per_subframe: int = SAMPLES_PER_SUBFRAME,
        max_buffered_samples: int = DEFAULT_MAX_BUFFERED_SUBFRAMES * SAMPLES_PER_SUBFRAME,
        context: zmq.Context | None = None,
    ):
        if samples_per_subframe < 1 or max_buffered_samples < samples_per_subframe:
            raise ValueError("need samples_per_subframe >= 1 and max_buffered_samples >= samples_per_subframe")
        self.samples_per_subframe = samples_per_subframe
        self.max_buffered_samples = max_buffered_samples
        self._own_context = context is None
        self._context = zmq.Context() if context is None else context
        self._socket = self._context.socket(zmq.REP)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.MAXMSGSIZE, MAX_REQUEST_BYTES)  # requests are 1 or 4 bytes
        try:
            self._socket.bind(address)
        except zmq.ZMQError as exc:
            self._socket.close(0)
            self._term()
            raise ValueError(f"cannot bind raw IQ server to {address!r}: {exc}") from None
        self.endpoint: str = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self._queue: collections.deque[np.ndarray] = collections.deque()
        self._head = 0  # samples of _queue[0] already sent
        self._buffered = 0
        self._position = 0  # samples sent since the start of the stream
        self._cond = threading.Condition()
        self._stop = False
        self.requests_served = 0
        self.rejected: collections.deque[str] = collections.deque(maxlen=100)  # the latest bad requests
        self._thread = threading.Thread(target=self._run, name=f"raw-iq-rep {self.endpoint}", daemon=True)
        self._thread.start()

    # -- the caller's side ------------------------------------------------------------------------------
    @property
    def buffered(self) -> int:
        """Samples pushed but not yet sent."""
        with self._cond:
            return self._buffered

    @property
    def samples_sent(self) -> int:
        with self._cond:
            return self._position

    def push(self, samples: np.ndarray, timeout_s: float = 1.0) -> None:
        """Append samples to the stream (copied); waits while the buffer is full, FrontEndTimeout after timeout_s."""
        x = np.array(samples, dtype=SAMPLE_DTYPE, copy=True)
        if x.ndim != 1:
            raise ValueError(f"samples must be a 1-D array, got shape {x.shape}")
        self._push(x, timeout_s)

    def _push(self, x: np.ndarray, timeout_s: float) -> None:
        if x.size == 0:
            return
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._buffered + x.size > self.max_buffered_samples and not self._stop:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise FrontEndTimeout(
                        f"raw IQ server {self.endpoint}: the peer has not pulled samples for {timeout_s} s "
                        f"({self._buffered} samples waiting); is the GNU Radio REQ Source / srsRAN rx connected?",
                        peer=self.endpoint,
                    )
                self._cond.wait(left)
            if self._stop:
                raise ValueError(f"raw IQ server {self.endpoint} is closed")
            self._queue.append(x)
            self._buffered += x.size
            self._cond.notify_all()

    def wait_drained(self, timeout_s: float) -> bool:
        """Wait until every pushed sample has been sent; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._buffered:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def close(self) -> None:
        """Stop serving, close the socket (linger 0) and release the port."""
        with self._cond:
            if self._stop and not self._thread.is_alive():
                return
            self._stop = True
            self._cond.notify_all()
        self._thread.join()
        self._term()

    def _term(self) -> None:
        if self._own_context:
            self._context.term()  # returns once the socket is closed and its port released

    def __enter__(self) -> RawRepServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the server thread -------------------------------------------------------------------------------
    def _limit(self, frames: list[bytes]) -> int | None:
        """How many samples a request asks for; None for a malformed request."""
        if len(frames) == 1 and len(frames[0]) == COUNT_REQUEST_BYTES:
            return struct.unpack("<I", frames[0])[0]
        if len(frames) == 1 and len(frames[0]) == SUBFRAME_REQUEST_BYTES:
            return self.samples_per_subframe - self._position % self.samples_per_subframe
        return None

    def _take(self, limit: int) -> list[np.ndarray]:
        """Up to `limit` samples from the front of the stream, as views; caller holds the lock."""
        parts, need = [], limit
        while need and self._queue:
            head = self._queue[0]
            n = min(need, head.size - self._head)
            parts.append(head[self._head : self._head + n])
            self._head += n
            need -= n
            if self._head == head.size:
                self._queue.popleft()
                self._head = 0
        sent = limit - need
        self._buffered -= sent
        self._position += sent
        self._cond.notify_all()
        return parts

    def _run(self) -> None:
        sock = self._socket
        try:
            while not self._stop:
                if not sock.poll(_POLL_MS):
                    continue
                frames = sock.recv_multipart()
                limit = self._limit(frames)
                if limit is None:
                    sizes = [len(f) for f in frames]
                    self.rejected.append(
                        f"raw IQ server {self.endpoint}: request of {len(frames)} frame(s) of {sizes} bytes; "
                        f"expected one frame of {COUNT_REQUEST_BYTES} bytes (item count) or "
                        f"{SUBFRAME_REQUEST_BYTES} byte (one subframe)"
                    )
                    limit = 0
                with self._cond:
                    while limit and not self._buffered and not self._stop:
                        self._cond.wait(_POLL_MS / 1000)
                    if self._stop:
                        break
                    parts = self._take(limit)
                    self.requests_served += 1
                payload = parts[0] if len(parts) == 1 else np.concatenate(parts) if parts else np.zeros(0, SAMPLE_DTYPE)
                # zero-copy: the pushed arrays are our own copies and never written again
                sock.send(payload.view(np.uint8), copy=False)
        finally:
            sock.close(0)


class RawReqClient:
    """REQ side of the raw format: pulls a sample stream from a REP peer and cuts it into whole subframes.

    Asks with a 4-byte item count (as GNU Radio's REQ Source does) for exactly the samples still
    missing, or with srsRAN's 1-byte request (`request_bytes=1`); replies of any length, empty ones
    included, are reassembled in order and the excess is kept for the next subframe. A request still
    unanswered when a timeout fires stays pending, so its late reply is not lost.
    """

    def __init__(
        self,
        address: str,
        *,
        samples_per_subframe: int = SAMPLES_PER_SUBFRAME,
        request_bytes: int = COUNT_REQUEST_BYTES,
        context: zmq.Context | None = None,
    ):
        if request_bytes not in (COUNT_REQUEST_BYTES, SUBFRAME_REQUEST_BYTES):
            raise ValueError(f"request_bytes must be {COUNT_REQUEST_BYTES} or {SUBFRAME_REQUEST_BYTES}")
        self.address = address
        self.samples_per_subframe = samples_per_subframe
        self.request_bytes = request_bytes
        self._own_context = context is None
        self._context = zmq.Context() if context is None else context
        self._socket = self._context.socket(zmq.REQ)
        self._socket.setsockopt(zmq.LINGER, 0)
        # A reply holds the samples asked for (GNU Radio), or srsRAN's whole block (about a subframe).
        self._socket.setsockopt(zmq.MAXMSGSIZE, max_message_bytes(MAX_REPLY_SUBFRAMES * samples_per_subframe))
        try:
            self._socket.connect(address)
        except zmq.ZMQError as exc:
            self.close()
            raise ValueError(f"cannot connect raw IQ client to {address!r}: {exc}") from None
        self._parts: collections.deque[np.ndarray] = collections.deque()
        self._buffered = 0
        self._pending = False
        self._closed = False
        self.samples_received = 0

    def receive_subframe(self, timeout_s: float) -> np.ndarray:
        """The next 30,720 (samples_per_subframe) contiguous samples of the stream."""
        return self.receive_samples(self.samples_per_subframe, timeout_s)

    def receive_samples(self, n: int, timeout_s: float) -> np.ndarray:
        """The next n contiguous samples; FrontEndTimeout naming the peer if they do not come in timeout_s."""
        if self._closed:
            raise ValueError(f"raw IQ client for {self.address} is closed")
        deadline = time.monotonic() + timeout_s
        sock = self._socket
        while self._buffered < n:
            if not self._pending:
                missing = n - self._buffered
                request = request_count(missing) if self.request_bytes == COUNT_REQUEST_BYTES else b"\xff"
                sock.send(request)  # REQ queues it even before the peer is up
                self._pending = True
            left_ms = max(0, int((deadline - time.monotonic()) * 1000))
            if not sock.poll(left_ms):
                raise FrontEndTimeout(
                    f"no samples from raw IQ peer {self.address} within {timeout_s} s "
                    f"({self._buffered} of {n} samples buffered)",
                    peer=self.address,
                )
            frames = sock.recv_multipart(copy=False)
            self._pending = False
            x = decode_raw([f.buffer for f in frames], f"raw IQ peer {self.address}")
            if x.size:
                self._parts.append(x)
                self._buffered += x.size
                self.samples_received += x.size
        return self._pop(n)

    def _pop(self, n: int) -> np.ndarray:
        out = np.empty(n, SAMPLE_DTYPE)
        filled = 0
        while filled < n:
            head = self._parts[0]
            k = min(n - filled, head.size)
            out[filled : filled + k] = head[:k]
            filled += k
            if k == head.size:
                self._parts.popleft()
            else:
                self._parts[0] = head[k:]
        self._buffered -= n
        return out

    def close(self) -> None:
        """Close the socket with linger 0."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        self._socket.close(0)
        if self._own_context:
            self._context.term()

    def __enter__(self) -> RawReqClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
