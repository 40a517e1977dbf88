"""The supervision node of SMART (paper Algorithm 1, phase 3: online auxiliary-cost adaptation).

Each platoon's leader is its followers' supervision node (phase 1: "every destination node is elected";
the leader is our platoons' only destination). Every evaInt ms it compares the cost it observed over
the interval with the previous interval's, and the collisions it could see:

    if cost - costPrev > delta and the collisions increased:  m <- min(m + m_int, m_max)
    elif |cost - costPrev| < delta:                           m unchanged
    else:                                                     m <- max(m - m_int, m_min)
    costPrev <- cost

The paper prints max{m + m_int, m_max} and min{m - m_int, m_min}, which would jump to the bounds at
once and leave [m_min, m_max]; the intent, an adaptation "inside the interval [m_min, m_max]", is the
clamp above, which is what we implement. What the paper leaves open, ours:
- the cost is what the leader can observe without ground truth: the standard deviation of its
  followers' gap error (recovered gap minus desired gap) over every ms of the interval (the paper's
  E for the platoons, Sec. 4: "the standard deviation from the desired distance");
- the collisions are what it can see: PSSCH CRC failures (an SCI decoded, its data not) and expected
  packets that did not arrive (each follower's periodic correction, one per T_correction);
- the first interval only sets costPrev (there is no previous cost to compare with).
A pure core: the application feeds it (`gap_error`, `collision`) and asks `evaluate` every interval.
"""
from __future__ import annotations

import math

from node.smart.config import SmartConfig


class Supervisor:
    """Algorithm 1's adaptation of one platoon's auxiliary cost m."""

    def __init__(self, config: SmartConfig):
        self.config = config
        self.m = config.start_m
        self.cost_prev: float | None = None
        self.collisions_prev: int | None = None
        self.history: list[tuple[int, float, int, float]] = []  # (ms, cost, collisions, m after)
        self._n = 0
        self._sum = self._sum2 = 0.0
        self._collisions = 0

    def gap_error(self, error_m: float) -> None:
        """One follower's recovered gap minus the desired gap, in one ms of the interval."""
        if math.isfinite(error_m):
            self._n += 1
            self._sum += error_m
            self._sum2 += error_m * error_m

    def collision(self, count: int = 1) -> None:
        """Collisions seen in the interval: CRC failures, expected packets that did not arrive."""
        self._collisions += count

    def due(self, k: int) -> bool:
        return k > 0 and k % self.config.eval_interval_ms == 0

    def end_interval(self, k: int) -> float:
        """Close the interval ending at ms k: its cost and collisions through `evaluate`; the new m."""
        n = self._n
        cost = math.sqrt(max(self._sum2 / n - (self._sum / n) ** 2, 0.0)) if n else 0.0
        collisions = self._collisions
        self._n, self._sum, self._sum2, self._collisions = 0, 0.0, 0.0, 0
        m = self.evaluate(cost, collisions)
        self.history.append((k, cost, collisions, m))
        return m

    def evaluate(self, cost: float, collisions: int) -> float:
        """One step of Algorithm 1 (the clamp as intended); m after it. Fixed m: never changes."""
        c = self.config
        prev, prev_collisions = self.cost_prev, self.collisions_prev
        self.cost_prev, self.collisions_prev = cost, collisions
        if not c.adaptive or prev is None:
            return self.m
        if cost - prev > c.cost_delta_m and collisions > prev_collisions:
            self.m = min(self.m + c.m_step, c.m_max)
        elif abs(cost - prev) < c.cost_delta_m:
            pass
        else:
            self.m = max(self.m - c.m_step, c.m_min)
        self.m = round(self.m, 12)
        return self.m
