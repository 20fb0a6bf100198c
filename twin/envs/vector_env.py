"""N twins of the rig as one Gymnasium vector environment, stepped together.

The rigs are one :class:`~twin.simrig.SimBatch` (one ``mujoco.rollout`` call a control period,
on ``nthread`` threads) run by the one AgentLoop, the estimator, the shield and the reward
given arrays: sub-environment i with seed s_i gives the same bits as ``RigEnv`` reset with
seed s_i and given the same actions (tests/test_env.py). Episodes reset on the step after they
end (Gymnasium's next-step autoreset): that step ignores the action and returns the new
episode's first observation, reward 0.

Domain randomisation may draw only the parameters that the MuJoCo model alone reads
(:data:`MODEL_PARAMETERS`): one batch shares its estimator, shield and latency.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode

from controller.agent import AgentLoop, fell, reward
from controller.params import Params
from controller.policy import OBSERVATION, observation_vector
from controller.randomise import Randomisation
from controller.loop import periods_in
from twin.studies.batch import MODEL_PARAMETERS
from twin.envs.env import TASKS, draw_episode
from twin.model import build_model
from twin.scenarios import Disturbances, get_scenario
from twin.simrig import SimBatch


class RigVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` twins of ``task`` (twin.envs.env.TASKS), each episode at most ``time_limit`` s
    (the scenario's duration by default)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        task: str = "balance",
        params: Params | None = None,
        randomisation: Randomisation | None = None,
        time_limit: float | None = None,
        nthread: int = 2,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; the tasks are {', '.join(TASKS)}")
        self.params = params if params is not None else Params()
        if randomisation is not None:
            other = [n for n, _, _ in randomisation.ranges if n not in MODEL_PARAMETERS]
            if other:
                raise ValueError(
                    f"a vector environment can randomise only {', '.join(MODEL_PARAMETERS)}; "
                    f"not {', '.join(other)} (use RigEnv for those)"
                )
        self.num_envs, self.task, self.randomisation = num_envs, task, randomisation
        scenario_name, self.ends_on_fall = TASKS[task]
        self.scenario = get_scenario(scenario_name)
        limit = self.scenario.duration if time_limit is None else time_limit
        self._step_limit = periods_in(limit, self.params)  # as dm_control counts
        self.nthread = nthread
        self._models: dict[Params, object] = {}
        v = self.params.voltage_limit
        self.single_action_space = spaces.Box(-v, v, (1,), np.float64)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (len(OBSERVATION),), np.float64)
        self.action_space = spaces.Box(-v, v, (num_envs, 1), np.float64)
        self.observation_space = spaces.Box(
            -np.inf, np.inf, (num_envs, len(OBSERVATION)), np.float64
        )
        self.rig: SimBatch | None = None

    def _model(self, params: Params):
        if params not in self._models:
            self._models[params] = build_model(params)
        return self._models[params]

    def _episodes(self, which: Sequence[int]):
        """Draw the next twin.envs.env.Episode of each sub-environment in ``which``."""
        out = []
        for i in which:
            random = np.random.RandomState(int(self._rngs[i].integers(2**31)))
            out.append(draw_episode(random, self.scenario, self.params, self.randomisation))
        return out

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        """Every sub-environment's first observation; ``seed`` int s seeds sub-env i with
        s + i, a list seeds each."""
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        self._rngs = [seeding.np_random(s)[0] for s in seeds]
        episodes = self._episodes(range(self.num_envs))
        if self.rig is not None:
            self.rig.close()
        self.rig = SimBatch(
            self.params,
            [e.init for e in episodes],
            [e.seed for e in episodes],
            [self._model(e.params) for e in episodes],
            self.nthread,
        )
        self.rig.connect()
        self.agent = AgentLoop(self.rig, self.params)
        self.agent.reset()
        self._periods = np.zeros(self.num_envs, int)
        self._disturbances = Disturbances.of(self.scenario.name, self.params, (self.num_envs,))
        self._ended = np.zeros(self.num_envs, bool)
        return observation_vector(self.agent.obs), {}

    def step(self, actions):
        actions = np.asarray(actions, float).reshape(self.num_envs)
        restart = self._ended
        row = self.agent.act(np.where(restart, 0.0, actions))
        self._disturbances.apply(self.rig, self._periods, ~restart)  # as the loop does
        self.rig.advance()
        if restart.any():
            episodes = self._episodes(np.flatnonzero(restart))
            self.rig.restart(
                restart,
                [e.init for e in episodes],
                [e.seed for e in episodes],
                [self._model(e.params) for e in episodes],
            )
            self.agent.estimator.restart(restart)
        obs = self.agent.sense()
        self._periods = np.where(restart, 0, self._periods + 1)
        self._disturbances.restart(restart)
        rewards = np.where(restart, 0.0, reward(obs, row.u, self.params))
        truncated = (self._periods >= self._step_limit) & ~restart
        fallen = fell(obs, self.params) if self.ends_on_fall else np.zeros(self.num_envs, bool)
        terminated = fallen & ~truncated & ~restart
        self._ended = terminated | truncated
        return observation_vector(obs), rewards, terminated, truncated, {}

    def close_extras(self, **kwargs) -> None:
        if self.rig is not None:
            self.rig.close()
