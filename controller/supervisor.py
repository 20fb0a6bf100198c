"""The supervisor of the paper's section 5: LQR near upright, energy swing-up elsewhere, and
braking near the rail ends; saturated at the voltage limit. Pure: observation in, volts out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controller import laws
from controller.estimator import Observation
from controller.lqr import design_gains
from controller.params import Params

LQR, SWINGUP, BRAKE, OFF = "lqr", "swingup", "brake", "off"


class Supervisor:
    """Switches between the paper's laws.

    * ``brake`` when the cart is in the last ``brake_zone`` m of travel (or closer to the stop
      than its stopping distance at ``brake_decel``) and moving toward that end, or when the
      active law would push it further out: u = -brake_gain x_dot. (Braking while it moves
      back toward the middle would only hold it in the zone, so inward motion is left alone.)
    * ``lqr`` when |theta| < switch_angle: u = -K x + dither (eq. 13), or with
      ``compensation = feedforward`` the same term signed by the LQR command.
    * ``off`` (0 V) otherwise if ``fallback = off``; else
    * ``swingup`` otherwise: eq. (14) as published (``swingup_law = paper``), or by default
      the ``centred`` law: eq. (14)'s energy term with K' = centred_gain, plus
      centred_friction_ff volts in its direction (the rack's dry friction would otherwise eat
      the small pushes near the top), plus the back-EMF term, minus a centring term
      centred_x_gain x + centred_x_damping x_dot, clipped to +/-centred_voltage.

    Args:
        params: the run's parameters (gains, limits, rod constants).
        K: LQR gains; designed from ``params`` by default.
        linearisation: (A, B) of the MuJoCo model, for ``lqr_design = mujoco``.
    """

    def __init__(self, params: Params, K: Sequence[float] | None = None,
                 linearisation: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.params = params
        gains = design_gains(params, linearisation) if K is None else np.asarray(K, float)
        self.K = tuple(float(k) for k in gains)
        self._centred = params.swingup_law == "centred"
        self._feedforward = params.compensation == "feedforward"

    def reset(self) -> None:
        """The supervisor keeps no state between periods."""

    def __call__(self, obs: Observation) -> tuple[float, str]:
        """Volts (saturated at +/-voltage_limit) and the active mode for ``obs``."""
        p = self.params
        if abs(obs.theta) < p.switch_angle:
            mode = LQR
            u = laws.lqr(self.K, obs.x, obs.x_dot, obs.theta, obs.theta_dot)
            if self._feedforward:
                u += laws.feedforward(obs.x_dot, u, p.dither_amplitude, p.dither_width)
            else:
                u += laws.dither(obs.x_dot, p.dither_amplitude, p.dither_width)
        elif p.fallback == "off":
            mode, u = OFF, 0.0
        else:
            mode = SWINGUP
            u = self._swingup(obs)
        if self._in_brake_zone(obs) and (obs.x * obs.x_dot > 0.0 or obs.x * u > 0.0):
            mode = BRAKE
            u = laws.brake(obs.x_dot, p.brake_gain)
        limit = p.voltage_limit
        return max(-limit, min(limit, u)), mode

    def _in_brake_zone(self, obs: Observation) -> bool:
        """In the last brake_zone m of travel, or closer to the stop than the stopping
        distance of the outward speed."""
        p = self.params
        out = obs.x_dot if obs.x > 0.0 else -obs.x_dot
        zone = p.brake_zone
        if out > 0.0:
            zone = max(zone, out * out / (2.0 * p.brake_decel) + out * p.control_period)
        return abs(obs.x) > p.x_limit - zone

    def _swingup(self, obs: Observation) -> float:
        p = self.params
        if not self._centred:
            return laws.swingup(obs.theta, obs.theta_dot, obs.x_dot, p.swingup_gain,
                                p.swingup_damping, p.rod_mass, p.rod_length, p.gravity)
        energy = laws.swingup(obs.theta, obs.theta_dot, 0.0, p.centred_gain, 0.0, p.rod_mass,
                              p.rod_length, p.gravity)
        u = energy + p.centred_friction_ff * laws.sgn(energy) + p.swingup_damping * obs.x_dot
        u -= p.centred_x_gain * obs.x + p.centred_x_damping * obs.x_dot
        return max(-p.centred_voltage, min(p.centred_voltage, u))
