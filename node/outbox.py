"""Outbox: the application's frames between the ms they are made and the MAC transmission that carries
them (one transport block per granted subframe, 36.321 §5.14.1.1: one MAC PDU per sidelink grant).

- A frame made in ms k is ready at k + latency_ms (the paper's timing misalignment) and dropped once
  `stale_ms` old without going on air.
- The MAC is told a packet arrived (`SpsMac.grant(k, size)`) in the ms a frame becomes ready, and in
  the ms after a transmission that left ready frames behind (a full transport block, or repeats held
  back): leftovers go on the next grant the MAC finds for them, they do not wait for a new frame.
- A transmission takes ready frames in order while they fit the transport block, but never two
  identical frames: identical frames are repeats (the confirmation's, paper Sec. 2 "Issues and
  Solutions"), and repeats in one transport block fail or succeed together, so each goes in its own
  transmission. Frames behind a held-back repeat may still join the block.

Counts (`transmissions`, `frames`, `dropped_stale`, `dropped_too_large`) are what the vehicle's
`app-<id>.json` reports: transmissions are MAC PDUs on air, frames the application messages in them.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

STALE_FRAME_MS = 100  # an application frame not on air after this long is dropped


@dataclass(frozen=True)
class Transmission:
    """What one granted subframe carries: the frames, in order, and the ms the oldest was made."""

    created_ms: int
    frames: tuple[bytes, ...]


class Outbox:
    """Frames waiting for the MAC; `take` once per ms with that ms's new frames."""

    def __init__(self, capacity_bytes: int, latency_ms: int = 0, stale_ms: int = STALE_FRAME_MS, name: str = "vehicle"):
        self.capacity_bytes = capacity_bytes
        self.latency_ms = latency_ms
        self.stale_ms = stale_ms
        self.name = name
        self._waiting: list[tuple[int, int, bytes]] = []  # (ready ms, made ms, frame), in the order made
        self._leftover = False  # the last transmission left ready frames behind
        self.transmissions = 0
        self.frames = 0
        self.dropped_stale = 0
        self.dropped_too_large = 0

    def __len__(self) -> int:
        return len(self._waiting)

    def take(self, k: int, frames, mac) -> tuple[Transmission, object] | tuple[None, None]:
        """(transmission, grant) for ms k, or (None, None): `frames` made in ms k join the outbox, the MAC
        (node.mac.SpsMac) is asked for a grant, and a granted subframe carries what fits."""
        if not frames and not self._waiting:  # most ms: nothing to send, the MAC is only told the time
            self._leftover = False
            mac.grant(k, None)
            return None, None
        kept = [e for e in self._waiting if e[1] > k - self.stale_ms]
        self.dropped_stale += len(self._waiting) - len(kept)
        ready_at = k + self.latency_ms
        self._waiting = waiting = kept + [(ready_at, k, f) for f in frames]
        ready = [e for e in waiting if e[0] <= k]  # a prefix: entries join in order, all with the same latency
        arrived = self._leftover or any(e[0] == k for e in ready)
        self._leftover = False
        grant = mac.grant(k, sum(len(e[2]) for e in ready) if arrived and ready else None)
        if grant is None or not ready:
            return None, None
        taken, size, carried = [], 0, set()
        for i, (_, _, f) in enumerate(ready):
            if f in carried:
                continue  # a repeat: it waits for a transmission of its own
            if size + len(f) > self.capacity_bytes:
                break
            taken.append(i)
            carried.add(f)
            size += len(f)
        if not taken:  # a frame larger than the transport block can never go: drop it, say so
            print(f"{self.name}: dropped a {len(ready[0][2])}-byte frame larger than the "
                  f"{self.capacity_bytes}-byte transport block (traffic.mcs)", file=sys.stderr)
            self.dropped_too_large += 1
            del waiting[0]
            self._leftover = len(waiting) > 0 and waiting[0][0] <= k
            return None, None
        created = min(ready[i][1] for i in taken)
        out = Transmission(created, tuple(ready[i][2] for i in taken))
        for i in reversed(taken):
            del waiting[i]
        self._leftover = any(e[0] <= k for e in waiting)
        self.transmissions += 1
        self.frames += len(taken)
        return out, grant
