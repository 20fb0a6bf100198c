"""Wall-clock pacing on absolute deadlines: sleep most of the way, then spin briefly.

Deadlines are t0 + k T. A period whose work overran its deadline is counted, and the schedule
re-anchors to now instead of firing the missed periods back to back (no catch-up bursts).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np


class RealTimePacer:
    """Paces a loop at ``period`` s (``speed`` > 1 runs faster than real time)."""

    def __init__(self, period: float, speed: float = 1.0, spin: float = 0.0015) -> None:
        if not (period > 0 and speed > 0):
            raise ValueError(f"period {period} s and speed {speed} must be positive")
        self.period = period / speed
        self.spin = spin
        self.overruns = 0
        self.periods: list[float] = []
        self._next = 0.0
        self._last = 0.0

    def start(self) -> None:
        """Period 0 starts now."""
        self._last = time.perf_counter()
        self._next = self._last + self.period

    def wait(self) -> None:
        """Block until the next deadline; record the period just ended."""
        now = time.perf_counter()
        if now > self._next:
            self.overruns += 1
            self._next = now             # re-anchor: start the next period at once, no burst
        else:
            remaining = self._next - now - self.spin
            if remaining > 0:
                time.sleep(remaining)
            while time.perf_counter() < self._next:
                pass
        now = time.perf_counter()
        self.periods.append(now - self._last)
        self._last = now
        self._next += self.period


def timing_stats(periods_s: Sequence[float], rtt_ms: Sequence[float], period: float) -> dict:
    """Loop timing in ms: the period p50, the period error |T_k - T| p50/p99/max, and the
    round-trip time p50/p99."""
    periods = np.asarray(periods_s, float) * 1e3
    err = np.abs(periods - period * 1e3)
    rtt = np.asarray(rtt_ms, float)
    rtt = rtt[np.isfinite(rtt)]

    def pct(a: np.ndarray, q: float) -> float | None:
        return float(np.percentile(a, q)) if len(a) else None

    return {"period_ms_p50": pct(periods, 50), "period_err_ms_p50": pct(err, 50),
            "period_err_ms_p99": pct(err, 99), "period_err_ms_max": pct(err, 100),
            "rtt_ms_p50": pct(rtt, 50), "rtt_ms_p99": pct(rtt, 99)}
