"""Pacing on absolute deadlines, the clocks it runs on, and real-time scheduling for the loop.

Deadlines are t0 + k T. A period whose work overran its deadline is counted, and the schedule
re-anchors to now instead of firing the missed periods back to back (no catch-up bursts).

A clock has ``now()`` (s) and ``sleep_until(t)``. :data:`SYSTEM_CLOCK` is the wall clock: it
sleeps most of the way and spins the last ``spin`` s, because a sleep on a loaded PC can wake
late. A virtual clock (hardware/virtual.py) moves only when slept on, so the same loop, pacer
and SerialRig run in virtual time in the tests.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import time
from collections.abc import Sequence
from typing import Protocol

import numpy as np


class Clock(Protocol):
    """What pacing and the serial rig read time from."""

    def now(self) -> float:
        """Seconds on a monotonic clock."""

    def sleep_until(self, t: float) -> None:
        """Return at (or just after) ``t`` s."""


class SystemClock:
    """The wall clock (``time.perf_counter``): sleep, then spin the last ``spin`` s."""

    def __init__(self, spin: float = 0.0015) -> None:
        self.spin = spin

    def now(self) -> float:
        """Seconds on the performance counter."""
        return time.perf_counter()

    def sleep_until(self, t: float) -> None:
        """Sleep to ``spin`` s before ``t``, then spin to ``t``."""
        remaining = t - time.perf_counter() - self.spin
        if remaining > 0:
            time.sleep(remaining)
        while time.perf_counter() < t:
            pass


SYSTEM_CLOCK = SystemClock()


class RealTimePacer:
    """Paces a loop at ``period`` s (``speed`` > 1 runs faster than real time) on ``clock``."""

    def __init__(self, period: float, speed: float = 1.0, clock: Clock = SYSTEM_CLOCK) -> None:
        if not (period > 0 and speed > 0):
            raise ValueError(f"period {period} s and speed {speed} must be positive")
        self.period = period / speed
        self.clock = clock
        self.overruns = 0
        self.periods: list[float] = []
        self._next = 0.0
        self._last = 0.0

    def start(self) -> None:
        """Period 0 starts now."""
        self._last = self.clock.now()
        self._next = self._last + self.period

    def wait(self) -> None:
        """Block until the next deadline; record the period just ended."""
        now = self.clock.now()
        if now > self._next:
            self.overruns += 1
            self._next = now  # re-anchor: start the next period at once, no burst
        else:
            self.clock.sleep_until(self._next)
        now = self.clock.now()
        self.periods.append(now - self._last)
        self._last = now
        self._next += self.period


def timing_stats(periods_s: Sequence[float], rtt_ms: Sequence[float], period: float) -> dict:
    """Loop timing in ms: the period p50, the period error |T_k - T| p50/p99/max and its max
    over the first 10 periods (the ones after the rig arms, where set-up work that slipped
    into the loop shows), and the round-trip time p50/p99."""
    periods = np.asarray(periods_s, float) * 1e3
    err = np.abs(periods - period * 1e3)
    rtt = np.asarray(rtt_ms, float)
    rtt = rtt[np.isfinite(rtt)]

    def pct(a: np.ndarray, q: float) -> float | None:
        return float(np.percentile(a, q)) if len(a) else None

    return {
        "period_ms_p50": pct(periods, 50),
        "period_err_ms_p50": pct(err, 50),
        "period_err_ms_p99": pct(err, 99),
        "period_err_ms_max": pct(err, 100),
        "period_err_ms_first10": pct(err[:10], 100),
        "rtt_ms_p50": pct(rtt, 50),
        "rtt_ms_p99": pct(rtt, 99),
    }


#: SCHED_FIFO priority of the PC's control loop (the emulator, playing the MCU, takes more).
LOOP_PRIORITY = 50
_MCL_CURRENT, _MCL_FUTURE = 1, 2
REALTIME_FIX = (
    "to allow it, run as root, or give your user an rtprio and memlock limit "
    "(/etc/security/limits.d/rig.conf: '@dialout - rtprio 60' and '@dialout - memlock "
    "unlimited', then log in again), or grant the interpreter the capabilities: sudo setcap "
    "cap_sys_nice,cap_ipc_lock+ep $(readlink -f $(which python3))"
)


def enter_realtime(priority: int = LOOP_PRIORITY) -> list[str]:
    """Make this process real-time where the OS allows it: SCHED_FIFO at ``priority`` and all
    its memory locked (no page faults in the loop). Returns warnings for what was refused,
    each with the fix; an empty list means both took effect. Linux only; elsewhere it warns.

    With SCHED_FIFO the loop preempts every ordinary process (a browser, a build) the moment
    its sleep ends, which is what holds the 20 ms period on a busy lab PC.
    """
    warnings = []
    if not hasattr(os, "sched_setscheduler"):
        return [
            "real-time scheduling is not available on this OS; the loop runs at normal "
            "priority and may miss periods when the PC is busy"
        ]
    try:
        # Children (a viewer, a meshcat server) start at normal priority.
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except (OSError, ValueError) as exc:
        warnings.append(
            f"could not switch to real-time scheduling (SCHED_FIFO {priority}: "
            f"{exc.strerror if isinstance(exc, OSError) else exc}); the loop may "
            f"miss periods when the PC is busy; {REALTIME_FIX}"
        )
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        warnings.append(
            f"could not lock the loop's memory (mlockall: {os.strerror(err)}); "
            f"a page fault may stall a period; {REALTIME_FIX}"
        )
    return warnings


def is_realtime() -> bool:
    """True if this process runs under SCHED_FIFO."""
    if not hasattr(os, "sched_getscheduler"):
        return False
    return os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_FIFO
