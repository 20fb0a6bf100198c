"""A user's policy in place of the laws (controller/policy.py): loading, the observation
vector, and the shield that overrides it on the twin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.estimator import Observation
from controller.modes import BRAKE, POLICY
from controller.params import Params
from controller.policy import (
    OBSERVATION,
    LinearPolicy,
    PolicyController,
    load_policy,
    observation_vector,
    shielded,
)
from controller.supervisor import Supervisor
from twin.scenarios import run_scenario

P = Params()


def test_the_observation_vector_is_the_estimate_in_the_documented_order():
    obs = Observation(0.5, 0.1, -0.2, 0.03, 0.4)
    assert observation_vector(obs).tolist() == [0.1, -0.2, 0.03, 0.4]
    assert OBSERVATION == ("x", "x_dot", "theta", "theta_dot")
    batch = Observation(np.zeros(3), np.arange(3.0), np.ones(3), np.full(3, 2.0), np.zeros(3))
    assert observation_vector(batch).shape == (3, 4)
    assert observation_vector(batch)[:, 0].tolist() == [0.0, 1.0, 2.0]


def test_a_linear_policy_with_the_lqr_gains_commands_the_lqr_law():
    """-K . obs is eq. (13) without the dither: the Supervisor's LQR with zero amplitude."""
    sup = Supervisor(P.replace(dither_amplitude=0.0))
    policy = PolicyController(LinearPolicy(sup.K))
    rng = np.random.default_rng(0)
    for x, x_dot, theta, theta_dot in rng.uniform(-0.05, 0.05, size=(50, 4)):
        obs = Observation(0.0, x, x_dot, theta, theta_dot)
        u, mode = policy(obs)
        expected = -(sup.K[0] * x + sup.K[1] * x_dot + sup.K[2] * theta + sup.K[3] * theta_dot)
        assert mode == POLICY
        assert u == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert u == sup(obs)[0]  # one law: controller.laws.lqr


@pytest.mark.parametrize("K", [[1, 2, 3], [1, 2, math.nan, 4]])
def test_a_linear_policy_rejects_bad_gains(K):
    with pytest.raises(ValueError, match="4 finite gains"):
        LinearPolicy(K)


def test_load_policy_takes_a_module_or_a_file(tmp_path):
    assert load_policy("math:cos") is math.cos
    path = tmp_path / "mine.py"
    path.write_text("def policy(obs):\n    return 1.5\n")
    assert load_policy(f"{path}:policy")(None) == 1.5


@pytest.mark.parametrize(
    "spec, words",
    [
        ("nocolon", "give module:callable"),
        ("no_such_module_xyz:f", "cannot import no_such_module_xyz"),
        ("math:nothing_here", "no callable 'nothing_here'"),
        ("math:pi", "no callable 'pi'"),
        ("/nonexistent/p.py:policy", "no file"),
    ],
)
def test_load_policy_errors_say_what_was_wrong(spec, words):
    with pytest.raises(ValueError, match=words):
        load_policy(spec)


def test_the_shield_stops_a_full_voltage_policy_before_an_end_stop():
    """A policy that commands +24 V at all times: the voltage cap holds it at the limit, the
    rail braking takes over near +X and the cart never reaches the stop."""
    metrics, log = run_scenario("hold", P, controller=shielded(lambda obs: 24.0, P))
    a = log.arrays()
    assert metrics["true_endstop_hits"] == 0 and metrics["true_max_abs_x"] < P.x_limit
    assert set(a["mode"]) == {POLICY, BRAKE}
    assert max(a["u"]) == P.voltage_limit * 255 / 256  # the largest duty, until the brake
    assert a["x"].max() > P.x_limit - P.brake_zone  # it did drive into the braking zone


def test_without_the_shield_the_same_policy_hits_the_stop():
    """The reference for the test above: the bare policy drives the cart into the stop."""
    bare = PolicyController(lambda obs: 24.0)
    metrics, _ = run_scenario("hold", P, controller=bare)
    assert metrics["true_endstop_hits"] > 0


def test_a_policy_that_balances_is_caught_and_one_that_does_not_fell():
    """caught_at and fell judge a policy by the rod (inside the switch angle while it is in
    command), as they judge the supervisor by its LQR mode."""
    sup = Supervisor(P)
    held, _ = run_scenario("hold", P, controller=shielded(LinearPolicy(sup.K), P), duration=10.0)
    assert held["caught_at"] == 0.0 and held["fell"] is False
    dropped, _ = run_scenario("hold", P, controller=shielded(lambda obs: 0.0, P), duration=10.0)
    assert dropped["caught_at"] is None and dropped["fell"] is True
