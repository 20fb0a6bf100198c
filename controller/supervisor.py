"""The supervisor of the paper's section 5: LQR near upright, energy swing-up elsewhere, and
braking near the rail ends; saturated at the voltage limit. Pure: observation in, volts out.

One implementation serves one rig and a batch: :meth:`Supervisor.decide` takes floats or numpy
arrays of the estimated state (see controller.arrays) and may be given per-element compensation
amplitudes and widths, for the batched tuning runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from controller import laws
from controller.arrays import all_true, any_true, clip, maximum, where
from controller.estimator import Observation
from controller.lqr import design_gains
from controller.modes import BRAKE, CODE, LQR, OFF, SWINGUP, mode_name
from controller.params import Params

__all__ = ["Supervisor", "Shielded", "LQR", "SWINGUP", "BRAKE", "OFF"]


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
        amplitude: the compensation's amplitude (V), a float or one per element of a batch;
            ``params.dither_amplitude`` by default.
        width: its width (s^2/m^2), likewise; ``params.dither_width`` by default.
    """

    def __init__(
        self,
        params: Params,
        K: Sequence[float] | None = None,
        linearisation: tuple[np.ndarray, np.ndarray] | None = None,
        amplitude: Any = None,
        width: Any = None,
    ) -> None:
        self.params = params
        gains = design_gains(params, linearisation) if K is None else np.asarray(K, float)
        self.K = tuple(float(k) for k in gains)
        self.amplitude = params.dither_amplitude if amplitude is None else amplitude
        self.width = params.dither_width if width is None else width
        self._centred = params.swingup_law == "centred"
        self._feedforward = params.compensation == "feedforward"
        self._fallback_code = CODE[OFF] if params.fallback == "off" else CODE[SWINGUP]

    def reset(self) -> None:
        """The supervisor keeps no state between periods."""

    def __call__(self, obs: Observation) -> tuple[Any, Any]:
        """Volts (saturated at +/-voltage_limit) and the active mode's name for ``obs``."""
        u, code = self.decide(obs.x, obs.x_dot, obs.theta, obs.theta_dot)
        return u, mode_name(code)

    def decide(self, x: Any, x_dot: Any, theta: Any, theta_dot: Any) -> tuple[Any, Any]:
        """Volts and mode codes (controller.modes) for the state (m, m/s, rad, rad/s), floats
        or arrays. A branch is computed only where some element needs it."""
        p = self.params
        balance = abs(theta) < p.switch_angle
        u = self._balance(x, x_dot, theta, theta_dot) if any_true(balance) else 0.0
        if not all_true(balance):
            u = where(balance, u, self._fallback(x, x_dot, theta, theta_dot))
        code = where(balance, CODE[LQR], self._fallback_code)
        u, braking = self.shield(x, x_dot, u)
        return u, where(braking, CODE[BRAKE], code)

    def shield(self, x: Any, x_dot: Any, u: Any) -> tuple[Any, Any]:
        """The rail-end protection over any command ``u`` (V): (the volts, saturated at
        +/-voltage_limit, and whether braking took over) for the state (m, m/s)."""
        p = self.params
        braking = self._in_brake_zone(x, x_dot) & ((x * x_dot > 0.0) | (x * u > 0.0))
        u = where(braking, laws.brake(x_dot, p.brake_gain), u)
        return clip(u, -p.voltage_limit, p.voltage_limit), braking

    def _balance(self, x: Any, x_dot: Any, theta: Any, theta_dot: Any) -> Any:
        u = laws.lqr(self.K, x, x_dot, theta, theta_dot)
        if self._feedforward:
            return u + laws.feedforward(x_dot, u, self.amplitude, self.width)
        return u + laws.dither(x_dot, self.amplitude, self.width)

    def _in_brake_zone(self, x: Any, x_dot: Any) -> Any:
        """In the last brake_zone m of travel, or closer to the stop than the stopping
        distance of the outward speed."""
        p = self.params
        out = where(x > 0.0, x_dot, -x_dot)
        stopping = out * out / (2.0 * p.brake_decel) + out * p.control_period
        zone = where(out > 0.0, maximum(p.brake_zone, stopping), p.brake_zone)
        return abs(x) > p.x_limit - zone

    def _fallback(self, x: Any, x_dot: Any, theta: Any, theta_dot: Any) -> Any:
        p = self.params
        if self._fallback_code == CODE[OFF]:
            return 0.0
        if not self._centred:
            return laws.swingup(
                theta,
                theta_dot,
                x_dot,
                p.swingup_gain,
                p.swingup_damping,
                p.rod_mass,
                p.rod_length,
                p.gravity,
            )
        energy = laws.swingup(
            theta, theta_dot, 0.0, p.centred_gain, 0.0, p.rod_mass, p.rod_length, p.gravity
        )
        u = energy + p.centred_friction_ff * laws.sgn(energy) + p.swingup_damping * x_dot
        u = u - (p.centred_x_gain * x + p.centred_x_damping * x_dot)
        return clip(u, -p.centred_voltage, p.centred_voltage)


class Shielded:
    """Any controller (an open-loop excitation, a user's policy) inside the supervisor's shield:
    its volts are capped at +/-``cap`` (V), then rail braking overrides them near the ends.
    The MCU's watchdog still stops the motor if the PC stops talking."""

    def __init__(self, inner, params: Params, cap: float) -> None:
        self.inner, self.cap = inner, cap
        self.supervisor = Supervisor(params)
        self.K = None

    def reset(self) -> None:
        """Reset the inner controller."""
        self.inner.reset()

    def __call__(self, obs: Observation) -> tuple[Any, Any]:
        """The inner controller's volts, capped and shielded, and its mode (``brake`` while
        braking)."""
        u, mode = self.inner(obs)
        u, braking = self.supervisor.shield(obs.x, obs.x_dot, clip(u, -self.cap, self.cap))
        return u, where(braking, BRAKE, mode)
