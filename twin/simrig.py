"""SimRig: the MuJoCo twin behind the :class:`~controller.rig.Rig` interface.

Each written voltage is held for one control period (zero-order hold over whole physics steps)
and takes effect ``latency`` after the sample it was computed from; until then the previous
voltage acts. Reads return quantised encoder counts with optional seeded noise, exactly what the
microcontroller would report, plus the true state for the log.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from controller.params import Params
from controller.rig import Reading, Rig, check_state, quantise_volts
from twin.model import CART, ROD, build_model

#: The rod hanging at rest with the cart mid-rack: (x m, x_dot m/s, theta rad, theta_dot rad/s).
HANGING_AT_REST = (0.0, 0.0, math.pi, 0.0)


class SimRig(Rig):
    """The twin. ``init`` is the true initial state (x, x_dot, theta, theta_dot) in SI units;
    ``seed`` seeds the sensor noise, so the same seed gives the same run bit for bit."""

    def __init__(self, params: Params, init: Sequence[float] = HANGING_AT_REST, seed: int = 0,
                 model: mujoco.MjModel | None = None) -> None:
        self.params = params
        self.init = check_state(init, params)
        self.seed = seed
        self.model = model if model is not None else build_model(params)
        self.data = mujoco.MjData(self.model)
        self._n = params.steps_per_period
        self._n_late = params.latency_steps
        self._pending = 0.0

    # --- Rig interface ----------------------------------------------------------------------
    def connect(self) -> None:
        """Reset the physics to the initial state with the motor at 0 V."""
        mujoco.mj_resetData(self.model, self.data)
        self.set_state(self.init)
        self._rng = np.random.default_rng(self.seed)
        self._pending = 0.0

    def read(self) -> Reading:
        """Quantised encoder counts of the current state, the time in us, and the truth."""
        p, d = self.params, self.data
        x, theta = d.qpos[CART], d.qpos[ROD]
        if p.x_noise > 0.0 or p.theta_noise > 0.0:
            nx, nt = self._rng.normal(size=2)
            x, theta = x + p.x_noise * nx, theta + p.theta_noise * nt
        return Reading(
            x_counts=round(x / p.x_resolution),
            theta_counts=round((theta - math.pi) / p.theta_resolution),
            t_us=round(d.time * 1e6),
            truth=(float(d.qpos[CART]), float(d.qvel[CART]), float(d.qpos[ROD]),
                   float(d.qvel[ROD])),
        )

    def write(self, volts: float) -> float:
        """Clip and quantise ``volts`` (V) like the PWM driver; it acts from the next advance."""
        applied, _ = quantise_volts(volts, self.params.voltage_limit, self.params.pwm_levels)
        self._pending = applied
        return applied

    def advance(self) -> None:
        """Step one control period: the old voltage for ``latency``, then the new one."""
        m, d = self.model, self.data
        if self._n_late:
            mujoco.mj_step(m, d, self._n_late)
        d.ctrl[0] = self._pending
        if self._n - self._n_late:
            mujoco.mj_step(m, d, self._n - self._n_late)
        if not (math.isfinite(d.qpos[CART]) and math.isfinite(d.qpos[ROD])):
            raise FloatingPointError(f"the simulation diverged at t = {d.time:.3f} s; "
                                     "check physics_timestep and the parameters")

    def close(self) -> None:
        """Command 0 V (the twin stays inspectable)."""
        self._pending = 0.0
        self.data.ctrl[0] = 0.0

    # --- twin-only access (scenarios, viewers, tests) ------------------------------------------
    def state(self) -> tuple[float, float, float, float]:
        """The true state (x m, x_dot m/s, theta rad unwrapped, theta_dot rad/s)."""
        d = self.data
        return (float(d.qpos[CART]), float(d.qvel[CART]), float(d.qpos[ROD]),
                float(d.qvel[ROD]))

    def set_state(self, state: Sequence[float]) -> None:
        """Place the twin in the state (x, x_dot, theta, theta_dot), SI units."""
        d = self.data
        d.qpos[CART], d.qvel[CART], d.qpos[ROD], d.qvel[ROD] = state
        mujoco.mj_forward(self.model, d)

    def kick(self, theta_dot: float) -> None:
        """Set the rod's angular velocity (rad/s), as a tap on the rod would."""
        self.data.qvel[ROD] = theta_dot
