"""The twin as Gymnasium environments, over the dm_control environment of twin/envs/env.py.

    import gymnasium
    import twin.envs.gym_env  # registers CartPoleRig-Balance-v0, -Swingup-, -Release-, -Kick-
    env = gymnasium.make("CartPoleRig-Balance-v0")
    obs, info = env.reset(seed=0)      # obs: [x m, x_dot m/s, theta rad, theta_dot rad/s]
    obs, reward, terminated, truncated, info = env.step([2.0])    # volts

The observation is controller.policy.OBSERVATION, the PC's estimate from the quantised counts
at 50 Hz, exactly what ``hardware.py --policy`` gives a policy on the rig. ``info`` has the
volts the rig applied (``volts``) and, with ``true_state=True``, the twin's true state.
``terminated`` is a fall (balance, release, kick); ``truncated`` is the time limit.
Each ``reset(seed=...)`` seeds the episodes: the start's perturbation, the sensor noise and,
with a randomisation, the drawn parameters.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from controller.params import Params
from controller.policy import OBSERVATION
from controller.randomise import Randomisation
from controller.loop import periods_in
from twin.envs.env import TASKS, environment
from twin.scenarios import get_scenario

#: Gymnasium id of each task (twin/envs/env.py TASKS).
IDS = {task: f"CartPoleRig-{task.capitalize()}-v0" for task in TASKS}


class RigEnv(gymnasium.Env):
    """One twin of the rig; ``task`` is one of twin.envs.env.TASKS."""

    metadata = {"render_modes": [], "render_fps": 50}

    def __init__(
        self,
        task: str = "balance",
        params: Params | None = None,
        randomisation: Randomisation | None = None,
        true_state: bool = False,
        time_limit: float | None = None,
    ) -> None:
        self.params = params if params is not None else Params()
        self.dm = environment(task, self.params, randomisation, true_state, time_limit, random=0)
        v = self.params.voltage_limit
        self.action_space = spaces.Box(-v, v, (1,), np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (len(OBSERVATION),), np.float64)
        self._ended = True  # reset() first

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.dm.task.seed(int(self.np_random.integers(2**31)))
        ts = self.dm.reset()
        self._ended = False
        return ts.observation["estimate"].copy(), self._info(ts)

    def step(self, action):
        if self._ended:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset()")
        ts = self.dm.step(np.asarray(action, float).reshape(1))
        ended = self._ended = ts.last()
        terminated = bool(ended and ts.discount == 0.0)
        truncated = bool(ended and not terminated)
        return (
            ts.observation["estimate"].copy(),
            float(ts.reward),
            terminated,
            truncated,
            (self._info(ts)),
        )

    @staticmethod
    def _info(ts) -> dict:
        info = {"volts": float(ts.observation["volts"][0])}
        if "true_state" in ts.observation:
            info["true_state"] = ts.observation["true_state"].copy()
        return info

    def close(self) -> None:
        self.dm.close()


def max_episode_steps(task: str, params: Params | None = None) -> int:
    """The control periods of ``task``'s episode at its default time limit (the scenario's
    duration) and ``params``' control rate: the spec's ``max_episode_steps``, which RL libraries
    read. (A longer ``time_limit`` needs ``gymnasium.make(..., max_episode_steps=N)`` too.)"""
    params = params if params is not None else Params()
    return periods_in(get_scenario(TASKS[task][0]).duration, params)


def register() -> None:
    """Register the ids of :data:`IDS` (an id already registered is left alone). Importing this
    module does it, so after ``import twin.envs.gym_env`` (or
    ``gymnasium.register_envs(twin.envs.gym_env)``, as Gymnasium asks of environment packages)
    ``gymnasium.make("CartPoleRig-Balance-v0")`` works, and
    ``gymnasium.make("twin.envs.gym_env:CartPoleRig-Balance-v0")`` does in any process."""
    for task, env_id in IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id,
                entry_point="twin.envs.gym_env:RigEnv",
                kwargs={"task": task},
                max_episode_steps=max_episode_steps(task),
            )


register()
