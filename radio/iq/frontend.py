"""The IQ front end a vehicle's baseband talks to, and its two implementations.

The baseband calls, once per 1 ms subframe k, `transmit(k, samples or None, tx_power_dbm)` then
`receive(k, timeout_s)`; it cannot tell which front end it has:

- `EmulatorFrontEnd`: the native format (radio.iq.native) to the channel emulator. The node's DEALER
  socket connects to the emulator's ROUTER (the emulator binds); the node's routing id is
  b"node-<id>". Per subframe the node sends TX_k = [header, samples] (SILENT: [header, b""]) and then
  reads RX_k for the same k: [header, samples] with header.node = this node, or IDLE with
  noise_power_dbm and no samples. A late RX of an earlier subframe (left over from a timeout) is
  dropped and counted in `stale_dropped`; any other bad reply raises IqFormatError.
- `RawZmqFrontEnd`: the raw format (radio.iq.raw), compatible with srsRAN's ZMQ radio and GNU Radio's
  ZMQ REQ Source / REP Sink, so a GNU Radio flowgraph (and through it a USRP) can stand in for the
  emulator. It transmits by serving a continuous stream on a REP socket (silent or skipped
  subframes become zeros, so the stream never stalls or slips) and receives by pulling from a REP
  peer and cutting 30,720-sample subframes. The raw stream carries no subframe numbers: subframe k
  of the first `receive` call is the first subframe of the stream, and later calls count on from
  there (a skipped k discards the samples in between).

Addresses are ZMQ endpoints: loopback TCP by default, any tcp:// or ipc:// allowed.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import zmq

from radio.iq.native import (
    IDLE,
    SILENT,
    Expectation,
    FrontEndTimeout,
    IqFormatError,
    IqHeader,
    StaleSubframeError,
    decode,
    encode,
    max_message_bytes,
)
from radio.iq.raw import RawRepServer, RawReqClient
from radio.numerology import NUMEROLOGY_20MHZ, Numerology

DEFAULT_EMULATOR_ADDRESS = "tcp://127.0.0.1:5560"
DEFAULT_CENTER_FREQUENCY_HZ = 5.9e9  # ITS band, where LTE-V2X PC5 operates (band 47)
SEND_QUEUE_MESSAGES = 8  # zmq high-water mark of the node's DEALER, in frames

__all__ = [
    "DEFAULT_CENTER_FREQUENCY_HZ",
    "DEFAULT_EMULATOR_ADDRESS",
    "EmulatorFrontEnd",
    "FrontEnd",
    "FrontEndTimeout",
    "RawZmqFrontEnd",
    "Received",
    "routing_id",
    "spin_until_readable",
]


@dataclass(frozen=True)
class Received:
    """One received subframe: samples, or idle (nobody on air: noise at noise_power_dbm, no samples)."""

    samples: np.ndarray | None
    idle: bool = False
    noise_power_dbm: float | None = None


@runtime_checkable
class FrontEnd(Protocol):
    """What the baseband needs of a radio: send one subframe, get one subframe, close."""

    def transmit(self, subframe: int, samples: np.ndarray | None, tx_power_dbm: float) -> None:
        """Send subframe k's samples (None: SILENT, nothing on air)."""

    def receive(self, subframe: int, timeout_s: float) -> Received:
        """Subframe k as heard by this node; FrontEndTimeout naming the peer if it does not come."""

    def close(self) -> None:
        """Release sockets and ports."""


def routing_id(node_id: int) -> bytes:
    """The ZMQ routing id a node's DEALER uses towards the emulator's ROUTER."""
    return f"node-{node_id}".encode()


def say(line: str) -> None:
    """A progress line on stdout for the launcher; a reader that went away (broken pipe) is no reason
    to stop the run: the results files still get written."""
    try:
        print(line, flush=True)
    except (BrokenPipeError, ValueError):  # ValueError: stdout already closed
        # Point stdout at /dev/null, or the interpreter's final flush fails again (exit code 120).
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        os.close(devnull)


def spin_until_readable(socket, seconds: float) -> bool:
    """Poll `socket` (a zmq Socket or Poller) without blocking, yielding the CPU between polls, for up to
    `seconds`; True if something is readable.

    A lockstep wait is usually answered within a few hundred µs. Blocking for it lets the (virtual) CPU
    go idle, and on the 2-core development VM the process then wakes with cold caches and a host
    scheduling delay: the next subframe's decode takes up to ~1.8 times as long. Spinning with
    sched_yield keeps the core and caches warm and still lets any runnable process have the CPU.
    """
    if seconds <= 0:
        return False
    end = time.monotonic() + seconds
    while not socket.poll(0):
        if time.monotonic() >= end:
            return False
        os.sched_yield()
    return True


def _check_samples(samples: np.ndarray, n: int) -> None:
    if samples.shape != (n,):
        raise ValueError(f"a subframe has {n} samples, got shape {samples.shape}")


class EmulatorFrontEnd:
    """The native-format front end: a DEALER connected to the channel emulator's ROUTER.

    `pipelined`: the emulator accepts TX_{k+1} before the node has received RX_k (it keeps it for the
    next subframe), so a node may run one subframe ahead."""

    pipelined = True

    def __init__(
        self,
        node_id: int,
        address: str = DEFAULT_EMULATOR_ADDRESS,
        *,
        numerology: Numerology = NUMEROLOGY_20MHZ,
        center_frequency_hz: float = DEFAULT_CENTER_FREQUENCY_HZ,
        send_timeout_s: float = 1.0,
        spin_s: float = 0.0,
        context: zmq.Context | None = None,
    ):
        if type(node_id) is not int or node_id < 0:
            raise ValueError(f"node_id must be a non-negative int, got {node_id!r}")
        if not (isinstance(spin_s, (int, float)) and 0 <= spin_s < 1):
            raise ValueError(f"spin_s must be a number of seconds in [0, 1), got {spin_s!r}")
        self.spin_s = float(spin_s)
        self.node_id = node_id
        self.address = address
        self.numerology = numerology
        self.samples_per_subframe = numerology.samples_per_subframe
        self.center_frequency_hz = float(center_frequency_hz)
        self.stale_dropped = 0
        self._own_context = context is None
        self._context = zmq.Context() if context is None else context
        self._socket = self._context.socket(zmq.DEALER)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.ROUTING_ID, routing_id(node_id))
        self._socket.setsockopt(zmq.SNDTIMEO, max(0, int(send_timeout_s * 1000)))
        # Lockstep keeps one subframe in flight; zmq's default of 1000 queued messages would let a node
        # pile up 245 MB of TX for an emulator that is gone instead of saying so.
        self._socket.setsockopt(zmq.SNDHWM, SEND_QUEUE_MESSAGES)
        self._socket.setsockopt(zmq.RCVHWM, SEND_QUEUE_MESSAGES)
        self._socket.setsockopt(zmq.MAXMSGSIZE, max_message_bytes(self.samples_per_subframe))
        self._closed = False
        try:
            self._socket.connect(address)
        except zmq.ZMQError as exc:
            self.close()
            raise ValueError(f"cannot connect to the emulator at {address!r}: {exc}") from None

    @property
    def _peer(self) -> str:
        return f"emulator at {self.address}"

    def transmit(self, subframe: int, samples: np.ndarray | None, tx_power_dbm: float) -> None:
        """Send TX_k (SILENT when samples is None) to the emulator."""
        if samples is not None:
            _check_samples(np.asarray(samples), self.samples_per_subframe)
        header = IqHeader(
            node=self.node_id,
            subframe=subframe,
            flags=SILENT if samples is None else 0,
            sample_rate_hz=self.numerology.sample_rate_hz,
            center_frequency_hz=self.center_frequency_hz,
            tx_power_dbm=float(tx_power_dbm),
        )
        frames = encode(header, samples)
        try:
            # copy=True (one copy, from the samples themselves): faster in a run than zero-copy, whose
            # buffers pyzmq's garbage-collector thread must release (see hil.emulator._send).
            self._socket.send_multipart(frames, copy=True)
        except zmq.Again:
            raise FrontEndTimeout(
                f"node {self.node_id}: the {self._peer} does not take TX for subframe {subframe}",
                peer=self._peer,
            ) from None

    def receive(self, subframe: int, timeout_s: float) -> Received:
        """RX_k from the emulator; IDLE gives samples None and the noise floor."""
        expected = Expectation(
            nodes={self.node_id},
            subframe=subframe,
            n_samples=self.samples_per_subframe,
            sample_rate_hz=self.numerology.sample_rate_hz,
        )
        deadline = time.monotonic() + timeout_s
        while True:
            spin_until_readable(self._socket, self.spin_s)
            left_ms = (deadline - time.monotonic()) * 1000
            if left_ms <= 0 or not self._socket.poll(max(1, int(left_ms))):
                raise FrontEndTimeout(
                    f"node {self.node_id}: no RX for subframe {subframe} from the {self._peer} within {timeout_s} s",
                    peer=self._peer,
                )
            frames = self._socket.recv_multipart(copy=False)
            try:
                header, samples = decode([f.buffer for f in frames], expected)
            except StaleSubframeError:
                self.stale_dropped += 1
                continue
            if header.flags & SILENT:
                raise IqFormatError(
                    f"the {self._peer} answered subframe {subframe} SILENT; RX is samples or IDLE",
                    field="flags",
                    node=header.node,
                )
            if header.flags & IDLE:
                return Received(None, True, header.noise_power_dbm)
            return Received(samples, False, header.noise_power_dbm)

    def close(self) -> None:
        """Close the socket with linger 0."""
        if self._closed:
            return
        self._closed = True
        self._socket.close(0)
        if self._own_context:
            self._context.term()

    def __enter__(self) -> EmulatorFrontEnd:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RawZmqFrontEnd:
    """The raw-format front end: serves TX on a REP socket, pulls RX from a REP peer (GNU Radio, srsRAN).

    Either side may be None (a transmit-only or receive-only radio). tx_power_dbm is not carried by
    the raw format: the real radio's gain sets the power. `tx_endpoint` is the address actually bound
    (useful with a "tcp://127.0.0.1:*" wildcard port).
    """

    def __init__(
        self,
        tx_address: str | None = "tcp://127.0.0.1:*",
        rx_address: str | None = None,
        *,
        numerology: Numerology = NUMEROLOGY_20MHZ,
        request_bytes: int = 4,
        max_buffered_subframes: int = 64,
        tx_timeout_s: float = 1.0,
        context: zmq.Context | None = None,
    ):
        if tx_address is None and rx_address is None:
            raise ValueError("a raw front end needs a tx_address, an rx_address or both")
        self.samples_per_subframe = numerology.samples_per_subframe
        self.tx_timeout_s = tx_timeout_s
        self._zeros = np.zeros(self.samples_per_subframe, np.complex64)
        self._zeros.setflags(write=False)
        self._server: RawRepServer | None = None
        self._client: RawReqClient | None = None
        self._tx_next: int | None = None
        self._rx_next: int | None = None
        try:
            if tx_address is not None:
                self._server = RawRepServer(
                    tx_address,
                    samples_per_subframe=self.samples_per_subframe,
                    max_buffered_samples=max_buffered_subframes * self.samples_per_subframe,
                    context=context,
                )
            if rx_address is not None:
                self._client = RawReqClient(
                    rx_address, samples_per_subframe=self.samples_per_subframe, request_bytes=request_bytes, context=context
                )
        except BaseException:
            self.close()
            raise

    @property
    def tx_endpoint(self) -> str | None:
        return None if self._server is None else self._server.endpoint

    @property
    def server(self) -> RawRepServer | None:
        return self._server

    def transmit(self, subframe: int, samples: np.ndarray | None, tx_power_dbm: float) -> None:
        """Append subframe k to the served stream (zeros when silent, and for any skipped subframe)."""
        if self._server is None:
            raise ValueError("this raw front end has no tx_address")
        if self._tx_next is None:
            self._tx_next = subframe
        if subframe < self._tx_next:
            raise ValueError(f"subframe {subframe} is before the next one to transmit ({self._tx_next})")
        if samples is not None:
            samples = np.asarray(samples)
            _check_samples(samples, self.samples_per_subframe)
        while self._tx_next < subframe:  # keep the stream continuous: a gap is air time with nothing on it
            self._server._push(self._zeros, self.tx_timeout_s)
            self._tx_next += 1
        if samples is None:
            self._server._push(self._zeros, self.tx_timeout_s)
        else:
            self._server.push(samples, self.tx_timeout_s)
        self._tx_next = subframe + 1

    def receive(self, subframe: int, timeout_s: float) -> Received:
        """The stream's subframe k (never idle: a raw peer always sends samples); a TX-only front end
        (no rx_address) hears nothing and answers idle."""
        if self._client is None:
            return Received(None, True, None)
        if self._rx_next is None:
            self._rx_next = subframe
        if subframe < self._rx_next:
            raise ValueError(f"subframe {subframe} is before the next one to receive ({self._rx_next})")
        while self._rx_next < subframe:
            self._client.receive_subframe(timeout_s)
            self._rx_next += 1
        samples = self._client.receive_subframe(timeout_s)
        self._rx_next += 1
        return Received(samples, False, None)

    def close(self) -> None:
        """Close both sockets with linger 0 and release the bound port."""
        if self._server is not None:
            self._server.close()
        if self._client is not None:
            self._client.close()

    def __enter__(self) -> RawZmqFrontEnd:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
