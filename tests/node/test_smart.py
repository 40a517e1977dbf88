"""SMART (paper Sec. 3, Algorithm 1): the single-source environment against hand-worked transitions,
the supervision node against a hand-worked trace with both clamps, trained policies (stable-baselines3
DDPG) that send less at a larger auxiliary cost, the policy files, and bad hyper-parameters named."""
import json

import numpy as np
import pytest

from node.predictive import PredictiveConfig
from node.smart import Policy, PolicyBank, SmartConfig, Supervisor
from node.smart.env import REWARD_SCALE, SingleSourceEnv
from node.smart.policy import OBSERVATION_SCALE, policy_file

QUIET = PredictiveConfig(sensor_noise_std=(0.0, 0.0, 0.0))


def _trace(n_ms, d=5.0, v=20.0, jump_at=None, jump=0.0):
    trace = np.tile([d, v, 0.0], (n_ms, 1))
    if jump_at is not None:
        trace[jump_at:, 0] += jump
    return trace


def test_environment_hand_worked_transitions():
    # Constant status, no sensor noise: the hold model predicts it exactly; a trace of exactly the
    # span of an episode of 10 checks (121 ms), so the episode starts at its ms 0. Slot 0 is a correction
    # (k % T_correction == 0, forced), slots 1-9 no check, slot 10 the first decision.
    checks = 10
    env = SingleSourceEnv([_trace(121, jump_at=15, jump=0.5)], m=3.0, config=QUIET, episode_checks=checks)
    obs, info = env.reset(seed=0)
    assert env.k == 10 and info["cost"] == 0.0
    np.testing.assert_array_equal(obs, [0.0, 0.0, 0.0])
    # Silent at 10: the gap jumps 0.5 m at ms 15, so ms 15..19 each cost 0.5 (l1 over d, v): 2.5.
    obs, reward, terminated, truncated, info = env.step([-0.2])
    assert env.k == 20 and info["cost"] == pytest.approx(2.5) and not info["sent"]
    assert reward == pytest.approx(-2.5 / REWARD_SCALE)
    np.testing.assert_allclose(obs, [0.5 * OBSERVATION_SCALE[0], 0.0, 0.0])
    # Transmit at 20: the estimate is re-anchored on the true status, ms 20..29 cost nothing, plus m.
    obs, reward, terminated, truncated, info = env.step([0.7])
    assert info["sent"] and info["cost"] == pytest.approx(3.0) and reward == pytest.approx(-3.0 / REWARD_SCALE)
    np.testing.assert_array_equal(obs, [0.0, 0.0, 0.0])
    assert env.source.sent["status"] == 1 and env.source.sent["correction"] == 1
    # The destination holds what the source believes it holds (the ideal link delivers in ms k + 1).
    assert env.destination.estimate(1, env.k)[0] == pytest.approx(5.5)
    for _ in range(checks - 3):
        assert not env.step([-1.0])[3]
    assert env.step([-1.0])[3]  # truncated after episode_checks decisions


def test_environment_rejects_bad_input():
    with pytest.raises(ValueError, match="traces"):
        SingleSourceEnv([np.zeros((5, 2))], 1.0)
    with pytest.raises(ValueError, match="covers an episode"):
        SingleSourceEnv([_trace(100)], 1.0, episode_checks=500)
    with pytest.raises(ValueError, match="loss"):
        SingleSourceEnv([_trace(6000)], 1.0, loss=1.0)


def test_algorithm_1_hand_worked_trace_with_both_clamps():
    s = Supervisor(SmartConfig(m_min=2, m_max=6, m_step=2, initial_m=4, cost_delta_m=0.1))
    trace = [((1.0, 5), 4),  # the first interval only sets costPrev
             ((1.5, 7), 6),  # cost up by more than delta, collisions up: m + m_int
             ((2.0, 9), 6),  # again: clamped at m_max (the paper's max{m + m_int, m_max} would not clamp)
             ((2.05, 3), 6),  # |cost - costPrev| < delta: unchanged
             ((1.5, 3), 4),  # cost down: m - m_int
             ((2.5, 2), 2),  # cost up but collisions down: the else branch, m - m_int
             ((1.0, 2), 2)]  # down again: clamped at m_min
    for (cost, collisions), m in trace:
        assert s.evaluate(cost, collisions) == m
    fixed = Supervisor(SmartConfig(m_min=2, m_max=6, m_step=2, initial_m=4, adaptive=False))
    assert [fixed.evaluate(c, n) for (c, n), _ in trace] == [4] * len(trace)


def test_supervisor_interval_cost_is_the_std_of_the_gap_error():
    s = Supervisor(SmartConfig(eval_interval_ms=100))
    assert s.m == 20.0  # Algorithm 1 starts at m_max
    for e in (1.0, 3.0, float("nan")):  # a NaN (no estimate) is not a sample
        s.gap_error(e)
    s.collision(2)
    assert not s.due(0) and not s.due(50) and s.due(100)
    s.end_interval(100)
    assert s.history == [(100, 1.0, 2, 20.0)]


@pytest.fixture(scope="module")
def trained():
    from node.smart.train import evaluate, train_policy

    t = np.arange(30_000) / 1000
    a = 0.5 * np.sin(2 * np.pi * 0.2 * t)
    traces = [np.stack([5 + 0.2 * np.sin(2 * np.pi * 0.1 * t), 20 + np.cumsum(a) / 1000, a], axis=1)]
    smart = SmartConfig(episode_checks=200)
    policies = {m: train_policy(traces, m, smart, steps=1500) for m in (0.5, 200.0)}
    return traces, policies, {m: evaluate(p, traces, episode_checks=200) for m, p in policies.items()}


def test_a_policy_at_large_m_sends_less_than_at_small_m(trained):
    _, _, figures = trained
    small, large = figures[0.5], figures[200.0]
    assert small["status_per_s"] > 5 * max(large["status_per_s"], 0.5)
    assert small["error_per_ms"] < large["error_per_ms"]


def test_training_is_reproducible_and_the_arrays_are_the_sb3_actor(tmp_path, trained):
    import torch
    from stable_baselines3 import DDPG

    from node.smart.train import policy_of, train_policy

    traces, policies, _ = trained
    again = train_policy(traces, 0.5, SmartConfig(episode_checks=200), steps=1500)
    for (w, b), (w2, b2) in zip(policies[0.5].weights, again.weights):
        np.testing.assert_array_equal(w, w2)
        np.testing.assert_array_equal(b, b2)
    model = DDPG("MlpPolicy", SingleSourceEnv(traces, 1.0, episode_checks=200), seed=3, device="cpu",
                 policy_kwargs={"net_arch": [16, 8]})
    policy = policy_of(model, 1.0)
    x = np.random.default_rng(1).standard_normal((50, 3)).astype(np.float32)
    with torch.no_grad():
        expected = model.actor(torch.as_tensor(x)).numpy()[:, 0]
    np.testing.assert_allclose([np.tanh(policy.action(row.astype(np.float64))) for row in x], expected, atol=1e-6)


def test_policy_files_and_bank(tmp_path, trained):
    _, policies, _ = trained
    for m, p in policies.items():
        p.save(policy_file(tmp_path, m))
    bank = PolicyBank.load(tmp_path, [0.5, 200.0])
    assert bank.at(10.0).m == 0.5 and bank.at(150.0).m == 200.0
    loaded = Policy.load(policy_file(tmp_path, 0.5))
    assert loaded.meta["steps"] == 1500 and loaded.meta["library"] == "stable-baselines3 DDPG"
    x = np.array([0.3, -0.2, 0.1])
    assert loaded.action(x) == policies[0.5].action(x)
    with pytest.raises(FileNotFoundError, match=r"m-7\.npz.*hil smart train"):
        PolicyBank.load(tmp_path, [0.5, 7.0])
    bad = tmp_path / "m-9.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="m-9.npz: not a SMART policy file"):
        Policy.load(bad)
    with pytest.raises(ValueError, match="outputs"):
        Policy([(np.ones((2, 3)), np.ones(2))], 1.0)


@pytest.mark.parametrize("override, key", [
    ("smart.m_step=0", "smart.m_step"), ("smart.m_max=1", "smart.m_max"), ("smart.m_step=7", "smart.m_step"),
    ("smart.initial_m=50", "smart.initial_m"), ("smart.hidden=[0]", "smart.hidden"),
    ("smart.eval_interval_ms=5", "smart.eval_interval_ms"), ("smart.gamma=1.0", "smart.gamma"),
    ("smart.training_steps=10", "smart.training_steps"), ("smart.bogus=1", "smart.bogus"),
])
def test_bad_hyper_parameters_are_named(override, key):
    from hil.scenario import ScenarioError, load

    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load("scenarios/multi_platoon.toml", [override])


def test_smart_mode_without_policies_names_the_directory_and_the_command(tmp_path):
    from hil.scenario import ScenarioError, load

    with pytest.raises(ScenarioError, match=r"smart\.policy_dir: no SMART policy .*hil smart train"):
        load("scenarios/multi_platoon.toml", ["app.mode=smart", f'smart.policy_dir="{tmp_path}"'])


def test_aux_cost_frames():
    from node.app import AUX_COST, _AUX_COST, decode_aux_cost, frame, split_frames

    assert split_frames(frame(AUX_COST, _AUX_COST.pack(6.0))) == [(AUX_COST, _AUX_COST.pack(6.0))]
    assert decode_aux_cost(_AUX_COST.pack(6.0)) == 6.0
    with pytest.raises(ValueError, match="'length'"):
        decode_aux_cost(b"\x00" * 4)
    with pytest.raises(ValueError, match="'m'"):
        decode_aux_cost(_AUX_COST.pack(float("nan")))


def test_a_smart_platoon_adapts_m_and_its_followers_follow(tmp_path, trained):
    """A system-level run of one platoon of 8 in app.mode = "smart": the leader's supervision node
    evaluates every interval and its followers end on the leader's m (it rides in the ACCEL packets)."""
    from hil.scenario import load
    from hil.system import run_system

    _, policies, _ = trained
    for m, p in policies.items():
        p.save(policy_file(tmp_path / "policies", m))
    # The grid 0.5:199.5:200 is the two trained points.
    scenario = load("scenarios/multi_platoon.toml", [
        "fleet.count=1", "fleet.size=8", "run.duration_ms=4000", "run.plots=false", "app.mode=smart",
        "smart.m_min=0.5", "smart.m_max=200", "smart.m_step=199.5", "smart.eval_interval_ms=500",
        "smart.cost_delta_m=0.0", f'smart.policy_dir="{tmp_path / "policies"}"'])
    outcome = run_system(scenario, tmp_path / "run")
    assert outcome.exit_code == 0
    leader = json.loads((tmp_path / "run" / "app-1.json").read_text())
    history = leader["supervision"]
    assert [h["ms"] for h in history] == list(range(500, 4000, 500))
    assert all(h["m"] in (0.5, 200.0) for h in history)
    assert len({h["m"] for h in history}) == 2  # with delta = 0 every interval moves m
    for follower in range(2, 9):
        app = json.loads((tmp_path / "run" / f"app-{follower}.json").read_text())
        assert app["mode"] == "smart" and app["smart_m"] == history[-1]["m"]
        assert app["sent"]["status"] > 0
    # Every vehicle through its own stack every ms (VehicleStack.hear, the vehicle processes' path):
    # the same intervals, the same collisions seen (its CRC failures, which the leader's log shows) and
    # the same m.
    run_system(scenario, tmp_path / "single", batched=False)
    assert json.loads((tmp_path / "single" / "app-1.json").read_text())["supervision"] == history
    crc_failures = (tmp_path / "run" / "vehicle-1.csv").read_text().count(",pssch_crc_fail,")
    assert crc_failures > 0 and sum(h["collisions"] for h in history) >= crc_failures


def test_a_smart_runs_scenario_json_loads_again_and_finds_the_shipped_policies(tmp_path):
    """multi_platoon.toml's policies ship with it (scenarios/multi_platoon.smart); a run's resolved
    scenario.json, in the run directory, names them by an absolute path and loads again."""
    from hil.scenario import load

    scenario = load("scenarios/multi_platoon.toml", ["app.mode=smart"])
    assert scenario.smart.policy_dir.endswith("scenarios/multi_platoon.smart") and scenario.smart.policy_dir.startswith("/")
    (tmp_path / "scenario.json").write_text(json.dumps(scenario.to_dict()))
    assert load(json.loads((tmp_path / "scenario.json").read_text())) == scenario
    bank = PolicyBank.load(scenario.smart.policy_dir, scenario.smart.grid)
    assert [p.meta["steps"] for p in bank._policies] == [scenario.smart.training_steps] * len(scenario.smart.grid)


def test_hil_smart_train_on_a_finished_runs_traces(tmp_path, capsys):
    """`hil smart train --traces RUN`: the followers' status logs of a finished run, one policy file per
    m asked for, written when trained; a second call trains nothing; an m off the grid is refused."""
    from hil.cli import main
    from hil.scenario import load
    from hil.system import run_system

    base = ["fleet.count=1", "fleet.size=3", "run.duration_ms=6000", "run.plots=false"]
    run_system(load("scenarios/multi_platoon.toml", base), tmp_path / "run")
    sets = [a for o in [*base, f'smart.policy_dir="{tmp_path / "p"}"', "smart.episode_checks=100"] for a in ("--set", o)]
    args = ["smart", "train", "scenarios/multi_platoon.toml", *sets, "--traces", str(tmp_path / "run"), "--steps", "200"]
    assert main([*args, "--m", "4"]) == 0
    assert "2 follower traces" in capsys.readouterr().out and policy_file(tmp_path / "p", 4.0).exists()
    assert not policy_file(tmp_path / "p", 2.0).exists()
    assert main([*args, "--m", "4"]) == 0 and "every policy of m = 4 is in" in capsys.readouterr().out
    assert main([*args, "--m", "5"]) == 2 and "--m 5: not a point of the grid" in capsys.readouterr().err


def test_a_follower_takes_m_only_from_its_leader_and_counts_a_malformed_one(tmp_path, trained):
    """An AUX_COST frame from another vehicle changes nothing; a malformed one from the leader is an
    error naming the field, counted, and m stays; a valid one switches the policy."""
    from node.app import AUX_COST, _AUX_COST, AppConfig, VehicleApp
    from node.control import Cacc

    _, policies, _ = trained
    for m, p in policies.items():
        p.save(policy_file(tmp_path, m))
    smart = SmartConfig(m_min=0.5, m_max=200, m_step=199.5, policy_dir=str(tmp_path))
    app = VehicleApp(AppConfig("smart", 1, (1, 2), cacc=Cacc(5.0, (-2.94, 4.0)), smart=smart), 2, 7)
    assert app.m == 200.0
    app.on_frame(0, AUX_COST, _AUX_COST.pack(0.5), 9)  # not its leader
    assert app.m == 200.0
    for body, field_name in ((b"\x00" * 3, "'length'"), (_AUX_COST.pack(-1.0), "'m'"), (_AUX_COST.pack(float("inf")), "'m'")):
        with pytest.raises(ValueError, match=field_name):
            app.on_frame(0, AUX_COST, body, 1)
    assert app.m == 200.0 and app.rejected["aux_cost_invalid"] == 3
    app.on_frame(0, AUX_COST, _AUX_COST.pack(3.0), 1)
    assert app.m == 3.0 and app._decide.__self__.m == 0.5  # the policy of the grid point nearest 3


def test_hil_smart_train_refuses_a_run_without_traces_and_keeps_what_an_interrupt_finished(tmp_path, capsys,
                                                                                           monkeypatch):
    """--traces naming a directory with no status logs is an error naming it; a training interrupted
    (Ctrl-C) after its first policy keeps that file, says so and exits 130; a half-written file of a
    killed training (Policy.save's temporary) is not taken for a policy."""
    import node.smart.train as train
    from hil.cli import main

    (tmp_path / "empty").mkdir()
    sets = ["--set", f'smart.policy_dir="{tmp_path / "p"}"', "--set", "smart.episode_checks=100"]
    args = ["smart", "train", "scenarios/multi_platoon.toml", *sets, "--steps", "100"]
    assert main([*args, "--traces", str(tmp_path / "empty")]) == 2
    assert "no follower status logs" in capsys.readouterr().err
    run = tmp_path / "run"
    run.mkdir()
    t = np.arange(3000) / 1000
    (run / "status-2.csv").write_text("k,vehicle,d_m,v_mps,a_mps2,d_hat_m,v_hat_mps,sent\r\n" + "".join(
        f"{k},2,{5 + 0.1 * np.sin(x):.6f},20.000000,0.000000,,,\r\n" for k, x in enumerate(t)))
    real, calls = train.train_policy, []

    def interrupted_after_one(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(train, "train_policy", interrupted_after_one)
    assert main([*args, "--traces", str(run), "--m", "2", "--m", "4"]) == 130
    assert "policies of m = 2 are in" in capsys.readouterr().err
    assert policy_file(tmp_path / "p", 2.0).exists() and not policy_file(tmp_path / "p", 4.0).exists()
    (tmp_path / "p" / "m-4.npz.tmp.npz").write_bytes(b"half")  # a killed save's leftover
    with pytest.raises(FileNotFoundError, match="m-4.npz"):
        PolicyBank.load(tmp_path / "p", [2.0, 4.0])
