"""The PC-side sensing pipeline: encoder counts -> the state estimate the controllers see.

As on the paper's PC, positions come from the counts and velocities from finite differences of
the counts between consecutive samples. The same code runs on the twin and on the real rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.params import Params
from controller.rig import Reading

#: Pendulum counts from hanging (count 0 at boot) to upright: pi rad at theta_resolution.
HANGING = math.pi


def wrap_angle(theta: float) -> float:
    """Wrap an angle (rad) to (-pi, pi]."""
    wrapped = math.fmod(theta + math.pi, 2.0 * math.pi)
    if wrapped <= 0.0:
        wrapped += 2.0 * math.pi
    return wrapped - math.pi


def wrap_angles(theta: np.ndarray) -> np.ndarray:
    """Wrap an array of angles (rad) to (-pi, pi], as wrap_angle does one."""
    wrapped = np.fmod(np.asarray(theta, float) + math.pi, 2.0 * math.pi)
    wrapped = np.where(wrapped <= 0.0, wrapped + 2.0 * math.pi, wrapped)
    return wrapped - math.pi


@dataclass(frozen=True)
class Observation:
    """What the controllers see: the PC's estimate of the state at time ``t``.

    Attributes: t (s, since the run started), x (m), x_dot (m/s), theta (rad, 0 upright,
    + toward +X, wrapped to (-pi, pi]), theta_dot (rad/s).
    """

    t: float
    x: float
    x_dot: float
    theta: float
    theta_dot: float


#: The microcontroller's microsecond clock wraps here (a 32-bit counter, about 71.6 min).
CLOCK_WRAP_US = 1 << 32


class Estimator:
    """Counts -> :class:`Observation`, velocities by finite differences of the counts.

    The time step of a difference is the microcontroller's own timestamp difference, so a late
    sample on the real rig does not bias the velocity. The timestamps are taken modulo the MCU
    clock's 2^32 us wrap, so a run that crosses the wrap sees no jump. The first sample has
    zero velocity.
    """

    def __init__(self, params: Params) -> None:
        self.x_res = params.x_resolution
        self.theta_res = params.theta_resolution
        self.reset()

    def reset(self) -> None:
        """Forget the previous sample (the next one is a first sample)."""
        self._prev: Reading | None = None
        self._elapsed_us = 0

    def update(self, reading: Reading) -> Observation:
        """Turn a reading into an observation; called once per control period."""
        prev = self._prev
        step_us = 0 if prev is None else (reading.t_us - prev.t_us) % CLOCK_WRAP_US
        if step_us == 0 or step_us >= CLOCK_WRAP_US // 2:
            x_dot = theta_dot = 0.0      # first sample, a repeated one, or the clock went back
            step_us = 0
        else:
            dt = step_us * 1e-6
            x_dot = (reading.x_counts - prev.x_counts) * self.x_res / dt
            theta_dot = (reading.theta_counts - prev.theta_counts) * self.theta_res / dt
        self._elapsed_us += step_us
        self._prev = reading
        return Observation(
            t=self._elapsed_us * 1e-6,
            x=reading.x_counts * self.x_res,
            x_dot=x_dot,
            theta=wrap_angle(reading.theta_counts * self.theta_res + HANGING),
            theta_dot=theta_dot,
        )
