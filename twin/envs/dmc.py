"""The twin's model and the supervisor driven through dm_control's control.Environment, for a
speed comparison with the project's own loop (scripts/bench.py)."""

from __future__ import annotations

import collections
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless: dm_control must not look for X11

import numpy as np  # noqa: E402
from dm_control import mujoco as dm_mujoco  # noqa: E402
from dm_control.rl import control  # noqa: E402

from controller.estimator import Estimator  # noqa: E402
from controller.params import Params  # noqa: E402
from controller.rig import Reading, quantise_volts  # noqa: E402
from twin.model import CART, ROD, build_spec  # noqa: E402
from twin.simrig import sense  # noqa: E402


class CountsTask(control.Task):
    """Starts from ``init``; observes encoder counts and the MCU time; acts with volts."""

    def __init__(self, params: Params, init) -> None:
        super().__init__()
        self.params, self.init = params, init

    def initialize_episode(self, physics) -> None:
        x, xd, th, thd = self.init
        physics.named.data.qpos["cart_slide"] = x
        physics.named.data.qpos["rod_hinge"] = th
        physics.named.data.qvel["cart_slide"] = xd
        physics.named.data.qvel["rod_hinge"] = thd

    def before_step(self, action, physics) -> None:
        p = self.params
        physics.set_control([quantise_volts(float(action[0]), p.voltage_limit, p.pwm_levels)[0]])

    def get_observation(self, physics):
        qpos = physics.data.qpos
        x_counts, theta_counts, t_us = sense(
            qpos[CART], qpos[ROD], physics.data.time, (0.0, 0.0), self.params
        )
        return collections.OrderedDict(
            x_counts=np.array([x_counts]),
            theta_counts=np.array([theta_counts]),
            t_us=np.array([t_us]),
        )

    def get_reward(self, physics) -> float:
        return 0.0

    def action_spec(self, physics):
        from dm_env import specs

        return specs.BoundedArray(
            (1,), float, -self.params.voltage_limit, self.params.voltage_limit
        )


def run_dm_control(params: Params, controller, init, seconds: float) -> int:
    """Run ``controller`` for ``seconds`` through control.Environment; return the steps."""
    spec = build_spec(params)
    spec.compile()
    physics = dm_mujoco.Physics.from_xml_string(spec.to_xml())
    env = control.Environment(
        physics, CountsTask(params, init), time_limit=seconds, n_sub_steps=params.steps_per_period
    )
    estimator = Estimator(params)
    controller.reset()
    ts = env.reset()
    steps = 0
    while not ts.last():
        o = ts.observation
        obs = estimator.update(
            Reading(int(o["x_counts"][0]), int(o["theta_counts"][0]), int(o["t_us"][0]))
        )
        u, _ = controller(obs)
        ts = env.step([u])
        steps += 1
    return steps
