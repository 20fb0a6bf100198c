"""A connected rig in real time as a Gymnasium environment, with an automatic reset.

    from hardware.serial_rig import SerialRig
    from twin.envs.realtime import RealTimeRigEnv
    with SerialRig("/dev/ttyUSB0", params) as rig:
        env = RealTimeRigEnv(rig, params, time_limit=10.0)
        obs, info = env.reset()          # re-centres the cart, waits for the rod to hang still
        obs, reward, terminated, truncated, info = env.step([2.0])   # one 20 ms period

The observation, the action (V), the reward (controller.agent.reward) and the period are the
twin's (twin/envs/gym_env.py, task ``swingup``): a policy trained on the twin runs here unchanged.
Every command, the agent's and the reset's, goes through the supervisor's shield (the voltage
cap, the rail braking), and the MCU's watchdog stops the motor if ``step`` is not called within
its timeout. Each ``step`` waits for the period's wall-clock deadline. An episode is a run of
the rig's: at its time limit the last ``step`` commands 0 V and disarms (``Rig.stop``), so a
learner may take as long as it likes between episodes, and ``reset`` starts the next run
(``Rig.begin_run``), whose first command arms again. An agent that pauses inside an episode
has the motor stopped by the watchdog; the next ``reset`` warns with the fault, and its ARM
clears it. The episode starts with
the rod hanging, as a real rig's does, so its task is the swing-up; it is truncated at
``time_limit``.

The reset, at the control rate: the cart is driven to the middle of the rack
(controller.laws.centring: the push that overcomes the rack's friction, plus the parameters'
centring_gain beyond the tolerance and centring_damping, at most ``centring_voltage``) until it
is within ``centre_tolerance`` and at rest; then the motor is at 0 V until the rod's count has
not moved for ``still_seconds``. Either failing within ``settle_timeout`` is a RuntimeError
that says what to do; any error stops the rig (controller.loop.safe_stop).
"""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
from gymnasium import spaces

from controller import laws
from controller.agent import AgentLoop, reward
from controller.loop import periods_in, safe_stop
from controller.pacing import RealTimePacer
from controller.params import Params
from controller.policy import OBSERVATION, observation_vector
from controller.rig import FaultBeforeRunWarning, Rig, RigFault
from controller.runlog import RunLog


class RealTimeRigEnv(gymnasium.Env):
    """``rig`` (connected; a SerialRig, or a SimRig paced to real time) as an environment."""

    metadata = {"render_modes": [], "render_fps": 50}

    def __init__(
        self,
        rig: Rig,
        params: Params,
        time_limit: float = 10.0,
        log: RunLog | None = None,
        centre_tolerance: float = 0.01,
        centring_voltage: float = 3.0,
        still_seconds: float = 1.0,
        settle_timeout: float = 60.0,
        pacer: RealTimePacer | None = None,
    ) -> None:
        self.rig, self.params = rig, params
        self.agent = AgentLoop(rig, params, log=log)
        self.pacer = pacer if pacer is not None else RealTimePacer(params.control_period)
        self.limit = periods_in(time_limit, params)
        if time_limit < params.control_period:
            raise ValueError(
                f"time_limit = {time_limit!r} s is shorter than one control period "
                f"({params.control_period:g} s); give an episode at least one period"
            )
        self.tolerance, self.centring_voltage = centre_tolerance, centring_voltage
        self.still, self.timeout = still_seconds, settle_timeout
        v = params.voltage_limit
        self.action_space = spaces.Box(-v, v, (1,), np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (len(OBSERVATION),), np.float64)
        self._started = False
        self._steps = None  # reset() first

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        try:
            self._end_episode()
            self.rig.begin_run()
            if not self._started:
                self.pacer.start()
                self._started = True
            self.agent.reset()
            self._centre()
            self._wait_still()
            obs = self.agent.reset()  # the episode's period 0
        except BaseException:
            safe_stop(self.rig)
            raise
        self._steps = 0
        return observation_vector(obs), {}

    def step(self, action):
        if self._steps is None or self._steps >= self.limit:
            raise RuntimeError("the episode has ended (truncated): call reset()")
        try:
            row = self._period(float(np.asarray(action, float).reshape(-1)[0]))
            if self._steps + 1 >= self.limit:
                self.rig.stop()  # the run ends: 0 V and disarmed until the next reset
        except BaseException:
            safe_stop(self.rig)
            raise
        self._steps += 1
        obs = self.agent.obs
        return (
            observation_vector(obs),
            float(reward(obs, row.u, self.params)),
            False,
            self._steps >= self.limit,
            {"volts": row.u},
        )

    def close(self) -> None:
        """End the episode: 0 V and disarmed (the rig stays connected; its owner closes it).
        A fault that had stopped it already (the watchdog's) is a warning, as in reset."""
        try:
            self._end_episode()
        except BaseException:
            safe_stop(self.rig)
            raise

    # --- the period and the reset ----------------------------------------------------------
    def _end_episode(self) -> None:
        """Stop an episode left before its limit (nothing if it ended there). A fault that
        ended it (the watchdog's, after a pause) was a safe stop already, and the reset is
        the new run that P2 waits for: it is a FaultBeforeRunWarning with the rig's message,
        not an error, and the next ARM clears a latched fault (D3). A line that is gone
        fails the reset's first period instead."""
        try:
            self.rig.stop()
        except RigFault as exc:
            warnings.warn(
                f"the episode before this reset ended in a fault: {exc}",
                FaultBeforeRunWarning,
                stacklevel=3,
            )

    def _period(self, volts: float):
        """One control period: the volts through the shield, then the wall-clock deadline."""
        row = self.agent.act(volts)
        self.rig.advance()
        self.pacer.wait()
        self.agent.sense()
        return row

    def _centre(self) -> None:
        """Drive the cart to the middle of the rack and let it stop there."""
        p, calm, cap = self.params, 0, self.centring_voltage
        for _ in range(round(self.timeout * p.control_rate)):
            obs = self.agent.obs
            if abs(obs.x) < self.tolerance and abs(obs.x_dot) < 0.01:
                calm += 1
                if calm * p.control_period >= 0.5:
                    self._period(0.0)
                    return
            else:
                calm = 0
            self._period(float(np.clip(self._centring(obs), -cap, cap)))
        raise RuntimeError(
            f"the cart did not settle within {self.tolerance * 1000:g} mm of the middle in "
            f"{self.timeout:g} s (now at {self.agent.obs.x * 1000:.0f} mm); check that the cart "
            "runs freely and the motor's sign (scripts/commission.py)"
        )

    def _wait_still(self) -> None:
        """0 V until the rod's count has not moved for ``still_seconds``."""
        p = self.params
        last, since = self.agent.reading.theta_counts, 0
        for _ in range(round(self.timeout * p.control_rate)):
            self._period(0.0)
            now = self.agent.reading.theta_counts
            since = since + 1 if now == last else 0
            last = now
            if since * p.control_period >= self.still:
                return
        raise RuntimeError(
            f"the rod did not come to rest within {self.timeout:g} s; steady it by hand, or "
            "give settle_timeout more time"
        )

    def _centring(self, obs) -> float:
        """The reset's volts (controller.laws.centring): the push that overcomes the rack's
        friction (cart_friction / motor_gain) and the centring gains of the parameters."""
        p = self.params
        push = p.cart_friction / p.motor_gain
        return float(
            laws.centring(
                obs.x, obs.x_dot, self.tolerance, push, p.centring_gain, p.centring_damping
            )
        )
