"""The one control loop: any controller against any Rig for a duration.

Per control period: read the rig, estimate the state, ask the controller for volts, write them,
log a row, tell the observers, then let the period pass (the twin steps its physics; a pacer, if
given, waits for the wall-clock deadline). The loop does not know whether the rig is simulated.

When the last period is done the loop stops the rig (``Rig.stop``: 0 V, and a real rig
disarms) before it returns. On any exception or KeyboardInterrupt it stops the rig as well
(best effort), flushes the log to disk, and raises :class:`RunAborted`, whose message says when
and why the run stopped and where the log is.
"""

from __future__ import annotations

import gc
import math
from collections.abc import Callable, Sequence
from typing import Protocol

from controller import interrupts
from controller.arrays import all_finite
from controller.estimator import Estimator, Observation
from controller.params import Params
from controller.rig import Reading, Rig
from controller.runlog import Row, RunLog


#: The true state of a rig that does not know it (the real rig): NaN in the log.
NO_TRUTH = (math.nan, math.nan, math.nan, math.nan)


class Controller(Protocol):
    """Anything that turns an observation into volts. Pure: no I/O."""

    def reset(self) -> None:
        """Forget internal state before a run."""

    def __call__(self, obs: Observation) -> tuple[float, str]:
        """Return (volts V, mode name) for this observation."""


class Pacer(Protocol):
    """Waits for wall-clock deadlines (hardware, or a viewer watching the twin)."""

    def start(self) -> None:
        """Mark the start of the run (period 0 is due now)."""

    def wait(self) -> None:
        """Block until the next period's deadline."""


#: Called after each period with the row just logged (viewers, disturbances, progress).
Observer = Callable[[Row, RunLog], None]


class RunAborted(RuntimeError):
    """The run stopped early; the motor was commanded to 0 V and the log was flushed."""

    def __init__(self, message: str, log: RunLog, cause: BaseException) -> None:
        super().__init__(message)
        self.log = log
        self.cause = cause

    @property
    def interrupted(self) -> bool:
        """True if the user pressed Ctrl-C."""
        return isinstance(self.cause, KeyboardInterrupt)


def periods_in(duration: float, params: Params) -> int:
    """The control periods of a run or an episode of ``duration`` s: it ends at the first
    period whose start is ``duration`` or later, as dm_control's time limit does (so 0.05 s
    at 50 Hz is 3 periods), with 1e-9 of a period's slack for the float product. The one
    count of the loop, the environments and the studies' progress."""
    return math.ceil(duration * params.control_rate - 1e-9)


def run(
    rig: Rig,
    controller: Controller,
    duration: float,
    params: Params,
    log: RunLog | None = None,
    pacer: Pacer | None = None,
    observers: Sequence[Observer] = (),
) -> RunLog:
    """Run ``controller`` on a connected ``rig`` for ``duration`` seconds; return the log.

    Args:
        rig: a connected Rig (SimRig or SerialRig).
        controller: maps observations to volts.
        duration: run length, s; the loop runs periods_in(duration, params) periods.
        params: the run's parameters (control rate, encoder resolutions).
        log: where rows go; a new in-memory RunLog by default.
        pacer: wall-clock pacing; None runs as fast as the rig allows.
        observers: called with each logged row.
    Raises:
        RunAborted: on any exception or Ctrl-C, after commanding 0 V and flushing the log.
    """
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration = {duration!r} s must be a positive finite number")
    log = log if log is not None else RunLog()
    estimator = Estimator(params)
    controller.reset()
    n_periods = periods_in(duration, params)
    k = 0
    paused_gc = pacer is not None and gc.isenabled()
    if paused_gc:  # a wall-clock run: no garbage-collector pauses in the loop
        gc.disable()
    try:
        if pacer is not None:
            pacer.start()
        for k in range(n_periods):
            interrupts.check()  # a Ctrl-C that a native call swallowed (controller.interrupts)
            row = _one_period(rig, estimator, controller, log, k)
            for observer in observers:
                observer(row, log)
            rig.advance()
            if pacer is not None:
                pacer.wait()
        k = n_periods  # every period is done: what fails now is the closing stop
        rig.stop()  # at once: a real rig must not wait armed while the caller writes logs
    except BaseException as exc:  # noqa: BLE001 - every exit path must stop the motor
        if isinstance(exc, KeyboardInterrupt):
            interrupts.clear()  # raised through: this abort handles it
        safe_stop(rig)
        log.flush()
        raise RunAborted(_abort_message(exc, k, n_periods, params, log), log, exc) from exc
    finally:
        if paused_gc:
            gc.enable()
    log.flush()
    return log


def _one_period(rig: Rig, estimator: Estimator, controller: Controller, log: RunLog, k: int) -> Row:
    """Read, estimate, decide, write; log the row, also when the write fails (u = NaN), so the
    log shows every command that was sent."""
    reading, obs = sense(rig, estimator)
    u_cmd, mode = controller(obs)
    return act(rig, reading, obs, u_cmd, mode, log, k)


def sense(rig: Rig, estimator: Estimator) -> tuple[Reading, Observation]:
    """The first half of a period: read the rig and estimate the state from its counts."""
    reading = rig.read()
    return reading, estimator.update(reading)


def act(
    rig: Rig, reading: Reading, obs: Observation, u_cmd, mode, log: RunLog | None, k: int
) -> Row:
    """The second half of period ``k``: write ``u_cmd`` (V), decided from ``obs``, and log the
    row (unless ``log`` is None), also when the write fails (u = NaN). A non-finite command
    raises before any write."""
    if not all_finite(u_cmd):
        raise FloatingPointError(
            f"controller returned {u_cmd!r} V at t = {obs.t!r} s from the state "
            f"x={obs.x!r} m, theta={obs.theta!r} rad; check its parameters"
        )
    u = math.nan
    try:
        u = rig.write(u_cmd)
    finally:
        x, x_dot, theta, theta_dot = reading.truth or NO_TRUTH
        row = Row(
            t=obs.t,
            x=x,
            x_dot=x_dot,
            theta=theta,
            theta_dot=theta_dot,
            x_meas=obs.x,
            theta_meas=obs.theta,
            x_dot_est=obs.x_dot,
            theta_dot_est=obs.theta_dot,
            u_cmd=u_cmd,
            u=u,
            mode=mode,
            x_counts=reading.x_counts,
            theta_counts=reading.theta_counts,
            mcu_time_us=reading.t_us,
            flags=reading.flags,
            period=k,
            extra=tuple(reading.extra.values()),
        )
        if log is not None:
            log.append(row, tuple(reading.extra))
    return row


def safe_stop(rig: Rig) -> None:
    """``rig.stop()``, best effort; when that fails or is cut short (the port is gone, a
    second Ctrl-C, a SIGTERM's SystemExit), ``rig.close()``, which does not wait for the
    rig's replies (a real rig's: 0 V and DISARM sent blind). The run's own error is the one
    raised."""
    try:
        rig.stop()
        return
    except BaseException:  # noqa: BLE001 - every exit path must stop the motor
        pass
    try:
        rig.close()
    except BaseException:  # noqa: BLE001 - nothing more can be sent
        pass


def _abort_message(exc: BaseException, k: int, n_periods: int, params: Params, log: RunLog) -> str:
    why = (
        "interrupted by Ctrl-C"
        if isinstance(exc, KeyboardInterrupt)
        else f"{type(exc).__name__}: {exc}"
    )
    where = f"; log flushed to {log.path}" if log.path else ""
    when = (
        f"as it ended, after its {n_periods} periods (its log is whole)"
        if k >= n_periods
        else f"at t = {k * params.control_period:.2f} s (period {k})"
    )
    return f"run stopped {when} - {why}. The motor was commanded to 0 V{where}."
