"""A shadow twin: the MuJoCo model run beside a real rig from the same commands, re-anchored to
the measured state every ``horizon`` s, so it shows how well the model predicts the rig over
that horizon (scripts/hardware.py --shadow).

An open-loop shadow falls while the rig balances (an upright rod is unstable, and the two part
within a second); re-anchored, the shadow's error at the end of each window is the model's
prediction error, the quantity scripts/compare.py reports, live. It steps on the nominal
control period (SimRig, by twin.simrig.period_steps), where compare.py replays each window on
the log's own time base (twin.replay): a rig's jitter makes the two differ a little.
"""

from __future__ import annotations

import math
import sys
from collections import deque
from collections.abc import Callable

import numpy as np

from controller.params import Params
from controller.runlog import Row, RunLog
from twin.fitting.compare import X_GATE, X_HORIZON
from twin.simrig import SimRig


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr, flush=True)


class ShadowTwin:
    """A loop observer. Every ``horizon`` s it compares its state with the measured one, then
    re-anchors to the measurement; it warns (once until it recovers) when the RMS of x's error
    over the last ``window`` comparisons passes ``x_gate`` m: the model has gone stale.

    ``state()`` is the shadow's (x, x_dot, theta, theta_dot), for the viewer."""

    def __init__(
        self,
        params: Params,
        horizon: float = X_HORIZON,
        x_gate: float = X_GATE,
        window: int = 10,
        warn: Callable[[str], None] = _warn,
    ) -> None:
        self.params = params
        self.k = max(1, round(horizon * params.control_rate))
        self.horizon, self.x_gate, self.warn = horizon, x_gate, warn
        # The model is compiled here, before the run arms the rig: compiling it at the first
        # period held the second command past the MCU's watchdog on a busy PC, and it
        # stopped the run.
        self.rig = SimRig(self.params.replace(x_noise=0.0, theta_noise=0.0))
        self.rig.connect()
        self._anchored = False
        self.errors: list[tuple[float, float]] = []  # (x m, theta rad) at each comparison
        self._recent: deque[float] = deque(maxlen=window)
        self._since = 0
        self._previous_u = 0.0
        self._stale = False

    def __call__(self, row: Row, log: RunLog) -> None:
        measured = (row.x_meas, row.x_dot_est, row.theta_meas, row.theta_dot_est)
        if not self._anchored:
            self.rig.reanchor(measured, 0.0)
            self._anchored = True
        elif self._since == self.k:
            self._compare(row)
            self.rig.reanchor(measured, self._previous_u)
            self._since = 0
        u = 0.0 if math.isnan(row.u) else float(row.u)
        self.rig.write(u)
        self.rig.advance()
        self._previous_u = u
        self._since += 1

    def _compare(self, row: Row) -> None:
        x, _, theta, _ = self.rig.state()
        d_theta = math.remainder(theta - row.theta_meas, 2 * math.pi)
        self.errors.append((x - row.x_meas, d_theta))
        self._recent.append((x - row.x_meas) ** 2)
        rms = math.sqrt(sum(self._recent) / len(self._recent))
        if rms > self.x_gate and not self._stale and len(self._recent) == self._recent.maxlen:
            self._stale = True
            self.warn(
                f"the shadow twin predicts x {self.horizon:g} s ahead {rms * 1e3:.1f} mm "
                f"RMS off (gate {self.x_gate * 1e3:g} mm) at t = {row.t:.1f} s: the model "
                "has gone stale; fit it again (scripts/identify.py)"
            )
        elif rms <= self.x_gate:
            self._stale = False

    def metrics(self) -> dict[str, float | None]:
        """The RMS prediction errors over the run (m, rad), for the run's metrics."""
        if not self.errors:
            return {"shadow_x_error": None, "shadow_theta_error": None}
        e = np.array(self.errors)
        return {
            "shadow_x_error": float(np.sqrt(np.mean(e[:, 0] ** 2))),
            "shadow_theta_error": float(np.sqrt(np.mean(e[:, 1] ** 2))),
        }

    def state(self) -> tuple[float, float, float, float]:
        """The shadow's true state, or zeros before the first period."""
        return self.rig.state() if self._anchored else (0.0, 0.0, 0.0, 0.0)
