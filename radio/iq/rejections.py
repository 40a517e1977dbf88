"""Counting rejected messages with bounded logging: a peer that sends garbage at line rate must not
fill the disk or the terminal with one line per message.

Every rejection is counted by reason (the counts are exact and go into the results files); only the
first `LOG_FIRST` of each reason are logged in full, then every `LOG_EVERY`-th with the running count.
"""
from __future__ import annotations

from typing import Callable

LOG_FIRST = 10
LOG_EVERY = 1000


class RejectionLog:
    """`reject(reason, message)`: count it under `reason`; log it if it is among the first LOG_FIRST of
    that reason or a multiple of LOG_EVERY. `counts` is {reason: n}; `logged` the lines written."""

    def __init__(self, log: Callable[[str], None], first: int = LOG_FIRST, every: int = LOG_EVERY):
        if first < 0 or every < 1:
            raise ValueError(f"need first >= 0 and every >= 1, got {first}, {every}")
        self._log = log
        self.first = first
        self.every = every
        self.counts: dict[str, int] = {}
        self.logged = 0

    def __call__(self, reason: str, message: str) -> None:
        n = self.counts.get(reason, 0) + 1
        self.counts[reason] = n
        if n <= self.first:
            self._log(message + (f" (further '{reason}' rejections are logged every {self.every}th)"
                                 if n == self.first else ""))
        elif n % self.every == 0:
            self._log(f"{message} ({n} '{reason}' rejections so far)")
        else:
            return
        self.logged += 1
