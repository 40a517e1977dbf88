"""SmartConfig: every SMART hyper-parameter the paper leaves open (Sec. 3, Algorithm 1), with our values.

The paper names m_min, m_max, m_int (the step of the grid of trained auxiliary costs), evaInt and the
cost-change threshold delta of Algorithm 1, and DDPG (Lillicrap et al.) as the learner; it gives no
values. Ours:

- The cost. Per ms, the l1 status error |d - d_hat| + |v - v_hat| (m + m/s, the norm of the threshold
  test, eq. "Transmit") between the true status and the estimate the destination holds; a transmission
  decided by the policy costs m on top, in the same units (error x ms): a status packet is worth
  sending when it saves more than m of error summed over the ms that follow.
- The grid, arithmetic as Algorithm 1 writes it: [m_min, m_min + m_step, ..., m_max]; default 2:2:20
  (10 policies); a source uses the policy of the grid point nearest its current m. Algorithm 1 starts every source
  at m_max; `initial_m` overrides it (the x axis of the paper's Fig. "thres").
- evaInt = `eval_interval_ms` = 1000 ms (one correction period: the supervision node then expects one
  correction per follower); delta = `cost_delta_m` = 0.02 m on the supervision node's cost, the standard
  deviation of its followers' gap error (recovered gap minus desired gap) over the interval.
- The learner: stable-baselines3's DDPG, actor and critic MLPs of `hidden` = (64, 64), learning rate
  1e-3, discount `gamma` = 0.99 per check (10 ms: a horizon of ~1 s, the correction period; the
  paper's average-cost criterion approximated by discounting), Gaussian exploration noise of std 0.3 on
  the action in [-1, 1] (the source transmits when the actor's output is > 0), `training_steps` = 20 000
  checks per m, episodes of `episode_checks` = 500 checks (5 s of a status trace).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

MAX_POLICIES = 100


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _whole(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


@dataclass(frozen=True)
class SmartConfig:
    """SMART's auxiliary-cost grid, Algorithm 1's adaptation and the DDPG training (the [smart] table)."""

    m_min: float = 2.0
    m_max: float = 20.0
    m_step: float = 2.0  # Algorithm 1's m_int
    initial_m: float = -1.0  # -1: m_max, as Algorithm 1 initialises
    adaptive: bool = True  # False: m stays at initial_m (the paper's "fixed auxiliary cost")
    eval_interval_ms: int = 1000  # Algorithm 1's evaInt
    cost_delta_m: float = 0.02  # Algorithm 1's delta, on the std of the gap error (m)
    policy_dir: str = ""  # "": <scenario file stem>.smart/ next to the scenario file
    hidden: tuple[int, ...] = (64, 64)
    learning_rate: float = 1e-3
    gamma: float = 0.99
    action_noise: float = 0.3
    training_steps: int = 20_000
    episode_checks: int = 500
    training_seed: int = 0

    def __post_init__(self) -> None:
        checks = (
            ("m_min", _number(self.m_min) and self.m_min >= 0, "must be a finite number >= 0"),
            ("m_max", _number(self.m_max) and self.m_max >= self.m_min, "must be a finite number >= m_min"),
            ("m_step", _number(self.m_step) and self.m_step > 0, "must be a finite number > 0"),
            ("initial_m", _number(self.initial_m) and (self.initial_m == -1 or self.m_min <= self.initial_m <= self.m_max),
             "must be -1 (m_max) or in [m_min, m_max]"),
            ("adaptive", isinstance(self.adaptive, bool), "must be true or false"),
            ("eval_interval_ms", _whole(self.eval_interval_ms) and self.eval_interval_ms >= 10,
             "must be an integer >= 10"),
            ("cost_delta_m", _number(self.cost_delta_m) and self.cost_delta_m >= 0, "must be a finite number >= 0"),
            ("policy_dir", isinstance(self.policy_dir, str), "must be a path"),
            ("hidden", isinstance(self.hidden, tuple) and 1 <= len(self.hidden) <= 4
             and all(_whole(n) and 1 <= n <= 1024 for n in self.hidden), "must be 1-4 layer sizes in 1..1024"),
            ("learning_rate", _number(self.learning_rate) and 0 < self.learning_rate < 1, "must be in (0, 1)"),
            ("gamma", _number(self.gamma) and 0 < self.gamma < 1, "must be in (0, 1)"),
            ("action_noise", _number(self.action_noise) and self.action_noise >= 0, "must be a finite number >= 0"),
            ("training_steps", _whole(self.training_steps) and self.training_steps >= 100, "must be an integer >= 100"),
            ("episode_checks", _whole(self.episode_checks) and self.episode_checks >= 10, "must be an integer >= 10"),
            ("training_seed", _whole(self.training_seed) and self.training_seed >= 0, "must be an integer >= 0"),
        )
        for name, ok, message in checks:
            if not ok:
                raise ValueError(f"{name}: {message} (got {getattr(self, name)!r})")
        n = (self.m_max - self.m_min) / self.m_step
        if abs(n - round(n)) > 1e-9 or round(n) + 1 > MAX_POLICIES:
            raise ValueError(f"m_step: (m_max - m_min) / m_step must be a whole number below {MAX_POLICIES} "
                             f"(got ({self.m_max} - {self.m_min}) / {self.m_step} = {n:g})")

    @property
    def grid(self) -> tuple[float, ...]:
        """The auxiliary costs policies are trained for: m_min:m_step:m_max (Algorithm 1, phase 2)."""
        n = round((self.m_max - self.m_min) / self.m_step)
        return tuple(round(self.m_min + i * self.m_step, 12) for i in range(n + 1))

    @property
    def start_m(self) -> float:
        """The auxiliary cost every source starts with (Algorithm 1: m_max)."""
        return self.m_max if self.initial_m == -1 else self.initial_m
