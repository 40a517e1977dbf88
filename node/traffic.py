"""The periodic traffic generator, for scenarios without the platoon application: packets of a given
size (or a cycle of sizes, TR 36.885's 300 B + 4 x 190 B) every period, on a chosen or random
subchannel of its own or scheduled by the Mode 4 MAC (`scheduler = "mac"`, node.mac). Every payload
starts with a small header naming its sender and sequence number, so receptions can be matched to
transmissions after the run."""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

_HEADER = struct.Struct("<2sHIIB")  # magic, sender id, sequence, created subframe, header version
_MAGIC = b"PW"
HEADER_BYTES = _HEADER.size
MAX_PAYLOAD_BYTES = 10_000
MAX_PATTERN_LENGTH = 100
# TR 36.885 Annex A (V2X evaluation methodology, periodic traffic): "one 300-byte message followed by
# four 190-byte messages, and the time instance of 300-byte size message generation is randomized
# among vehicles".
TR36885_PATTERN_BYTES = (300, 190, 190, 190, 190)


@dataclass(frozen=True)
class TrafficConfig:
    """Periodic packets on a chosen or random subchannel, or on the subframes the MAC grants."""

    period_ms: int = 100
    payload_bytes: int = 300
    # Sizes of successive packets, cycled, each vehicle starting at a random place in the cycle (e.g.
    # TR36885_PATTERN_BYTES); () = every packet payload_bytes, which a pattern replaces.
    payload_pattern_bytes: tuple[int, ...] = ()
    mcs: int = 10
    transmission_format: int = 0
    subchannel: int = -1  # -1: a random subchannel for every packet
    offset_ms: int = -1  # first packet; -1: random within the first period
    enabled: bool = True
    scheduler: str = "own"  # own: the generator picks the subchannel and sends at once; mac: the Mode 4 MAC schedules

    def __post_init__(self) -> None:
        checks = (
            ("period_ms", self.period_ms >= 1, "must be at least 1"),
            ("payload_bytes", HEADER_BYTES <= self.payload_bytes <= MAX_PAYLOAD_BYTES,
             f"must be in {HEADER_BYTES}..{MAX_PAYLOAD_BYTES}"),
            ("payload_pattern_bytes", len(self.payload_pattern_bytes) <= MAX_PATTERN_LENGTH
             and all(isinstance(b, int) and HEADER_BYTES <= b <= MAX_PAYLOAD_BYTES for b in self.payload_pattern_bytes),
             f"must be at most {MAX_PATTERN_LENGTH} sizes, each in {HEADER_BYTES}..{MAX_PAYLOAD_BYTES}, "
             f"got {list(self.payload_pattern_bytes)}"),
            ("mcs", 0 <= self.mcs <= 28, "must be in 0..28"),
            ("transmission_format", self.transmission_format in (0, 1), "must be 0 or 1"),
            ("subchannel", self.subchannel >= -1, "must be -1 (random) or a subchannel index"),
            ("offset_ms", self.offset_ms >= -1, "must be -1 (random) or >= 0"),
            ("scheduler", self.scheduler in ("own", "mac"), "must be 'own' or 'mac'"),
        )
        for name, ok, message in checks:
            if not ok:
                raise ValueError(f"{name}: {message}")

    @property
    def payload_sizes(self) -> tuple[int, ...]:
        """The payload sizes the generator cycles through: the pattern, or payload_bytes alone."""
        return self.payload_pattern_bytes or (self.payload_bytes,)


@dataclass(frozen=True)
class Packet:
    """One packet handed to the radio."""

    sender: int
    seq: int
    created_subframe: int
    subchannel: int
    payload: bytes
    n_subchannels: int = 1  # L_subCH of its allocation, from subchannel on


def payload_header(sender: int, seq: int, created_subframe: int) -> bytes:
    """The header every payload starts with, so receptions can be matched to transmissions."""
    return _HEADER.pack(_MAGIC, sender, seq, created_subframe, 1)


def parse_payload(payload: bytes) -> tuple[int, int, int] | None:
    """(sender, seq, created subframe) of a payload this generator made; None for anything else."""
    if len(payload) < HEADER_BYTES:
        return None
    magic, sender, seq, created, version = _HEADER.unpack_from(payload)
    if magic != _MAGIC or version != 1:
        return None
    return sender, seq, created


class PeriodicTraffic:
    """A packet every `period_ms`, from `offset_ms`, built `latency_ms` before it goes on air."""

    def __init__(self, node_id: int, traffic: TrafficConfig, n_subchannels: int, seed: int, latency_ms: int = 0):
        if traffic.subchannel >= n_subchannels:
            raise ValueError(f"traffic.subchannel {traffic.subchannel} is outside the pool's {n_subchannels}")
        self.node_id = node_id
        self.config = traffic
        self.n_subchannels = n_subchannels
        self.latency_ms = latency_ms
        self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(node_id, 7)))
        self.offset_ms = int(self._rng.integers(traffic.period_ms)) if traffic.offset_ms < 0 else traffic.offset_ms
        self._seq = 0
        # Where in the size cycle this vehicle starts (TR 36.885: the 300 B message's time instance is
        # random per vehicle), from a stream of its own so that a pattern changes no other draw.
        sizes = traffic.payload_sizes
        self.size_phase = int(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(node_id, 8)))
                              .integers(len(sizes))) if len(sizes) > 1 else 0

    def next_due(self, subframe: int) -> int | None:
        """The first subframe >= `subframe` with a packet to put on air (None: never); `due` of any
        subframe before it returns None and changes nothing, so a caller may skip to it."""
        if not self.config.enabled:
            return None
        created = max(subframe - self.latency_ms, self.offset_ms)
        period = self.config.period_ms
        return self.offset_ms + -(-(created - self.offset_ms) // period) * period + self.latency_ms

    def size_of(self, seq: int) -> int:
        """The payload size (bytes) of this vehicle's packet number `seq`."""
        sizes = self.config.payload_sizes
        return sizes[(seq + self.size_phase) % len(sizes)]

    def due(self, subframe: int) -> Packet | None:
        """The packet to put on air in `subframe`, if any."""
        created = subframe - self.latency_ms
        if not self.config.enabled or created < self.offset_ms or (created - self.offset_ms) % self.config.period_ms:
            return None
        sub = self.config.subchannel
        if sub < 0:  # the generator's own random subchannel; the MAC's grant decides it otherwise
            sub = int(self._rng.integers(self.n_subchannels)) if self.config.scheduler == "own" else 0
        header = payload_header(self.node_id, self._seq, created)
        payload = header + bytes(self.size_of(self._seq) - HEADER_BYTES)
        packet = Packet(self.node_id, self._seq, created, sub, payload)
        self._seq += 1
        return packet
