"""The one control loop turned inside out, for an agent that chooses each period's volts.

:class:`AgentLoop` runs the periods of controller.loop one at a time: :meth:`reset` reads the
rig and estimates the first observation; :meth:`act` sends the agent's volts through the
supervisor's shield (the voltage cap, then the rail braking) and writes them; :meth:`advance`
lets the period pass and estimates the next observation. The halves are the loop's own
(controller.loop.sense and act), in the loop's order, so an agent sees exactly what a
controller sees, on any Rig: a SimRig, a SimBatch (arrays, one element a rig) or a SerialRig.
"""

from __future__ import annotations

from typing import Any

from controller.arrays import cos, maximum
from controller.estimator import Estimator, Observation
from controller.loop import act, sense
from controller.modes import POLICY
from controller.params import Params
from controller.rig import Reading, Rig
from controller.runlog import Row, RunLog
from controller.supervisor import Shielded


class _Pending:
    """The agent's volts of this period, as a controller for the shield."""

    u: Any = 0.0

    def reset(self) -> None:
        self.u = 0.0

    def __call__(self, obs: Observation) -> tuple[Any, str]:
        return self.u, POLICY


class AgentLoop:
    """One period at a time on a connected ``rig``; rows go to ``log`` if given.

    Args:
        rig: a connected Rig.
        params: the run's parameters (rate, encoder, the shield's limits).
        cap: the voltage cap of the shield, V (``params.voltage_limit`` by default).
        log: receives each period's row (None keeps nothing: a long training run).
    """

    def __init__(
        self, rig: Rig, params: Params, cap: float | None = None, log: RunLog | None = None
    ) -> None:
        self.rig, self.params, self.log = rig, params, log
        self._pending = _Pending()
        cap = params.voltage_limit if cap is None else cap
        self.shield = Shielded(self._pending, params, cap)
        self.estimator = Estimator(params)
        self.period = 0
        self.obs: Observation | None = None
        self.reading: Reading | None = None
        self.row: Row | None = None

    def reset(self) -> Observation:
        """Start an episode at the rig's present state: period 0's observation."""
        self.estimator.reset()
        self.shield.reset()
        self.period = 0
        self.reading, self.obs = sense(self.rig, self.estimator)
        return self.obs

    def act(self, volts: Any) -> Row:
        """Send ``volts`` (V; an array for a batch) through the shield to the rig: the row of
        this period, with ``u_cmd`` the shielded command and ``u`` what the rig applied."""
        self._pending.u = volts
        u, mode = self.shield(self.obs)
        self.row = act(self.rig, self.reading, self.obs, u, mode, self.log, self.period)
        return self.row

    def advance(self) -> Observation:
        """Let the period pass on the rig; the next period's observation."""
        self.rig.advance()
        return self.sense()

    def sense(self) -> Observation:
        """The next period's observation, read from the rig as it is now (after an advance,
        and after any restart of a batch's rigs)."""
        self.period += 1
        self.reading, self.obs = sense(self.rig, self.estimator)
        return self.obs


def reward(obs, u, params: Params):
    """The environments' reward in [0, 1] for an observation and the applied volts ``u`` (V;
    floats or a batch's arrays): upright * centred * small_control, with upright =
    (1 + cos theta) / 2, centred = (1 + max(0, 1 - (x / x_limit)^2)) / 2 and small_control =
    (4 + max(0, 1 - (u / voltage_limit)^2)) / 5 (dm_control cartpole's smooth reward)."""
    x, v = obs.x / params.x_limit, u / params.voltage_limit
    upright = (1.0 + cos(obs.theta)) / 2.0
    centred = (1.0 + maximum(0.0, 1.0 - x * x)) / 2.0
    small_control = (4.0 + maximum(0.0, 1.0 - v * v)) / 5.0
    return upright * centred * small_control


def fell(obs, params: Params):
    """Whether the rod is out of the LQR region, |theta| >= switch_angle (float or array)."""
    return abs(obs.theta) >= params.switch_angle
