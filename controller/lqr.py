"""LQR design from the model with python-control (paper section 4.1, eq. 10-12).

The state is x = (X, X_dot, theta, theta_dot) (m, m/s, rad, rad/s) and the input is the motor
voltage u (V). The law is u = -K x; with the paper's numbers K = [-10, -16.099, -74.049, -14.815]
(eq. 12 is written u = 10 X + 16.099 X_dot + 74.049 theta + 14.815 theta_dot).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from controller.params import Params


def analytic_linearisation(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """A (4x4, 1/s...) and B (4x1, per V) of eq. (7) with F = C1 u - C2 X_dot (eq. 9),
    linearised about the upright equilibrium."""
    M, m, l, g = params.cart_mass, params.rod_mass, params.rod_length, params.gravity
    c1, c2 = params.motor_gain, params.motor_damping
    d_x = 2.0 * m + 8.0 * M  # eq. (7) denominator of X_ddot at theta = 0
    d_t = -l * (m + 4.0 * M)  # eq. (7) denominator of theta_ddot at theta = 0
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [0.0, -8.0 * c2 / d_x, -6.0 * g * m / d_x, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, -6.0 * c2 / d_t, -6.0 * g * (m + M) / d_t, 0.0],
        ]
    )
    B = np.array([[0.0], [8.0 * c1 / d_x], [0.0], [6.0 * c1 / d_t]])
    return A, B


def bryson_weights(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """Q = diag(1/max_i^2) and R = 1/u_max^2 by Bryson's rule, as in the paper."""
    q = [params.bryson_x, params.bryson_x_dot, params.bryson_theta, params.bryson_theta_dot]
    return np.diag(1.0 / np.square(q)), np.array([[1.0 / params.bryson_u**2]])


def continuous_gains(A: np.ndarray, B: np.ndarray, params: Params) -> np.ndarray:
    """K (length 4) of the continuous-time LQR for (A, B) with the Bryson weights."""
    Q, R = bryson_weights(params)
    return cached_design("lqr", (A, B, Q, R), _continuous)


def _continuous(A, B, Q, R) -> np.ndarray:
    import control  # here, not at the top: scripts start fast

    K, _, _ = control.lqr(A, B, Q, R)
    return np.asarray(K, dtype=float).ravel()


def discrete_gains(A: np.ndarray, B: np.ndarray, params: Params) -> np.ndarray:
    """K of the discrete-time LQR at the control period (zero-order hold of (A, B)); the cost
    weights are the continuous ones times the period, so both designs price the same cost."""
    Q, R = bryson_weights(params)
    T = np.array([params.control_period])
    return cached_design("dlqr", (A, B, Q, R, T), _discrete)


def _discrete(A, B, Q, R, T) -> np.ndarray:
    import control

    period = float(T[0])
    sysd = control.c2d(control.ss(A, B, np.eye(4), np.zeros((4, 1))), period, method="zoh")
    K, _, _ = control.dlqr(sysd.A, sysd.B, Q * period, R * period)
    return np.asarray(K, dtype=float).ravel()


def cache_dir() -> Path:
    """Where python-control's designs are kept between processes:
    $CARTPOLE_TWIN_CACHE, else ~/.cache/cartpole-twin/lqr."""
    root = os.environ.get("CARTPOLE_TWIN_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "cartpole-twin" / "lqr"


def cached_design(kind: str, inputs: tuple[np.ndarray, ...], design) -> np.ndarray:
    """``design(*inputs)`` (python-control), kept on disk under the exact bytes of its inputs
    and python-control's version: importing python-control costs a script about 0.8 s, a
    lookup nothing. The gains are stored as exact decimal reprs, so a cached K is the bits
    python-control gave. An unreadable or unwritable cache only costs the import."""
    digest = hashlib.sha256(kind.encode())
    for a in inputs:
        digest.update(np.ascontiguousarray(a, dtype=float).tobytes())
    path = cache_dir() / f"{kind}-{_control_version()}-{digest.hexdigest()[:32]}.json"
    with contextlib.suppress(OSError, ValueError, TypeError):
        return np.array(json.loads(path.read_text())["K"], dtype=float)
    K = design(*inputs)
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"K": [repr(float(k)) for k in K]}))
        os.replace(tmp, path)
    return K


def _control_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("control")
    except PackageNotFoundError:
        return "none"


def design_gains(
    params: Params, linearisation: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """K for ``params.lqr_design``: ``analytic`` and ``discrete`` use eq. (7)+(9); ``mujoco``
    needs the MuJoCo model's (A, B), passed as ``linearisation`` (see twin.linearise)."""
    if params.lqr_design == "mujoco":
        if linearisation is None:
            raise ValueError(
                "lqr_design = 'mujoco' needs the MuJoCo linearisation; "
                "build the controller with twin.linearise.mujoco_linearisation"
            )
        return continuous_gains(*linearisation, params)
    key = tuple(getattr(params, name) for name in DESIGN_INPUTS)
    return _analytic_design(key).copy()


#: The parameters an analytic design depends on (and nothing else: the dither, swing-up and
#: braking settings do not change K).
DESIGN_INPUTS = (
    "cart_mass",
    "rod_mass",
    "rod_length",
    "gravity",
    "motor_gain",
    "motor_damping",
    "bryson_x",
    "bryson_x_dot",
    "bryson_theta",
    "bryson_theta_dot",
    "bryson_u",
    "lqr_design",
    "control_rate",
)


@lru_cache(maxsize=256)
def _analytic_design(key: tuple) -> np.ndarray:
    """The design from eq. (7)+(9), once per distinct set of its inputs: a tuning sweep builds
    thousands of supervisors that share one design (control.lqr costs about 8 ms)."""
    values = dict(zip(DESIGN_INPUTS, key))
    # the physics step does not enter the design; one that fits any control rate
    params = Params(**values, physics_timestep=1.0 / values["control_rate"], latency=0.0)
    A, B = analytic_linearisation(params)
    if params.lqr_design == "discrete":
        return discrete_gains(A, B, params)
    return continuous_gains(A, B, params)
