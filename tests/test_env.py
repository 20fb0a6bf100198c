"""The twin as standard environments (twin/envs/env.py, twin/envs/gym_env.py,
twin/envs/vector_env.py): dm_env's and Gymnasium's own checks, the vector environment against single
ones bit for bit, seeded domain randomisation, and the shield over an agent's volts."""

from __future__ import annotations

import math
import subprocess
import sys
import unittest

import gymnasium
import numpy as np
import pytest
from dm_env import test_utils
from gymnasium.utils.env_checker import check_env

from controller.params import Params, ParamError
from controller.randomise import Randomisation, fit_intervals, load_randomisation
from twin.envs.env import TASKS, environment
from twin.envs.gym_env import IDS, RigEnv
from twin.envs.vector_env import RigVectorEnv

from tests.common import ROOT

P = Params()


class BalanceEnvironmentTest(test_utils.EnvironmentTestMixin):
    """dm_env's conformance checks (specs, time steps, a whole episode)."""

    task = "balance"

    def make_object_under_test(self):
        return environment(self.task, time_limit=1.0, true_state=True, random=0)

    def make_action_sequence(self):
        for _ in range(120):  # past the 1 s limit: the episode ends and restarts
            yield np.array([3.0])


class TestBalanceEnvironment(BalanceEnvironmentTest, unittest.TestCase):
    pass


class TestSwingupEnvironment(BalanceEnvironmentTest, unittest.TestCase):
    task = "swingup"


@pytest.mark.parametrize("task", list(TASKS))
def test_gymnasium_check_env_passes(task):
    env = gymnasium.make(f"twin.envs.gym_env:{IDS[task]}").unwrapped
    with pytest.warns(UserWarning):  # its advice on the unnormalised volts and the bounds
        check_env(env, skip_render_check=True)


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    a, b = RigEnv("swingup", time_limit=1.0), RigEnv("swingup", time_limit=1.0)
    runs = []
    for env, seed in ((a, 3), (b, 3), (b, 4)):
        obs, _ = env.reset(seed=seed)
        trace = [obs]
        for _ in range(40):
            trace.append(env.step([2.0])[0])
        runs.append(np.array(trace))
    assert (runs[0] == runs[1]).all() and not (runs[0] == runs[2]).all()
    with pytest.raises(RuntimeError, match="call reset"):
        for _ in range(20):  # past the 1 s limit
            b.step([0.0])


def test_the_observation_is_the_rigs_view_and_the_truth_is_an_extra():
    """The estimate is quantised counts at 50 Hz: x on the encoder's grid, theta on its
    grid; the true state differs from it and is only in the info."""
    env = RigEnv(true_state=True, time_limit=1.0)
    obs, info = env.reset(seed=0)
    for _ in range(10):
        obs, _, _, _, info = env.step([4.0])
    assert obs[0] / P.x_resolution == pytest.approx(round(obs[0] / P.x_resolution), abs=1e-6)
    assert not np.array_equal(obs, info["true_state"])
    assert obs == pytest.approx(info["true_state"], abs=0.05)
    assert env.dm.physics.cart_position() == info["true_state"][0]


def test_falling_terminates_and_the_time_limit_truncates():
    env = RigEnv("balance", time_limit=10.0)
    env.reset(seed=0)
    for k in range(500):  # no control: the rod falls out of the LQR region
        obs, reward, terminated, truncated, _ = env.step([0.0])
        if terminated or truncated:
            break
    assert terminated and not truncated and abs(obs[2]) >= P.switch_angle and 0 <= reward <= 1
    swing = RigEnv("swingup", time_limit=0.5)
    swing.reset(seed=0)
    ends = [swing.step([0.0])[3] for _ in range(25)]
    assert ends == [False] * 24 + [True]


def test_the_reward_matches_its_closed_form():
    env = RigEnv(true_state=True, time_limit=1.0)
    env.reset(seed=1)
    obs, reward, *_, info = env.step([6.0])
    x, theta, u = obs[0], obs[2], info["volts"]
    upright = (1 + math.cos(theta)) / 2
    centred = (1 + max(0.0, 1 - (x / P.x_limit) ** 2)) / 2
    small = (4 + max(0.0, 1 - (u / P.voltage_limit) ** 2)) / 5
    assert reward == pytest.approx(upright * centred * small, rel=1e-12)


def test_the_shield_stops_a_full_voltage_agent_before_the_end_stop():
    env = RigEnv("swingup", true_state=True, time_limit=5.0)
    env.reset(seed=0)
    xs = [env.step([24.0])[4]["true_state"][0] for _ in range(250)]
    assert max(xs) < P.x_limit and max(xs) > P.x_limit - P.brake_zone
    assert env.dm.physics.data.qpos[0] < P.x_limit


RANDOM = Randomisation((("cart_friction", 0.9, 1.5), ("motor_gain", 0.55, 0.7)))


@pytest.mark.parametrize("task", ["balance", "kick"])
def test_the_vector_env_equals_single_envs_bit_for_bit(task):
    """Same seeds, same actions, randomised parameters, episodes that end and autoreset:
    every observation, reward, termination and truncation is equal (==)."""
    n, seed = 4, 10
    venv = RigVectorEnv(n, task, randomisation=RANDOM, time_limit=6.0)
    singles = [RigEnv(task, randomisation=RANDOM, time_limit=6.0) for _ in range(n)]
    vobs, _ = venv.reset(seed=seed)
    assert (vobs == np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])).all()
    rng, K = np.random.default_rng(0), np.array([-10.0, -16.0, -74.0, -14.8])
    ended, resets = [False] * n, 0
    for _ in range(700):
        actions = np.clip(-(vobs @ K) + rng.normal(0.0, 3.0, n), -24.0, 24.0)
        vobs, vrew, vterm, vtrunc, _ = venv.step(actions[:, None])
        for i, env in enumerate(singles):
            if ended[i]:  # the vector env's next-step autoreset
                got, ended[i], resets = (env.reset()[0], 0.0, False, False), False, resets + 1
            else:
                obs, rew, term, trunc, _ = env.step([actions[i]])
                got, ended[i] = (obs, rew, term, trunc), term or trunc
            assert (got[0] == vobs[i]).all()
            assert got[1:] == (vrew[i], vterm[i], vtrunc[i])
    assert resets >= n  # every sub-env ended at least once, and restarted the same


def test_the_vector_env_refuses_to_randomise_what_its_rigs_share():
    with pytest.raises(ValueError, match="latency"):
        RigVectorEnv(2, randomisation=Randomisation((("latency", 0.0, 0.01),)))


def test_randomisation_is_seeded_and_stays_in_its_ranges():
    draws = [RANDOM.draw(P, np.random.default_rng(s)) for s in (0, 0, 1)]
    assert draws[0] == draws[1] and draws[0] != draws[2]
    for d in draws:
        assert 0.9 <= d.cart_friction <= 1.5 and 0.55 <= d.motor_gain <= 0.7
        assert d.rod_mass == P.rod_mass


def test_randomisation_file_takes_ranges_fractions_and_a_fits_intervals(tmp_path):
    (tmp_path / "fit.toml").write_text(
        "# identified by scripts/identify.py\n"
        "motor_gain = 0.6244  # +/- 0.0031 (95 %)\n"
        "cart_friction = 1.219  # +/- 0.02 (95 %)\n"
        "latency = 0.006  # scanned on the physics-step grid\n"
    )
    (tmp_path / "dr.toml").write_text(
        'fit = "fit.toml"\nfraction = 0.1\nvary = ["rod_mass"]\ncart_friction = [1.0, 1.4]\n'
    )
    assert fit_intervals(tmp_path / "fit.toml") == {
        "motor_gain": pytest.approx((0.6213, 0.6275)),
        "cart_friction": pytest.approx((1.199, 1.239)),
    }
    r = dict((n, (lo, hi)) for n, lo, hi in load_randomisation(tmp_path / "dr.toml").ranges)
    assert r["motor_gain"] == pytest.approx((0.6213, 0.6275))  # the fit's interval
    assert r["cart_friction"] == (1.0, 1.4)  # the explicit range wins
    assert r["rod_mass"] == pytest.approx((0.9 * P.rod_mass, 1.1 * P.rod_mass))


def test_a_fits_toml_as_identify_writes_it_gives_every_interval_the_latencys_too(tmp_path):
    """The writer (twin.fitting.fit_report.to_toml) and the reader share one format
    (controller.randomise.fit_line): the latency's comment says how its interval was computed,
    and the reader dropped it."""
    from twin.fitting.fit_report import Fit, to_toml

    fit = Fit(
        "coulomb",
        ("motor_gain", "cart_friction"),
        {"motor_gain": 0.6244, "cart_friction": 1.219, "latency": 0.006},
        {"motor_gain": 0.0031, "cart_friction": 0.02, "latency": 0.002},
        np.eye(2),
        0.31,
        0.33,
        ("chirp0",),
    )
    (tmp_path / "fit.toml").write_text(to_toml([fit], fit))
    assert fit_intervals(tmp_path / "fit.toml") == {
        "motor_gain": pytest.approx((0.6213, 0.6275)),
        "cart_friction": pytest.approx((1.199, 1.239)),
        "latency": pytest.approx((0.004, 0.008)),
    }


@pytest.mark.parametrize(
    "text, words",
    [
        ("bogus = [1, 2]\n", "cannot randomise 'bogus'"),
        ("cart_friction = 3\n", "give a range"),
        ("cart_friction = [2, 1]\n", "low 2.0 > high 1.0"),
        ('vary = ["fallback"]\n', "not a numeric parameter"),
        ("= broken", "randomisation file"),
    ],
)
def test_a_bad_randomisation_file_is_a_clear_error(tmp_path, text, words):
    (tmp_path / "dr.toml").write_text(text)
    with pytest.raises(ParamError, match=words):
        load_randomisation(tmp_path / "dr.toml")


def test_the_ids_work_without_the_module_prefix_and_the_spec_ends_where_the_episode_does():
    """In a fresh process, after ``gymnasium.register_envs(twin.envs.gym_env)`` (Gymnasium's way
    for environment packages), the bare id makes the env; its spec's max_episode_steps is the
    episode's own limit: swing-up (no fall ends it) truncates at exactly that step, 30 s at
    50 Hz, once, as the dm_control time limit says."""
    code = """
import gymnasium
import twin.envs.gym_env
gymnasium.register_envs(twin.envs.gym_env)
env = gymnasium.make("CartPoleRig-Swingup-v0")
env.reset(seed=0)
steps = 0
while True:
    steps += 1
    _, _, terminated, truncated, _ = env.step([0.0])
    if terminated or truncated:
        break
print(env.spec.max_episode_steps, steps, terminated, truncated)
"""
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    limit, steps, terminated, truncated = r.stdout.split()
    assert int(limit) == int(steps) == 1500  # 30 s at 50 Hz
    assert (terminated, truncated) == ("False", "True")


@pytest.mark.parametrize("limit, periods", [(0.05, 3), (0.06, 3), (0.1, 5), (0.101, 6)])
def test_a_time_limit_is_as_many_periods_in_the_loop_and_every_environment(limit, periods):
    """controller.loop.periods_in: a run or an episode ends at the first period whose start
    is the limit or later, as dm_control's time limit does. The vector environment counted
    limit / period (3 periods for 0.05 s) where the loop rounded (2)."""
    from controller.loop import run
    from controller.scenarios import build_controller, get_scenario
    from twin.simrig import SimRig

    with SimRig(P, init=(0.0, 0.0, 0.05, 0.0)) as rig:
        law = build_controller(get_scenario("hold"), P)
        assert len(run(rig, law, limit, P).arrays()["t"]) == periods
    env = environment("balance", P, time_limit=limit)
    env.reset()
    steps = 1
    while not env.step(np.zeros(1)).last():
        steps += 1
    assert steps == periods
    vec = RigVectorEnv(2, "balance", P, time_limit=limit)
    vec.reset(seed=0)
    for k in range(1, periods + 1):
        *_, truncated, _ = vec.step(np.zeros((2, 1)))
        assert bool(truncated.all()) is (k == periods), k
