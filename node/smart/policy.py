"""A trained SMART policy as plain arrays: the DDPG actor (an MLP with ReLU hidden layers and a tanh
output in [-1, 1]) evaluated with numpy, so a vehicle needs no torch; the source transmits when the
output is > 0 (tanh is monotonic: when the last layer's pre-activation is > 0).

What the policy sees (`observation`): the paper's state x = [s, s_hat] (Sec. 3) through what matters to
the cost, the observed status minus the estimate the destination holds, for d and v, and the
acceleration: (d - d_hat, v - v_hat, a), scaled by OBSERVATION_SCALE (tenths of a metre and of a m/s,
the threshold test's scale) so the network's inputs are of order one.

File format (`save`, `load`): one .npz per auxiliary cost, m-<m>.npz: the layers' weights w0, b0, w1,
b1, ... (w_i of shape (out, in), as torch's Linear stores them), `m`, and `meta` (a JSON string: how it
was trained). A PolicyBank is a directory of them, one per grid point of SmartConfig.grid.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

OBSERVATION_SCALE = (10.0, 10.0, 1.0)
_SCALE = np.array(OBSERVATION_SCALE)


def observation(observed, estimate) -> np.ndarray:
    """The policy's input for a check: (d - d_hat, v - v_hat, a) of the observed status and the estimate
    both ends hold, scaled (float64, shape (3,))."""
    return np.array((observed[0] - estimate[0], observed[1] - estimate[1], observed[2])) * _SCALE


def policy_file(directory: Path, m: float) -> Path:
    """Where the policy of auxiliary cost m lives in a policy directory."""
    return Path(directory) / f"m-{m:g}.npz"


class Policy:
    """One auxiliary cost's actor: `decide(observed, estimate)` is the source's send decision."""

    def __init__(self, weights: list[tuple[np.ndarray, np.ndarray]], m: float, meta: dict | None = None):
        if not weights:
            raise ValueError("a policy needs at least one layer")
        n_in = 3
        for i, (w, b) in enumerate(weights):
            if w.ndim != 2 or w.shape[1] != n_in or b.shape != (w.shape[0],):
                raise ValueError(f"layer {i}: weights {w.shape} and bias {b.shape} do not take {n_in} inputs")
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ValueError(f"layer {i}: weights are not finite")
            n_in = w.shape[0]
        if n_in != 1:
            raise ValueError(f"the last layer has {n_in} outputs, a policy has one (the action)")
        self.weights = [(np.ascontiguousarray(w, np.float64), np.ascontiguousarray(b, np.float64)) for w, b in weights]
        self.m = float(m)
        self.meta = meta or {}

    def action(self, x: np.ndarray) -> float:
        """The actor's pre-tanh output for an observation (> 0: transmit)."""
        *hidden, (w, b) = self.weights
        for wh, bh in hidden:
            x = np.maximum(wh @ x + bh, 0.0)
        return float(w[0] @ x + b[0])

    def decide(self, observed, estimate) -> bool:
        """Transmit the observed status in this check? (Source.step's `decide`)."""
        return self.action(observation(observed, estimate)) > 0.0

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {}
        for i, (w, b) in enumerate(self.weights):
            arrays[f"w{i}"], arrays[f"b{i}"] = w, b
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, m=self.m, meta=json.dumps(self.meta), **arrays)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path) -> "Policy":
        """A policy file; ValueError naming the file and what is wrong with it."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                n = sum(1 for name in data.files if name.startswith("w"))
                weights = [(data[f"w{i}"], data[f"b{i}"]) for i in range(n)]
                return cls(weights, float(data["m"]), json.loads(str(data["meta"])))
        except FileNotFoundError:
            raise
        except (OSError, KeyError, ValueError) as error:
            raise ValueError(f"{path}: not a SMART policy file ({error})") from None


class PolicyBank:
    """The policies of every grid point of an auxiliary-cost grid (Algorithm 1, phase 2's database);
    `at(m)` is the one a source uses when its supervision node sets m: the nearest grid point's."""

    def __init__(self, policies: dict[float, Policy]):
        if not policies:
            raise ValueError("a policy bank needs at least one policy")
        self.grid = np.array(sorted(policies))
        self._policies = [policies[m] for m in self.grid.tolist()]

    @classmethod
    def load(cls, directory: Path, grid) -> "PolicyBank":
        """The policy of every m of `grid` from `directory`; FileNotFoundError naming the missing file and
        the command that makes them."""
        missing = [m for m in grid if not policy_file(directory, m).exists()]
        if missing:
            raise FileNotFoundError(f"{policy_file(directory, missing[0])}: no SMART policy for m = {missing[0]:g} "
                                    f"({len(missing)} of {len(grid)} missing); `hil smart train SCENARIO` makes them")
        return cls({m: Policy.load(policy_file(directory, m)) for m in grid})

    def at(self, m: float) -> Policy:
        return self._policies[int(np.argmin(np.abs(self.grid - m)))]
