"""LQR designs: the paper's eq. (12) from the model, and the alternatives."""

from __future__ import annotations

import numpy as np
import pytest

from controller.lqr import analytic_linearisation, continuous_gains, design_gains, \
    discrete_gains
from controller.params import Params
from twin.linearise import mujoco_linearisation

#: Eq. (12), u = 10 X + 16.099 X_dot + 74.049 theta + 14.815 theta_dot, as u = -K x.
PAPER_K = np.array([-10.0, -16.099, -74.049, -14.815])


def test_analytic_design_reproduces_eq12():
    K = design_gains(Params())
    np.testing.assert_allclose(K, PAPER_K, rtol=2e-4)


def test_mujoco_design_agrees_with_the_analytic_within_one_percent():
    p = Params()
    K_mj = continuous_gains(*mujoco_linearisation(p), p)
    np.testing.assert_allclose(K_mj, design_gains(p), rtol=0.01)
    np.testing.assert_allclose(design_gains(p.replace(lqr_design="mujoco"),
                                            mujoco_linearisation(p)), K_mj)


def test_mujoco_design_needs_the_linearisation():
    with pytest.raises(ValueError, match="MuJoCo linearisation"):
        design_gains(Params(lqr_design="mujoco"))


def test_discrete_design_tends_to_the_continuous_one_as_the_period_shrinks():
    p = Params()
    A, B = analytic_linearisation(p)
    K_c = continuous_gains(A, B, p)
    K_50 = discrete_gains(A, B, p)
    K_1000 = discrete_gains(A, B, p.replace(control_rate=1000.0, latency=0.0))
    assert np.abs(K_50 - K_c).max() / np.abs(K_c).max() > 0.02   # 50 Hz visibly softer
    np.testing.assert_allclose(K_1000, K_c, rtol=0.01)
    assert np.all(np.abs(K_50) < np.abs(K_c))


def test_the_designs_stabilise_the_linear_model():
    p = Params()
    A, B = analytic_linearisation(p)
    closed = A - B @ design_gains(p)[None, :]
    assert np.linalg.eigvals(closed).real.max() < -1.0
    assert np.linalg.eigvals(A).real.max() > 4.0          # upright is unstable open loop


def test_bryson_weights_change_the_design():
    K = design_gains(Params(bryson_x=0.05))
    assert K[0] == pytest.approx(-20.0, rel=1e-6)          # sqrt(Q11 / R) for this plant
