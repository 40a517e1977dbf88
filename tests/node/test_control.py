"""Controllers against control theory: Rajamani's CACC weights and string stability, gap keeping's
steady-state error."""
import math

import numpy as np
import pytest

from node.control import Cacc, GapKeeping


def test_cacc_weights_are_rajamanis_for_plexes_parameters():
    # Rajamani (Vehicle Dynamics and Control, §7) with Plexe's C1 = 0.5, xi = 1, omega_n = 0.2 rad/s
    assert Cacc(10.0, (-2.94, 4.0)).weights == pytest.approx((-0.04, -0.3, -0.1, 0.5, 0.5))


def simulate_platoon(n_followers=5, seconds=40.0, control_ms=10, lag_s=0.5):
    """Ideal information (every vehicle's true state), 1 ms steps, the leader on the paper's
    highway profile, followers whose actual acceleration lags the desired one (first-order, Plexe's
    engine lag of 0.5 s: without a lag the feed-forward terms make every error zero and nothing is
    tested); returns each follower's max |gap error|."""
    dt = 1e-3
    leader_speed = lambda t: np.interp(t, [0, 5, 15, 20, 35], [10, 22.2, 22.2, 9.7, 22.2])
    cacc = Cacc(10.0, (-10.0, 10.0))  # limits wide: string stability is a property of the linear law
    x = -np.arange(n_followers + 1) * 15.0  # 5 m cars, 10 m gaps
    v = np.full(n_followers + 1, 10.0)
    a_des = np.zeros(n_followers + 1)
    a_actual = np.zeros(n_followers + 1)
    worst = np.zeros(n_followers)
    for k in range(int(seconds / dt)):
        t = k * dt
        a_leader = (leader_speed(t + dt) - leader_speed(t)) / dt
        if k % control_ms == 0:
            a_des[0] = a_leader
            for n in range(1, n_followers + 1):
                gap = x[n - 1] - 5.0 - x[n]
                a_des[n] = cacc.accel(gap, v[n], v[n - 1], v[0], a_des[n - 1], a_des[0])
        a_actual[1:] += (a_des[1:] - a_actual[1:]) * dt / lag_s
        a = a_actual.copy()
        a[0] = a_leader
        x += v * dt + 0.5 * a * dt**2
        v += a * dt
        worst = np.maximum(worst, np.abs(x[:-1] - 5.0 - x[1:] - 10.0))
    return worst


def test_cacc_is_string_stable_through_the_papers_profile():
    worst = simulate_platoon()
    assert 0.5 < worst[0] < 4.0  # the leader's ramps through a 0.5 s lag: ~3 m for the first follower
    assert np.all(np.diff(worst) < 0)  # errors shrink down the platoon: string stable


def test_gap_keeping_settles_at_accel_over_gain_on_a_ramp():
    # e'' + k_speed e' + k_gap e = a_leader: steady state e = a / k_gap
    control = GapKeeping(10.0, 0.45, 1.2, (-10.0, 10.0))
    dt, gap, dv = 1e-3, 10.0, 0.0
    for _ in range(30_000):
        a = control.accel(gap, 0.0, dv)  # follower speed 0 + relative speed dv
        dv += (1.0 - a) * dt  # leader accelerates at 1 m/s^2
        gap += dv * dt
    assert gap - 10.0 == pytest.approx(1.0 / 0.45, abs=1e-3)


def test_controllers_clip_to_the_limits_and_ignore_a_missing_front():
    assert GapKeeping(10.0, 0.45, 1.2, (-2.94, 4.0)).accel(100.0, 0.0, 30.0) == 4.0
    assert GapKeeping(10.0, 0.45, 1.2, (-2.94, 4.0)).accel(math.nan, 0.0, 0.0) == 0.0
    assert Cacc(10.0, (-2.94, 4.0)).accel(0.0, 30.0, 0.0, 0.0, 0.0, 0.0) == -2.94
