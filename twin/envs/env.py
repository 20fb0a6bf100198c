"""The twin as a dm_control environment: a Physics with named accessors, a Task per
closed-loop scenario, and :func:`environment` that builds one.

One environment step is one control period (controller.agent.AgentLoop): the action (V) goes
through the supervisor's shield (the voltage cap, the rail braking) and the PWM quantiser, acts
after the latency, and the next observation is the PC's estimate from the quantised encoder
counts, as on the rig. The observation is

* ``estimate``: [x m, x_dot m/s, theta rad, theta_dot rad/s] (controller.policy.OBSERVATION),
  what a policy on the rig sees (``hardware.py --policy``);
* ``volts``: [the volts the rig applied last period] (0 at the first step);
* ``true_state`` (only with ``true_state=True``): the twin's true [x, x_dot, theta,
  theta_dot], an explicit extra the rig cannot give.

The reward (every task) is dm_control cartpole's smooth one, in [0, 1]:
``upright * centred * small_control`` with upright = (1 + cos theta) / 2, centred =
(1 + max(0, 1 - (x / x_limit)^2)) / 2 and small_control = (4 + max(0, 1 - (u / V)^2)) / 5 for
the applied volts u and the voltage limit V. ``balance``, ``release`` and ``kick`` end (discount
0) when the rod falls out of the LQR region (|theta| >= switch_angle); ``swingup`` runs to its
time limit. Each reset draws a seed (the start's perturbation and the sensor noise) from the
task's random state and, with a :class:`~controller.randomise.Randomisation`, new parameters.
"""

from __future__ import annotations

import collections
import os
from typing import NamedTuple

os.environ.setdefault("MUJOCO_GL", "egl")  # headless: dm_control must not look for X11

import numpy as np  # noqa: E402
from dm_control import mujoco as dm_mujoco  # noqa: E402
from dm_control.mujoco import wrapper  # noqa: E402
from dm_control.rl import control  # noqa: E402
from dm_control.suite import base  # noqa: E402
from dm_env import specs  # noqa: E402

from controller.agent import AgentLoop, fell, reward  # noqa: E402
from controller.estimator import wrap_angle  # noqa: E402
from controller.params import Params  # noqa: E402
from controller.policy import OBSERVATION, observation_vector  # noqa: E402
from controller.randomise import Randomisation  # noqa: E402
from twin.model import build_model  # noqa: E402
from twin.scenarios import disturbance_observer, get_scenario, initial_state  # noqa: E402
from twin.simrig import SimRig  # noqa: E402

#: task name -> (the scenario it starts like, whether a fall ends the episode)
TASKS = {
    "balance": ("hold", True),
    "swingup": ("swingup", False),
    "release": ("release", True),
    "kick": ("kick", True),
}


class RigPhysics(dm_mujoco.Physics):
    """The twin's MuJoCo model for dm_control, stepped by a SimRig on this Physics' own data.

    ``step(n)`` runs n physics steps, a whole number of control periods: each period holds the
    previous command for the latency, then the new one (twin.simrig.SimRig.advance).
    """

    @classmethod
    def for_params(cls, params: Params) -> RigPhysics:
        """The physics of the rig with ``params``."""
        physics = cls.from_model(wrapper.MjModel(build_model(params)))
        physics.params = params
        return physics

    def configure(self, params: Params, init, seed: int) -> SimRig:
        """Start a twin at ``init`` (x, x_dot, theta, theta_dot; SI) with noise ``seed``; a new
        ``params`` rebuilds the model (a randomised episode)."""
        if params != self.params:
            self._reload_from_model(wrapper.MjModel(build_model(params)))  # dm_control's own
            self.params = params
        self.rig = SimRig(params, init, seed, model=self.model.ptr, data=self.data.ptr)
        self.rig.connect()
        return self.rig

    def cart_position(self) -> float:
        """x, m (0 mid-rack, + toward +X)."""
        return float(self.named.data.qpos["cart_slide"][0])

    def cart_velocity(self) -> float:
        """x_dot, m/s."""
        return float(self.named.data.qvel["cart_slide"][0])

    def rod_angle(self) -> float:
        """theta, rad (0 upright, + toward +X), wrapped to (-pi, pi]."""
        return float(wrap_angle(float(self.named.data.qpos["rod_hinge"][0])))

    def rod_angular_velocity(self) -> float:
        """theta_dot, rad/s."""
        return float(self.named.data.qvel["rod_hinge"][0])

    def motor_volts(self) -> float:
        """The voltage the motor acts on now, V (after the PWM and any drive deadband)."""
        return float(self.named.data.ctrl["motor"][0])

    def true_state(self) -> np.ndarray:
        """[x, x_dot, theta, theta_dot] of the twin, SI (theta wrapped)."""
        return np.array(
            [
                self.cart_position(),
                self.cart_velocity(),
                self.rod_angle(),
                self.rod_angular_velocity(),
            ]
        )

    def step(self, nstep: int = 1) -> None:
        """Run ``nstep`` physics steps, a whole number of control periods."""
        periods, rest = divmod(nstep, self.params.steps_per_period)
        if rest:
            raise ValueError(
                f"step({nstep}): the rig steps whole control periods of "
                f"{self.params.steps_per_period} physics steps"
            )
        for _ in range(periods):
            self.rig.advance()


class RigTask(base.Task):
    """A closed-loop task of the rig (see the module's docstring for the observation and the
    reward). ``random``: a seed or numpy RandomState for the episodes' seeds and draws."""

    def __init__(
        self,
        name: str,
        params: Params,
        randomisation: Randomisation | None = None,
        true_state: bool = False,
        random=None,
    ) -> None:
        if name not in TASKS:
            raise ValueError(f"unknown task {name!r}; the tasks are {', '.join(TASKS)}")
        super().__init__(random=random)
        self.name, self.params = name, params
        scenario, self.ends_on_fall = TASKS[name]
        self.scenario = get_scenario(scenario)
        self.randomisation, self.with_truth = randomisation, true_state
        self.agent: AgentLoop | None = None

    def seed(self, seed: int) -> None:
        """Restart the random state of the episodes' seeds and draws."""
        self._random = np.random.RandomState(seed)

    def initialize_episode(self, physics: RigPhysics) -> None:
        episode = draw_episode(self.random, self.scenario, self.params, self.randomisation)
        self.episode_params = episode.params
        rig = physics.configure(episode.params, episode.init, episode.seed)
        self.agent = AgentLoop(rig, episode.params)
        self.agent.reset()
        self._disturbances = disturbance_observer(self.scenario, rig)

    def before_step(self, action, physics: RigPhysics) -> None:
        row = self.agent.act(float(np.asarray(action).reshape(-1)[0]))
        for observer in self._disturbances:  # after the sample, as in the loop
            observer(row, None)

    def after_step(self, physics: RigPhysics) -> None:
        self.agent.sense()  # physics.step let the period pass

    def action_spec(self, physics: RigPhysics) -> specs.BoundedArray:
        v = self.params.voltage_limit
        return specs.BoundedArray((1,), np.float64, -v, v, name="volts")

    def observation_spec(self, physics: RigPhysics) -> collections.OrderedDict:
        spec = collections.OrderedDict(
            estimate=specs.Array((len(OBSERVATION),), np.float64, name="estimate"),
            volts=specs.Array((1,), np.float64, name="volts"),
        )
        if self.with_truth:
            spec["true_state"] = specs.Array((4,), np.float64, name="true_state")
        return spec

    def get_observation(self, physics: RigPhysics) -> collections.OrderedDict:
        row = self.agent.row
        out = collections.OrderedDict(
            estimate=observation_vector(self.agent.obs),
            volts=np.array([row.u if row is not None else 0.0]),
        )
        if self.with_truth:
            out["true_state"] = physics.true_state()
        return out

    def get_reward(self, physics: RigPhysics) -> float:
        return float(reward(self.agent.obs, self.agent.row.u, self.episode_params))

    def get_termination(self, physics: RigPhysics) -> float | None:
        if self.ends_on_fall and fell(self.agent.obs, self.episode_params):
            return 0.0
        return None


class Episode(NamedTuple):
    """An episode's draw: the seed of its start's perturbation, its sensor noise and its
    parameters' draw; its parameters; its true initial state (x, x_dot, theta, theta_dot)."""

    seed: int
    params: Params
    init: tuple[float, ...]


def draw_episode(random: np.random.RandomState, scenario, params: Params, randomisation) -> Episode:
    """The next :class:`Episode`, drawn from ``random``."""
    seed = int(random.randint(2**31))
    if randomisation is not None:
        params = randomisation.draw(params, np.random.default_rng(seed))
    return Episode(seed, params, initial_state(scenario, seed))


def environment(
    task: str = "balance",
    params: Params | None = None,
    randomisation: Randomisation | None = None,
    true_state: bool = False,
    time_limit: float | None = None,
    random=None,
) -> control.Environment:
    """A dm_control environment of the rig: ``task`` (TASKS), at ``params`` (the defaults),
    for ``time_limit`` s (the scenario's duration by default); one step is one control period."""
    params = params if params is not None else Params()
    rig_task = RigTask(task, params, randomisation, true_state, random)
    limit = rig_task.scenario.duration if time_limit is None else time_limit
    return control.Environment(
        RigPhysics.for_params(params),
        rig_task,
        time_limit=limit,
        control_timestep=params.control_period,
    )
