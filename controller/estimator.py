"""The PC-side sensing pipeline: encoder counts -> the state estimate the controllers see.

As on the paper's PC, positions come from the counts and velocities from finite differences of
the counts between consecutive samples. The same code runs on the twin and on the real rig.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from controller import encoder
from controller.arrays import where
from controller.params import Params
from controller.rig import Reading

#: The rod hanging at rest (rad): the pendulum encoder's count 0 (controller.encoder).
HANGING = encoder.HANGING
wrap_angle = encoder.wrap_angle
#: The same function; it takes a float or an array.
wrap_angles = encoder.wrap_angle


class Observation(NamedTuple):
    """What the controllers see: the PC's estimate of the state at time ``t``.

    Attributes: t (s, since the run started), x (m), x_dot (m/s), theta (rad, 0 upright,
    + toward +X, wrapped to (-pi, pi]), theta_dot (rad/s). Floats for one rig, or arrays of
    one element a rig for a batch.
    """

    t: Any
    x: Any
    x_dot: Any
    theta: Any
    theta_dot: Any


#: The microcontroller's microsecond clock wraps here (a 32-bit counter, about 71.6 min).
CLOCK_WRAP_US = 1 << 32


def clock_step(now_us: Any, prev_us: Any) -> tuple[Any, Any]:
    """The MCU clock's step (us) from ``prev_us`` to ``now_us`` across its wrap, and whether
    it is a step forward: not 0, and under half the wrap (a larger one is the clock going
    back: a reset, or a log from elsewhere). The one rule of the estimator and of a log's
    sample times (twin.replay.sample_times)."""
    step_us = (now_us - prev_us) % CLOCK_WRAP_US
    return step_us, (step_us != 0) & (step_us < CLOCK_WRAP_US // 2)


class Estimator:
    """Counts -> :class:`Observation`, velocities by finite differences of the counts.

    The time step of a difference is the microcontroller's own timestamp difference, so a late
    sample on the real rig does not bias the velocity. The timestamps are taken modulo the MCU
    clock's 2^32 us wrap, so a run that crosses the wrap sees no jump. The first sample, a
    repeated one and one whose clock went back have zero velocity. One rig's reading holds
    ints; a batch's holds arrays, element by element, through the same code.
    """

    def __init__(self, params: Params) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Forget the previous sample (the next one is a first sample)."""
        self._prev: Reading | None = None
        self._elapsed_us: Any = 0
        self._restart: Any = None

    def restart(self, mask: Any) -> None:
        """Make the next sample a first sample for the elements where ``mask`` (a batch's
        boolean array) is True: a new episode of those rigs (twin/envs/vector_env.py)."""
        self._restart = mask

    def update(self, reading: Reading) -> Observation:
        """Turn a reading into an observation; called once per control period."""
        p, prev = self.params, self._prev or reading
        restart = self._restart
        if restart is not None:  # those elements' previous sample is this one
            prev = Reading(*(where(restart, now, old) for now, old in zip(reading[:3], prev[:3])))
            self._elapsed_us = where(restart, 0, self._elapsed_us)
            self._restart = None
        step_us, valid = clock_step(reading.t_us, prev.t_us)
        step_us = where(valid, step_us, 0)
        dt = where(valid, step_us, 1) * 1e-6
        x_dot = where(
            valid, encoder.rate(reading.x_counts - prev.x_counts, dt, p.x_resolution), 0.0
        )
        theta_dot = where(
            valid,
            encoder.rate(reading.theta_counts - prev.theta_counts, dt, p.theta_resolution),
            0.0,
        )
        self._elapsed_us = self._elapsed_us + step_us
        self._prev = reading
        x, theta = encoder.to_si(reading.x_counts, reading.theta_counts, p)
        return Observation(self._elapsed_us * 1e-6, x, x_dot, theta, theta_dot)
