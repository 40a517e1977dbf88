"""SMART's speed (issue 13): one policy decision against the threshold test it replaces (both in this
process, on the same checks), and the DDPG training of one auxiliary cost on the scenario's own traces.

Goals: a decision within 20 us; training one m within 10 minutes on this machine (2 cores; torch on
one thread).

    .venv/bin/python benchmarks/bench_smart.py [--steps 20000] [--m 10]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _timing import median_us  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=None, help="training steps (default smart.training_steps)")
    parser.add_argument("--m", type=float, default=10.0)
    args = parser.parse_args()
    from hil.scenario import load
    from hil.smart import status_traces
    from hil.system import run_system
    from node.predictive import Source
    from node.smart.train import evaluate, train_policy

    overrides = ["fleet.count=1", "run.plots=false"]
    scenario = load(ROOT / "scenarios" / "multi_platoon.toml", overrides)
    with tempfile.TemporaryDirectory() as tmp:
        started = time.monotonic()
        run_system(scenario, Path(tmp) / "run")
        traces = status_traces(Path(tmp) / "run")
        print(f"traces: {len(traces)} followers x {len(traces[0]) / 1000:.0f} s from one platoon of "
              f"{scenario.fleet.size} ({time.monotonic() - started:.0f} s)")
    smart = scenario.smart
    started = time.monotonic()
    policy = train_policy(traces, args.m, smart, scenario.predictive, args.steps)
    train_s = time.monotonic() - started
    figures = evaluate(policy, traces, scenario.predictive, smart.episode_checks)
    print(f"training m = {args.m:g}: {policy.meta['steps']} steps in {train_s:.0f} s ({policy.meta['steps'] / train_s:.0f} "
          f"steps/s; goal 600 s); the policy sends {figures['status_per_s']:.1f} status packets/s, error "
          f"{figures['error_per_ms']:.4f} per ms")
    # The checks the decision sees: observed statuses and estimates off by up to a few tenths.
    rng = np.random.default_rng(0)
    base = traces[0][rng.integers(len(traces[0]), size=1000)]
    estimates = base + rng.normal(0.0, 0.1, base.shape) * [1, 1, 0]
    pairs = [(tuple(o), tuple(e)) for o, e in zip(base.tolist(), estimates.tolist())]
    source = Source(scenario.predictive, 2, 1)
    threshold = median_us(lambda k: [source.exceeds_threshold(o, e) for o, e in pairs], 50) / len(pairs)
    decide = median_us(lambda k: [policy.decide(o, e) for o, e in pairs], 50) / len(pairs)
    print(f"one decision: policy {decide:.2f} us (goal 20), threshold test {threshold:.2f} us "
          f"(x{decide / threshold:.1f}); hidden layers {list(smart.hidden)}")


if __name__ == "__main__":
    main()
