"""The decoupled single-source problem of SMART (paper eq. "c2go") as a gymnasium environment.

Whittle's decoupling prices each transmission with an auxiliary cost m and lets one source decide alone
"as if only itself is updating" (Algorithm 1, phase 2). One step of the environment is one check of
the source (PredictiveConfig.check_every_ms, 10 ms): the agent's action decides whether this check
transmits the observed status, then the source runs on to the next check. Everything in between is
the parallel-communications code the vehicles run, not a copy: node.predictive's Source (sensor noise,
LMS calibrations every T_model with confirmation, corrections every T_correction) and Destination,
joined by an ideal link with the testbed's 1 ms of delivery (TX_k decoded in RX_k, taken in ms k + 1)
that loses each packet with probability `loss` (0: the decoupled problem's own channel).

- Status: a true-status trace (d, v, a) per ms, from a run of the scenario (`hil smart train` reads the
  followers' status logs); each episode starts at a random ms of a random trace.
- Observation: node.smart.policy.observation of (observed status, the estimate both ends hold).
- Action: a number in [-1, 1]; > 0 transmits (DDPG's continuous action made binary).
- Reward: minus the cost of the step, the l1 error |d - d_hat| + |v - v_hat| of the true status against
  the estimate summed over the step's ms, plus m if the action transmitted, divided by `reward_scale`
  (a constant: the optimal policy is unchanged, the critic's targets stay of order one).
The checks that must send (the first, before any estimate) and the correction slots (a correction
replaces the check) take no action: the environment runs through them.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from node.predictive import Destination, PredictiveConfig, Source
from node.smart.policy import observation

REWARD_SCALE = 10.0


class SingleSourceEnv(gym.Env):
    """One source, its destination over an ideal (or lossy) link, and an auxiliary cost m per transmission."""

    metadata = {"render_modes": []}

    def __init__(self, traces: list[np.ndarray], m: float, config: PredictiveConfig | None = None,
                 episode_checks: int = 500, loss: float = 0.0, reward_scale: float = REWARD_SCALE):
        self.config = config or PredictiveConfig()
        self.traces = [np.asarray(t, np.float64) for t in traces]
        check = self.config.check_every_ms
        # The ms an episode may take: its decisions, the check slots corrections take, the last step's ms.
        n_ms = (episode_checks + 1) * check
        span = n_ms + (n_ms // self.config.t_correction_ms + 1) * check + 1
        if not self.traces or any(t.ndim != 2 or t.shape[1] != 3 or not np.all(np.isfinite(t)) for t in self.traces):
            raise ValueError("traces: need one or more finite (ms, 3) arrays of true statuses (d, v, a)")
        if all(len(t) < span for t in self.traces):
            raise ValueError(f"traces: none covers an episode of {episode_checks} checks ({span} ms)")
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss: must be in [0, 1), got {loss!r}")
        self.m, self.loss, self.reward_scale = float(m), float(loss), float(reward_scale)
        self.episode_checks = episode_checks
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._span = span
        self.source = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        rng = self.np_random
        usable = [t for t in self.traces if len(t) >= self._span]
        self.trace = usable[int(rng.integers(len(usable)))]
        self._start = int(rng.integers(len(self.trace) - self._span + 1))
        self.source = Source(self.config, 1, int(rng.integers(1 << 31)))
        self.destination = Destination(self.config)
        self._k = -1
        self._to_destination: list[bytes] = []
        self._to_source: list[bytes] = []
        self._checks = 0
        self.transmissions = 0
        self._check = None
        cost = self._run(None)
        return self._observation(), {"cost": cost}

    @property
    def k(self) -> int:
        """The ms the source is in (the next decision's)."""
        return self._k

    def _true(self, k: int) -> np.ndarray:
        return self.trace[self._start + k]

    def _ms(self, send: bool | None):
        """Finish the ms `observe` began (emit with `send`), deliver, and begin the next ms; the error
        of the ms finished and whether the new one waits for a decision."""
        source, k = self.source, self._k
        if k >= 0:
            for p in source.emit(bool(send)):
                if self.loss == 0.0 or self.np_random.random() >= self.loss:
                    self._to_destination.append(p)
            estimate = source.estimate(k)
            d, v, _ = self._true(k)
            error = abs(d - estimate[0]) + abs(v - estimate[1])
        else:
            error = 0.0
        k += 1
        self._k = k
        # ms k: the destination takes what was sent in k - 1; its confirmations reach the source in k + 1
        arriving, self._to_destination = self._to_destination, []
        confirmations = self.destination.step(k)
        for p in arriving:
            self.destination.on_packet(k, p)
        check = source.observe(k, self._true(k))
        for p in self._to_source:
            source.on_packet(k, p)
        self._to_source = [p for p in confirmations if self.loss == 0.0 or self.np_random.random() >= self.loss]
        return error, check

    def _run(self, send: bool | None) -> float:
        """From the current ms to the next one that asks the agent (running the forced slots); the cost."""
        cost, check = self._ms(send)
        while check is None or check[1] is None:  # no decision, or one that must send
            error, check = self._ms(check is not None)
            cost += error
        self._check = check
        return cost

    def _observation(self) -> np.ndarray:
        return observation(*self._check).astype(np.float32)

    def step(self, action):
        send = bool(np.asarray(action).reshape(-1)[0] > 0.0)
        self.transmissions += send
        cost = self._run(send) + (self.m if send else 0.0)
        self._checks += 1
        truncated = self._checks >= self.episode_checks
        return self._observation(), -cost / self.reward_scale, False, truncated, {"cost": cost, "sent": send}
