"""The PC-side pipeline and the supervisor vectorised over a batch of rigs with numpy, for the
batched tuning runs. Each element may have its own compensation amplitude and width; the rest of
the parameters are shared. tests/test_batch.py checks these give the scalar code's volts.
"""

from __future__ import annotations

import math

import numpy as np

from controller.estimator import wrap_angles
from controller.lqr import design_gains
from controller.params import Params

MODE_CODES = {"lqr": 0, "swingup": 1, "brake": 2, "off": 3}


class BatchEstimator:
    """Counts -> (x, x_dot, theta, theta_dot) arrays, as controller.estimator.Estimator does
    for one rig (finite differences over the nominal control period)."""

    def __init__(self, params: Params, size: int) -> None:
        self.x_res, self.theta_res = params.x_resolution, params.theta_resolution
        self.period = params.control_period
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        self.size = size

    def update(self, x_counts: np.ndarray, theta_counts: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Arrays (m, m/s, rad wrapped to (-pi, pi], rad/s) for this period's counts."""
        if self._prev is None:
            x_dot = np.zeros(self.size)
            theta_dot = np.zeros(self.size)
        else:
            x_dot = (x_counts - self._prev[0]) * self.x_res / self.period
            theta_dot = (theta_counts - self._prev[1]) * self.theta_res / self.period
        self._prev = (x_counts, theta_counts)
        theta = wrap_angles(theta_counts * self.theta_res + math.pi)
        return x_counts * self.x_res, x_dot, theta, theta_dot


class BatchSupervisor:
    """controller.supervisor.Supervisor for arrays of observations.

    Args:
        params: the shared parameters.
        amplitude, width: per-element compensation amplitude (V) and width (s^2/m^2).
    """

    def __init__(self, params: Params, amplitude: np.ndarray, width: np.ndarray) -> None:
        self.params = params
        self.K = tuple(float(k) for k in design_gains(params))
        self.amplitude = np.asarray(amplitude, float)
        self.width = np.asarray(width, float)
        self._feedforward = params.compensation == "feedforward"

    def __call__(self, x, x_dot, theta, theta_dot) -> tuple[np.ndarray, np.ndarray]:
        """(volts, mode codes) for arrays of the estimated state."""
        p, K = self.params, self.K
        u_lqr = -(K[0] * x + K[1] * x_dot + K[2] * theta + K[3] * theta_dot)
        sign_source = u_lqr if self._feedforward else x_dot
        u_lqr = u_lqr + self.amplitude * np.exp(-self.width * x_dot * x_dot) * np.sign(
            sign_source)
        lqr = np.abs(theta) < p.switch_angle
        off = p.fallback == "off"
        u = np.where(lqr, u_lqr, 0.0 if off else self._swingup(x, x_dot, theta, theta_dot))
        out = np.where(x > 0.0, x_dot, -x_dot)
        zone = np.where(out > 0.0, np.maximum(p.brake_zone, out * out / (2.0 * p.brake_decel)
                                              + out * p.control_period), p.brake_zone)
        brake = (np.abs(x) > p.x_limit - zone) & ((x * x_dot > 0.0) | (x * u > 0.0))
        u = np.where(brake, -p.brake_gain * x_dot, u)
        other = MODE_CODES["off" if off else "swingup"]
        mode = np.where(brake, MODE_CODES["brake"], np.where(lqr, MODE_CODES["lqr"], other))
        return np.clip(u, -p.voltage_limit, p.voltage_limit), mode

    def _swingup(self, x, x_dot, theta, theta_dot) -> np.ndarray:
        p = self.params
        m, length, g = p.rod_mass, p.rod_length, p.gravity
        delta_e = (length * length * m * theta_dot * theta_dot / 6.0
                   + 0.5 * length * m * g * np.cos(theta) - 0.5 * g * length * m)
        direction = np.where(theta_dot * np.cos(theta) >= 0.0, 1.0, -1.0)
        if p.swingup_law == "paper":
            return p.swingup_gain * delta_e * direction + p.swingup_damping * x_dot
        energy = p.centred_gain * delta_e * direction
        u = energy + p.centred_friction_ff * np.sign(energy) + p.swingup_damping * x_dot
        u = u - (p.centred_x_gain * x + p.centred_x_damping * x_dot)
        return np.clip(u, -p.centred_voltage, p.centred_voltage)
