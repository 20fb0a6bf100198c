"""A shadow twin: the MuJoCo model run in lock-step with a real rig from the same commands, to
show how far the model drifts from the rig (scripts/hardware.py --shadow)."""

from __future__ import annotations

import math

from controller.params import Params
from controller.runlog import Row, RunLog
from twin.simrig import SimRig


class ShadowTwin:
    """A loop observer: starts from the rig's first measured state, then applies each logged
    voltage for one period. ``state()`` is the twin's (x, x_dot, theta, theta_dot)."""

    def __init__(self, params: Params) -> None:
        self.params = params
        self.rig: SimRig | None = None

    def __call__(self, row: Row, log: RunLog) -> None:
        if self.rig is None:
            self.rig = SimRig(self.params, init=(row.x_meas, 0.0, row.theta_meas, 0.0))
            self.rig.connect()
        self.rig.write(0.0 if math.isnan(row.u) else row.u)
        self.rig.advance()

    def state(self) -> tuple[float, float, float, float]:
        """The shadow's true state, or zeros before the first period."""
        return self.rig.state() if self.rig is not None else (0.0, 0.0, 0.0, 0.0)
