"""The thin interface every rig implements: the MuJoCo twin (twin.SimRig) and the real rig over
RS-232 (hardware.SerialRig). The control loop talks to nothing else.

A read returns what the microcontroller returns: encoder counts and its timestamp. A write takes
volts and returns the volts actually applied after clipping and PWM quantisation. Closing, and
leaving the context manager by any path, commands 0 V.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any, NamedTuple

from controller.arrays import all_finite, clip, rint
from controller.params import Params


class RigFault(RuntimeError):
    """The rig is unreachable, unanswering or faulted; the motor was commanded to 0 V."""


class FaultBeforeRunWarning(UserWarning):
    """The rig had a fault latched before this run began (an earlier run's stop): the motor
    is off, and this run's start clears it or is refused (a real rig's ARM: PROTOCOL.md
    D3)."""


#: The empty ``extra`` of a reading that has no rig-specific values.
NO_EXTRA: Mapping[str, float] = MappingProxyType({})


class Reading(NamedTuple):
    """One sample from the rig, as the microcontroller reports it.

    Attributes:
        x_counts: cart encoder count (0 at the middle of the rack, + toward +X).
        theta_counts: pendulum encoder count, 0 with the rod hanging at rest, counting up as
            theta increases.
        t_us: the microcontroller's time of the sample, microseconds.
        flags: status and fault flags (see hardware/PROTOCOL.md); 0 on the twin.
        truth: the true state (x m, x_dot m/s, theta rad, theta_dot rad/s) where the rig knows
            it (the twin), else None.
        extra: rig-specific values that go into the log (e.g. the round-trip time).

    A batch of twins (twin.simrig.SimBatch) gives arrays, one element a rig, in each field.
    """

    x_counts: Any
    theta_counts: Any
    t_us: Any
    flags: Any = 0
    truth: tuple[Any, Any, Any, Any] | None = None
    extra: Mapping[str, float] = NO_EXTRA


def quantise_volts(u: Any, voltage_limit: float, pwm_levels: int) -> tuple[Any, Any]:
    """Round ``u`` (V) to the PWM grid of a ``voltage_limit`` V supply, and clip it to the
    largest duty.

    Returns the applied volts and the signed duty in [-pwm_levels, pwm_levels] (an int, or a
    float array of whole numbers for an array ``u``). The largest duty applies
    pwm_levels / (pwm_levels + 1) of the supply (``duty_volts``), so +/-voltage_limit gets
    +/-pwm_levels. A NaN or infinite request raises ValueError: it would otherwise become an
    arbitrary duty.
    """
    if not all_finite(u):
        raise ValueError(f"commanded voltage is {u!r}; a controller produced a non-finite value")
    duty = clip(rint(u * duty_per_volt(voltage_limit, pwm_levels)), -pwm_levels, pwm_levels)
    return duty_volts(duty, voltage_limit, pwm_levels), duty


def pwm_period(pwm_levels: int) -> int:
    """The drive's PWM period (timer counts) for a largest duty of ``pwm_levels``: the one
    home of the PWM's full scale.

    The firmware's Timer2 fast PWM counts 0..pwm_levels, and duty d sets OCR2 = d - 1, so the
    bridge is on for d of the pwm_levels + 1 counts (hardware/firmware/main.c, ``drive``):
    the largest duty is a step short of the supply.
    """
    return pwm_levels + 1


def duty_per_volt(voltage_limit: float, pwm_levels: int) -> float:
    """Duty steps per volt (1/V) from a supply of ``voltage_limit`` V (``pwm_period``)."""
    return pwm_period(pwm_levels) / voltage_limit


def duty_volts(duty: Any, voltage_limit: float, pwm_levels: int) -> Any:
    """The motor voltage (V) a signed PWM duty (at most ``pwm_levels``) applies from a supply
    of ``voltage_limit`` V: d / ``pwm_period`` of it. The one conversion the PC, the twin,
    both emulators and the MCU law's design share."""
    return duty * voltage_limit / pwm_period(pwm_levels)  # exact: 24 V / 256 is binary


def check_state(state: Sequence[float], params: Params) -> tuple[float, float, float, float]:
    """``state`` (x m, x_dot m/s, theta rad, theta_dot rad/s) as floats, or a ValueError that
    says what is wrong with it: not 4 values, not finite, or x beyond the end stops."""
    values = tuple(float(v) for v in state)
    if len(values) != 4:
        raise ValueError(
            f"initial state {tuple(state)!r} must have 4 values: x, x_dot, theta, "
            "theta_dot (m, m/s, rad, rad/s)"
        )
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"initial state {values!r} contains NaN or inf")
    if abs(values[0]) > params.x_limit:
        raise ValueError(
            f"initial x = {values[0]:g} m is beyond the end stops at "
            f"+/-{params.x_limit:g} m; give |x| <= {params.x_limit:g}"
        )
    return values  # type: ignore[return-value]


class Rig(abc.ABC):
    """A cart-pendulum rig the control loop can drive: simulated or real."""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the rig and prepare it (motor at 0 V)."""

    @abc.abstractmethod
    def read(self) -> Reading:
        """Sample the encoders now; return the counts and the microcontroller's time."""

    @abc.abstractmethod
    def write(self, volts: float) -> float:
        """Command ``volts`` (V) until the next write; return the volts actually applied."""

    @abc.abstractmethod
    def close(self) -> None:
        """Command 0 V and release the rig. Safe to call more than once."""

    def stop(self) -> None:
        """End a run: command 0 V. The loop calls it as soon as a run ends, on every path,
        before the log is written out. A real rig also disarms here, so that the work after
        a run (writing logs, plots) never leaves it armed and silent (its watchdog would trip
        and latch a fault). Safe to call more than once."""
        self.write(0.0)

    def begin_run(self) -> None:
        """Start a new run on this connection, after the last one's :meth:`stop` (the
        real-time environment's next episode). A real rig arms again at the run's first
        command; the twin has nothing to do."""

    def advance(self) -> None:
        """Let one control period pass. The twin steps its physics here; a real rig does
        nothing because the wall clock (the loop's pacer) moves time forward."""

    def __enter__(self) -> Rig:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
