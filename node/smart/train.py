"""DDPG training of SMART's policies, one per auxiliary cost (Algorithm 1, phase 2), with
stable-baselines3 on the CPU build of torch: the maintained implementation of Lillicrap et al.'s DDPG
(the paper's learner), not a hand-written one. Training only: runs load the actor as arrays
(node.smart.policy) and never import torch.

Reproducible: the environment, the action noise and torch are seeded from SmartConfig.training_seed and
m, and torch runs on one thread (its CPU kernels are then deterministic), so the same traces, config
and m give the same policy file bit for bit.
"""
from __future__ import annotations

import time
import zlib

import numpy as np

from node.predictive import PredictiveConfig
from node.smart.config import SmartConfig
from node.smart.env import SingleSourceEnv
from node.smart.policy import Policy


def train_policy(traces, m: float, smart: SmartConfig, predictive: PredictiveConfig | None = None,
                 steps: int | None = None, loss: float = 0.0) -> Policy:
    """The DDPG actor trained on the single-source problem with auxiliary cost m, as a Policy."""
    import torch
    from stable_baselines3 import DDPG
    from stable_baselines3.common.noise import NormalActionNoise

    steps = smart.training_steps if steps is None else steps
    seed = (smart.training_seed * 1_000_003 + zlib.crc32(f"{m:g}".encode())) % (1 << 31)
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    env = SingleSourceEnv(traces, m, predictive, smart.episode_checks, loss)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    model = DDPG("MlpPolicy", env, learning_rate=smart.learning_rate, gamma=smart.gamma, seed=seed, device="cpu",
                 learning_starts=min(1000, steps // 4),
                 action_noise=NormalActionNoise(np.zeros(1), np.full(1, smart.action_noise)),
                 policy_kwargs={"net_arch": list(smart.hidden)}, verbose=0)
    started = time.monotonic()
    model.learn(total_timesteps=steps)
    meta = {"m": m, "steps": steps, "seed": seed, "loss": loss, "hidden": list(smart.hidden),
            "learning_rate": smart.learning_rate, "gamma": smart.gamma, "action_noise": smart.action_noise,
            "episode_checks": smart.episode_checks, "training_s": round(time.monotonic() - started, 1),
            "library": "stable-baselines3 DDPG"}
    return policy_of(model, m, meta)


def policy_of(model, m: float, meta: dict | None = None) -> Policy:
    """A stable-baselines3 DDPG model's actor (Linear/ReLU layers, tanh out) as a Policy."""
    import torch

    layers = [module for module in model.actor.mu if isinstance(module, torch.nn.Linear)]
    weights = [(layer.weight.detach().double().numpy().copy(), layer.bias.detach().double().numpy().copy())
               for layer in layers]
    return Policy(weights, m, meta)


def evaluate(policy: Policy, traces, predictive: PredictiveConfig | None = None, episode_checks: int = 500,
             episodes: int = 4, seed: int = 12345) -> dict:
    """A policy on the single-source problem: the mean error per ms and the status packets it decides to
    send per second (ideal link), over `episodes` episodes."""
    env = SingleSourceEnv(traces, policy.m, predictive, episode_checks)
    error = sent = ms = 0.0
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode)
        error += info["cost"]
        start_k = env.k
        done = False
        while not done:
            send = policy.action(obs.astype(np.float64)) > 0.0
            obs, _, _, done, info = env.step([1.0 if send else -1.0])
            error += info["cost"] - (policy.m if send else 0.0)
            sent += send
        ms += env.k - start_k
    return {"error_per_ms": error / ms, "status_per_s": sent / ms * 1000.0}
