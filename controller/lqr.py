"""LQR design from the model with python-control (paper section 4.1, eq. 10-12).

The state is x = (X, X_dot, theta, theta_dot) (m, m/s, rad, rad/s) and the input is the motor
voltage u (V). The law is u = -K x; with the paper's numbers K = [-10, -16.099, -74.049, -14.815]
(eq. 12 is written u = 10 X + 16.099 X_dot + 74.049 theta + 14.815 theta_dot).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from controller.params import Params


def analytic_linearisation(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """A (4x4, 1/s...) and B (4x1, per V) of eq. (7) with F = C1 u - C2 X_dot (eq. 9),
    linearised about the upright equilibrium."""
    M, m, l, g = params.cart_mass, params.rod_mass, params.rod_length, params.gravity
    c1, c2 = params.motor_gain, params.motor_damping
    d_x = 2.0 * m + 8.0 * M          # eq. (7) denominator of X_ddot at theta = 0
    d_t = -l * (m + 4.0 * M)         # eq. (7) denominator of theta_ddot at theta = 0
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [0.0, -8.0 * c2 / d_x, -6.0 * g * m / d_x, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, -6.0 * c2 / d_t, -6.0 * g * (m + M) / d_t, 0.0],
    ])
    B = np.array([[0.0], [8.0 * c1 / d_x], [0.0], [6.0 * c1 / d_t]])
    return A, B


def bryson_weights(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """Q = diag(1/max_i^2) and R = 1/u_max^2 by Bryson's rule, as in the paper."""
    q = [params.bryson_x, params.bryson_x_dot, params.bryson_theta, params.bryson_theta_dot]
    return np.diag(1.0 / np.square(q)), np.array([[1.0 / params.bryson_u**2]])


def continuous_gains(A: np.ndarray, B: np.ndarray, params: Params) -> np.ndarray:
    """K (length 4) of the continuous-time LQR for (A, B) with the Bryson weights."""
    import control                      # here, not at the top: scripts start fast

    Q, R = bryson_weights(params)
    K, _, _ = control.lqr(A, B, Q, R)
    return np.asarray(K, dtype=float).ravel()


def discrete_gains(A: np.ndarray, B: np.ndarray, params: Params) -> np.ndarray:
    """K of the discrete-time LQR at the control period (zero-order hold of (A, B)); the cost
    weights are the continuous ones times the period, so both designs price the same cost."""
    import control

    T = params.control_period
    sysd = control.c2d(control.ss(A, B, np.eye(4), np.zeros((4, 1))), T, method="zoh")
    Q, R = bryson_weights(params)
    K, _, _ = control.dlqr(sysd.A, sysd.B, Q * T, R * T)
    return np.asarray(K, dtype=float).ravel()


def design_gains(params: Params, linearisation: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> np.ndarray:
    """K for ``params.lqr_design``: ``analytic`` and ``discrete`` use eq. (7)+(9); ``mujoco``
    needs the MuJoCo model's (A, B), passed as ``linearisation`` (see twin.linearise)."""
    if params.lqr_design == "mujoco":
        if linearisation is None:
            raise ValueError("lqr_design = 'mujoco' needs the MuJoCo linearisation; "
                             "build the controller with twin.linearise.mujoco_linearisation")
        return continuous_gains(*linearisation, params)
    key = tuple(getattr(params, name) for name in DESIGN_INPUTS)
    return _analytic_design(key).copy()


#: The parameters an analytic design depends on (and nothing else: the dither, swing-up and
#: braking settings do not change K).
DESIGN_INPUTS = ("cart_mass", "rod_mass", "rod_length", "gravity", "motor_gain",
                 "motor_damping", "bryson_x", "bryson_x_dot", "bryson_theta",
                 "bryson_theta_dot", "bryson_u", "lqr_design", "control_rate")


@lru_cache(maxsize=256)
def _analytic_design(key: tuple) -> np.ndarray:
    """The design from eq. (7)+(9), once per distinct set of its inputs: a tuning sweep builds
    thousands of supervisors that share one design (control.lqr costs about 8 ms)."""
    params = Params(**dict(zip(DESIGN_INPUTS, key)))
    A, B = analytic_linearisation(params)
    if params.lqr_design == "discrete":
        return discrete_gains(A, B, params)
    return continuous_gains(A, B, params)
