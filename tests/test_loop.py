"""The control loop: one row per period, and every exit path stops the motor and keeps the log."""

from __future__ import annotations

import csv
import math

import pytest

from controller.loop import RunAborted, run
from controller.openloop import ZeroVolts
from controller.params import Params
from controller.rig import Reading, Rig, quantise_volts
from controller.runlog import RunLog, read_log
from twin.simrig import SimRig


class Failing:
    """A controller that pushes 5 V, then fails in period ``at``."""

    def __init__(self, at: int, exc: BaseException | None = None, value: float | None = None):
        self.at, self.exc, self.value, self.k = at, exc, value, 0

    def reset(self) -> None:
        self.k = 0

    def __call__(self, obs):
        self.k += 1
        if self.k > self.at:
            if self.exc is not None:
                raise self.exc
            return self.value, "broken"
        return 5.0, "push"


class Recording(SimRig):
    """The twin, recording every voltage written to it."""

    def __init__(self, params):
        super().__init__(params)
        self.written = []

    def write(self, volts):
        self.written.append(volts)
        return super().write(volts)


def test_one_row_per_period_with_the_documented_columns(tmp_path):
    p = Params()
    path = tmp_path / "run.csv"
    with SimRig(p) as rig:
        log = run(rig, ZeroVolts(), 1.0, p, RunLog(path))
    log.close()
    assert len(log) == 50
    data = read_log(path)
    assert list(data)[:11] == [
        "t",
        "x",
        "x_dot",
        "theta",
        "theta_dot",
        "x_meas",
        "theta_meas",
        "x_dot_est",
        "theta_dot_est",
        "u_cmd",
        "u",
    ]
    assert data["t"][1] == pytest.approx(0.02) and data["t"][-1] == pytest.approx(0.98)
    assert set(data["mode"]) == {"off"}


@pytest.mark.parametrize("exc", [RuntimeError("controller bug"), KeyboardInterrupt()])
def test_fault_commands_zero_and_flushes_the_log(tmp_path, exc):
    p = Params()
    path = tmp_path / "run.csv"
    rig = Recording(p)
    log = RunLog(path)
    with rig, pytest.raises(RunAborted) as err:
        run(rig, Failing(at=30, exc=exc), 5.0, p, log)
    assert rig.written[-1] == 0.0 and rig.written[-2] == 5.0
    assert "0 V" in str(err.value) and str(path) in str(err.value)
    assert err.value.interrupted == isinstance(exc, KeyboardInterrupt)
    with path.open() as fh:  # flushed: readable before close()
        rows = list(csv.reader(fh))
    assert len(rows) == 1 + 30
    log.close()


def test_nan_from_a_controller_is_a_clear_error():
    p = Params()
    rig = Recording(p)
    with rig, pytest.raises(RunAborted, match="controller returned nan V") as err:
        run(rig, Failing(at=3, value=math.nan), 1.0, p)
    assert rig.written[-1] == 0.0
    assert len(err.value.log) == 3


def test_a_duration_must_be_positive():
    p = Params()
    with SimRig(p) as rig, pytest.raises(ValueError, match="duration"):
        run(rig, ZeroVolts(), -1.0, p)


class CountingRig(Rig):
    """A minimal Rig: a cart that moves one count per volt per period (no MuJoCo)."""

    def __init__(self, params):
        self.params, self.x, self.t, self.u, self.closed = params, 0, 0, 0.0, False

    def connect(self):
        self.closed = False

    def read(self):
        return Reading(self.x, 0, self.t)

    def write(self, volts):
        self.u = quantise_volts(volts, self.params.voltage_limit, self.params.pwm_levels)[0]
        return self.u

    def advance(self):
        self.x += round(self.u)
        self.t += 20_000

    def close(self):
        self.u, self.closed = 0.0, True


def test_the_loop_does_not_know_what_rig_it_drives():
    p = Params()
    rig = CountingRig(p)
    with rig:
        log = run(rig, Failing(at=10**9), 0.2, p)
    assert rig.closed and rig.u == 0.0
    data = log.arrays()
    assert math.isnan(data["x"][0])  # no truth on this rig
    assert data["x_counts"][-1] == 45  # 5 V -> 5 counts a period, 9 periods
    assert data["x_dot_est"][-1] == pytest.approx(5 * p.x_resolution / 0.02)


def test_a_ctrl_c_that_a_native_call_swallows_still_stops_the_run_a_period_later():
    """A library that checks for signals and clears the error loses the KeyboardInterrupt (a
    study interrupted so ran on for minutes). The scripts' SIGINT handler also records the
    Ctrl-C, and the loop raises it at the next period: RunAborted, interrupted, at period 6."""
    import os
    import signal

    from controller import interrupts
    from controller.loop import RunAborted
    from controller.supervisor import Supervisor
    from twin.simrig import SimRig

    params = Params()
    supervisor = Supervisor(params)
    periods = []

    def swallowing(obs):
        periods.append(obs.t)
        if len(periods) == 6:
            try:  # as a native call that checks for signals and clears the error
                os.kill(os.getpid(), signal.SIGINT)
                signal.pthread_sigmask(signal.SIG_BLOCK, [])  # a C call: the handler runs
            except KeyboardInterrupt:
                pass
        return supervisor(obs)

    class Swallowing:
        def reset(self):
            supervisor.reset()

        __call__ = staticmethod(swallowing)

    before = signal.getsignal(signal.SIGINT)
    interrupts.install()
    try:
        with SimRig(params, init=(0.0, 0.0, 0.02, 0.0)) as rig:
            with pytest.raises(RunAborted) as info:
                run(rig, Swallowing(), 1.0, params)
    finally:
        signal.signal(signal.SIGINT, before)
    assert info.value.interrupted and len(periods) == 6, periods
    interrupts.check()  # handled: nothing is left to raise
