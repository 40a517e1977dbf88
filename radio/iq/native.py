"""The native IQ wire format between a vehicle and the channel emulator: ZMQ multipart [header, samples].

Header: a msgpack map, version 1, with exactly these fields (types checked on decode):

=====================  =====  ==============================================================
field                  type   meaning
=====================  =====  ==============================================================
version                int    wire format version, `VERSION`
node                   int    TX_k: the transmitting node; RX_k: the node the samples are for
subframe               int    1 ms subframe index k; sample n of the message is at time k*30720+n
flags                  int    bitmask of `SILENT` and `IDLE`
sample_rate_hz         float  30.72e6 at 20 MHz
center_frequency_hz    float  carrier frequency
tx_power_dbm           float  transmit power the samples stand for (RX_k: 0, unused)
n_samples              int    number of complex samples in the second frame
noise_power_dbm        float  optional: the receiver's noise floor (the emulator sets it on RX_k)
=====================  =====  ==============================================================

Samples: little-endian complex64 (interleaved float32 I/Q), 8 bytes per sample. SILENT (a node sends
nothing this subframe) and IDLE (the emulator: nobody on air, the receiver holds noise at
noise_power_dbm) carry no samples: either no second frame or an empty one.

The decoder checks everything a peer can get wrong and raises `IqFormatError` (a ValueError) naming the
sender node (when the header got far enough to say) and the field; it never returns a half-valid
message. Decoding is zero-copy: the samples returned are a read-only view of the received frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import msgpack
import numpy as np
from numba import njit

VERSION = 1
SILENT = 0x1
IDLE = 0x2
KNOWN_FLAGS = SILENT | IDLE
SAMPLE_DTYPE = np.dtype("<c8")
BYTES_PER_SAMPLE = SAMPLE_DTYPE.itemsize

# Far more than the header's nine fields take in msgpack (~170 bytes); the frame limit's slack.
MAX_HEADER_BYTES = 1024
_INT_FIELDS = ("version", "node", "subframe", "flags", "n_samples")
_FLOAT_FIELDS = ("sample_rate_hz", "center_frequency_hz", "tx_power_dbm")
_OPTIONAL_FLOAT_FIELDS = ("noise_power_dbm",)
_REQUIRED = _INT_FIELDS + _FLOAT_FIELDS
_ALL = frozenset(_REQUIRED + _OPTIONAL_FLOAT_FIELDS)


class IqFormatError(ValueError):
    """An incoming IQ message that breaks the wire format; names the sender node (if known) and field."""

    def __init__(self, message: str, *, field: str | None = None, node: int | None = None):
        where = f"IQ message from node {node}" if node is not None else "IQ message"
        super().__init__(f"{where}: {message}")
        self.field = field
        self.node = node


class FrontEndTimeout(TimeoutError):
    """A blocking IQ socket operation saw nothing from its peer in time; the message names the peer."""

    def __init__(self, message: str, *, peer: str):
        super().__init__(message)
        self.peer = peer


class StaleSubframeError(IqFormatError):
    """An IQ message for an older subframe than expected (a late reply to an earlier, timed-out request)."""

    def __init__(self, message: str, *, field: str | None = None, node: int | None = None, subframe: int = -1):
        super().__init__(message, field=field, node=node)
        self.subframe = subframe


@dataclass(frozen=True)
class IqHeader:
    """The header of one native IQ message (one node, one 1 ms subframe)."""

    node: int
    subframe: int
    flags: int = 0
    sample_rate_hz: float = 30.72e6
    center_frequency_hz: float = 5.9e9
    tx_power_dbm: float = 0.0
    n_samples: int = 0
    noise_power_dbm: float | None = None
    version: int = VERSION

    @property
    def silent(self) -> bool:
        return bool(self.flags & SILENT)

    @property
    def idle(self) -> bool:
        return bool(self.flags & IDLE)

    def to_map(self) -> dict[str, Any]:
        """The msgpack map of this header (noise_power_dbm only when set)."""
        m: dict[str, Any] = {
            "version": self.version,
            "node": self.node,
            "subframe": self.subframe,
            "flags": self.flags,
            "sample_rate_hz": float(self.sample_rate_hz),
            "center_frequency_hz": float(self.center_frequency_hz),
            "tx_power_dbm": float(self.tx_power_dbm),
            "n_samples": self.n_samples,
        }
        if self.noise_power_dbm is not None:
            m["noise_power_dbm"] = float(self.noise_power_dbm)
        return m


@dataclass(frozen=True)
class Expectation:
    """What the receiving side expects of the next message: allowed node ids, subframe, size, rate."""

    nodes: frozenset[int] | None = None
    subframe: int | None = None
    n_samples: int | None = None
    sample_rate_hz: float | None = None

    def __init__(
        self,
        nodes: Iterable[int] | None = None,
        subframe: int | None = None,
        n_samples: int | None = None,
        sample_rate_hz: float | None = None,
    ):
        object.__setattr__(self, "nodes", None if nodes is None else frozenset(nodes))
        object.__setattr__(self, "subframe", subframe)
        object.__setattr__(self, "n_samples", n_samples)
        object.__setattr__(self, "sample_rate_hz", sample_rate_hz)


def _as_samples(samples: np.ndarray) -> np.ndarray:
    x = np.asarray(samples)
    if x.ndim != 1:
        raise ValueError(f"samples must be a 1-D array, got shape {x.shape}")
    if not (np.issubdtype(x.dtype, np.complexfloating) or np.issubdtype(x.dtype, np.floating)):
        raise ValueError(f"samples must be complex, got dtype {x.dtype}")
    return np.ascontiguousarray(x, dtype=SAMPLE_DTYPE)


def encode(header: IqHeader, samples: np.ndarray | None) -> list:
    """[msgpack header, little-endian complex64 bytes] of one subframe; n_samples is taken from samples.

    The samples frame is a byte view of the (complex64, contiguous) samples, not a copy, so that
    zmq's copy=True copies them once; send it zero-copy (copy=False) only if nothing writes to the
    samples afterwards. SILENT or IDLE messages must come without
    samples (their second frame is empty). Raises ValueError on anything the decoder would reject, so
    a node never puts a bad message on the wire.
    """
    if samples is None:
        if not header.flags & (SILENT | IDLE):
            raise ValueError("a message without samples must be flagged SILENT or IDLE")
        payload = b""
        n = 0
    else:
        if header.flags & (SILENT | IDLE):
            raise ValueError("a SILENT or IDLE message must not carry samples")
        x = _as_samples(samples)
        if x.size == 0:
            raise ValueError("samples is empty: send SILENT instead")
        if not all_finite(x):  # the check the peer's decoder makes: never put NaN or inf on the wire
            raise ValueError("samples contain NaN or inf")
        payload = memoryview(x.view(np.uint8))
        n = x.size
    if header.n_samples not in (0, n):
        raise ValueError(f"header.n_samples is {header.n_samples} but {n} samples are attached")
    m = header.to_map()
    m["n_samples"] = n
    _check_map(m, None)  # the same rules as the peer's decoder
    return [msgpack.packb(m, use_bin_type=True), payload]


def max_message_bytes(n_samples: int) -> int:
    """The largest frame a peer may send in this format for subframes of n_samples: every socket's
    zmq.MAXMSGSIZE (zmq drops a connection whose peer sends a bigger frame, before buffering it)."""
    return max(int(n_samples), 0) * BYTES_PER_SAMPLE + MAX_HEADER_BYTES


def _fail(message: str, field: str | None, node: int | None) -> None:
    raise IqFormatError(message, field=field, node=node)


def _check_map(m: dict, node: int | None) -> None:
    for key in m:
        if not isinstance(key, str):
            _fail(f"header key {key!r} is not a string", None, node)
        if key not in _ALL:
            _fail(f"unknown header field {key!r}", key, node)
    for key in _REQUIRED:
        if key not in m:
            _fail(f"header field {key!r} is missing", key, node)
    for key in _INT_FIELDS:
        v = m[key]
        if type(v) is not int:  # bool is an int subclass: reject it too
            _fail(f"header field {key!r} must be an int, got {type(v).__name__} {v!r}", key, node)
    for key in _FLOAT_FIELDS + _OPTIONAL_FLOAT_FIELDS:
        if key not in m:
            continue
        v = m[key]
        if type(v) not in (float, int):
            _fail(f"header field {key!r} must be a float, got {type(v).__name__} {v!r}", key, node)
        if not math.isfinite(v):
            _fail(f"header field {key!r} must be finite, got {v!r}", key, node)
    if m["version"] != VERSION:
        _fail(f"header field 'version' is {m['version']}, this decoder reads version {VERSION}", "version", node)
    if m["node"] < 0:
        _fail(f"header field 'node' must not be negative, got {m['node']}", "node", node)
    if m["subframe"] < 0:
        _fail(f"header field 'subframe' must not be negative, got {m['subframe']}", "subframe", node)
    flags = m["flags"]
    if flags < 0 or flags & ~KNOWN_FLAGS:
        _fail(f"header field 'flags' has unknown bits: {flags:#x} (known: SILENT=1, IDLE=2)", "flags", node)
    if flags & SILENT and flags & IDLE:
        _fail("header field 'flags' sets both SILENT and IDLE", "flags", node)
    if m["sample_rate_hz"] <= 0:
        _fail(f"header field 'sample_rate_hz' must be positive, got {m['sample_rate_hz']}", "sample_rate_hz", node)
    if m["n_samples"] < 0:
        _fail(f"header field 'n_samples' must not be negative, got {m['n_samples']}", "n_samples", node)
    if flags & (SILENT | IDLE):
        if m["n_samples"] != 0:
            _fail(f"a SILENT/IDLE message announces n_samples={m['n_samples']}, must be 0", "n_samples", node)
    elif m["n_samples"] == 0:
        _fail("a message that is neither SILENT nor IDLE must carry samples (n_samples is 0)", "n_samples", node)


def decode(frames: list[bytes], expected: Expectation | None = None) -> tuple[IqHeader, np.ndarray | None]:
    """(header, samples) of a received multipart message, every field checked; samples None if SILENT/IDLE.

    Frames may be bytes or any buffer (zmq.Frame, memoryview); the samples are a read-only complex64 view
    of the second frame. Raises IqFormatError naming the node and field on any violation.
    """
    if not isinstance(frames, (list, tuple)):
        _fail(f"expected a list of frames, got {type(frames).__name__}", "frames", None)
    if len(frames) not in (1, 2):
        _fail(f"expected 2 frames [header, samples], got {len(frames)}", "frames", None)
    try:
        m = msgpack.unpackb(frames[0], raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        _fail(f"header frame is not msgpack ({type(exc).__name__}: {exc})", "header", None)
    if not isinstance(m, dict):
        _fail(f"header must be a msgpack map, got {type(m).__name__}", "header", None)
    node = m.get("node")
    node = node if type(node) is int and node >= 0 else None
    _check_map(m, node)
    flags = m["flags"]
    n = m["n_samples"]

    if expected is not None:
        if expected.nodes is not None and node not in expected.nodes:
            _fail(f"unexpected node id {node} (expected one of {sorted(expected.nodes)})", "node", node)
        if expected.subframe is not None and m["subframe"] != expected.subframe:
            k = m["subframe"]
            if k < expected.subframe:
                raise StaleSubframeError(
                    f"stale subframe {k}, expected {expected.subframe}", field="subframe", node=node, subframe=k
                )
            _fail(f"future subframe {k}, expected {expected.subframe}", "subframe", node)
        if expected.sample_rate_hz is not None and m["sample_rate_hz"] != expected.sample_rate_hz:
            _fail(
                f"sample_rate_hz is {m['sample_rate_hz']}, expected {expected.sample_rate_hz}", "sample_rate_hz", node
            )
        if expected.n_samples is not None and n not in (0, expected.n_samples):
            _fail(f"n_samples is {n}, expected {expected.n_samples} (one subframe)", "n_samples", node)

    nbytes = len(memoryview(frames[1])) if len(frames) == 2 else 0
    if flags & (SILENT | IDLE):
        if nbytes:
            kind = "SILENT" if flags & SILENT else "IDLE"
            _fail(f"a {kind} message carries {nbytes} bytes of samples, must carry none", "samples", node)
        samples = None
    else:
        if len(frames) != 2:
            _fail("a message with samples needs 2 frames [header, samples], got 1", "frames", node)
        if nbytes % BYTES_PER_SAMPLE:
            _fail(f"samples frame has {nbytes} bytes, not a multiple of {BYTES_PER_SAMPLE} (complex64)", "samples", node)
        if nbytes != n * BYTES_PER_SAMPLE:
            _fail(f"header says n_samples={n} but the samples frame holds {nbytes // BYTES_PER_SAMPLE}", "n_samples", node)
        samples = np.frombuffer(frames[1], dtype=SAMPLE_DTYPE)
        samples.flags.writeable = False  # even over a writable buffer: the sender's samples are not ours
        if not all_finite(samples):
            _fail("samples contain NaN or inf", "samples", node)
    header = IqHeader(
        node=m["node"],
        subframe=m["subframe"],
        flags=flags,
        sample_rate_hz=float(m["sample_rate_hz"]),
        center_frequency_hz=float(m["center_frequency_hz"]),
        tx_power_dbm=float(m["tx_power_dbm"]),
        n_samples=n,
        noise_power_dbm=None if "noise_power_dbm" not in m else float(m["noise_power_dbm"]),
        version=m["version"],
    )
    return header, samples


# Reassociation lets the sum vectorise; no 'nnan'/'ninf', so a NaN or inf still propagates into it.
@njit(cache=True, fastmath={"reassoc", "nsz", "arcp", "contract"}, nogil=True)
def _finite_sum(v):
    s = np.float32(0.0)
    for i in range(v.size):
        s += v[i] * np.float32(0.0)  # 0 for a finite value, NaN for NaN or +-inf
    return s == 0.0


def all_finite(samples: np.ndarray) -> bool:
    """True when no I or Q of a complex64 array is NaN or inf."""
    # One compiled pass, ~3x faster than np.isfinite(...).all() (which allocates a mask), and not a
    # BLAS dot product, whose worker threads cost more than the check in a socket ping-pong on 2 cores.
    return bool(_finite_sum(np.ascontiguousarray(samples).view(np.float32)))
