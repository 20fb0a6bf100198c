"""LQR designs: the paper's eq. (12) from the model, and the alternatives."""

from __future__ import annotations

import numpy as np
import pytest

from controller.lqr import (
    analytic_linearisation,
    bryson_weights,
    continuous_gains,
    design_gains,
    discrete_gains,
)
from controller.params import Params
from tests.common import PAPER_K
from twin.linearise import mujoco_linearisation


def test_analytic_design_reproduces_eq12():
    K = design_gains(Params())
    np.testing.assert_allclose(K, PAPER_K, rtol=2e-4)


def test_mujoco_design_agrees_with_the_analytic_within_one_percent():
    p = Params()
    K_mj = continuous_gains(*mujoco_linearisation(p), p)
    np.testing.assert_allclose(K_mj, design_gains(p), rtol=0.01)


def test_the_designs_solve_the_riccati_equation():
    """python-control's K against an independent solution: scipy's CARE, K = R^-1 B^T P."""
    from scipy.linalg import solve_continuous_are

    p = Params()
    Q, R = bryson_weights(p)
    for A, B in (analytic_linearisation(p), mujoco_linearisation(p)):
        P = solve_continuous_are(A, B, Q, R)
        np.testing.assert_allclose(
            continuous_gains(A, B, p), (np.linalg.solve(R, B.T @ P))[0], rtol=1e-9
        )


def test_a_cached_design_is_the_bits_python_control_gives(tmp_path, monkeypatch):
    import control

    monkeypatch.setenv("CARTPOLE_TWIN_CACHE", str(tmp_path))
    p = Params(cart_mass=1.234)
    A, B = analytic_linearisation(p)
    Q, R = bryson_weights(p)
    fresh = np.asarray(control.lqr(A, B, Q, R)[0]).ravel()
    first = continuous_gains(A, B, p)  # computed, then stored
    assert len(list(tmp_path.iterdir())) == 1
    again = continuous_gains(A, B, p)  # read back
    assert first.tolist() == fresh.tolist() == again.tolist()
    (path,) = tmp_path.iterdir()
    path.write_text("not json")  # a damaged cache entry is recomputed
    assert continuous_gains(A, B, p).tolist() == fresh.tolist()


def test_mujoco_design_needs_the_linearisation():
    with pytest.raises(ValueError, match="MuJoCo linearisation"):
        design_gains(Params(lqr_design="mujoco"))


def test_discrete_design_tends_to_the_continuous_one_as_the_period_shrinks():
    p = Params()
    A, B = analytic_linearisation(p)
    K_c = continuous_gains(A, B, p)
    K_50 = discrete_gains(A, B, p)
    K_1000 = discrete_gains(A, B, p.replace(control_rate=1000.0, latency=0.0))
    assert np.abs(K_50 - K_c).max() / np.abs(K_c).max() > 0.02  # 50 Hz visibly softer
    np.testing.assert_allclose(K_1000, K_c, rtol=0.01)
    assert np.all(np.abs(K_50) < np.abs(K_c))


def test_the_designs_stabilise_the_linear_model():
    p = Params()
    A, B = analytic_linearisation(p)
    closed = A - B @ design_gains(p)[None, :]
    assert np.linalg.eigvals(closed).real.max() < -1.0
    assert np.linalg.eigvals(A).real.max() > 4.0  # upright is unstable open loop


def test_bryson_weights_change_the_design():
    K = design_gains(Params(bryson_x=0.05))
    assert K[0] == pytest.approx(-20.0, rel=1e-6)  # sqrt(Q11 / R) for this plant
