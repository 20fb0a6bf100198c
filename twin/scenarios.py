"""The scenarios on the twin: where each starts and what disturbs it (controller.scenarios says
what a scenario is: its duration, controller and fallback, and the paper's bars).

The seed draws a small perturbation of the initial state (unless ``--init`` gives the state
exactly) and the sensor noise, so different seeds give different, reproducible runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.loop import Controller, Observer, run
from controller.metrics import compute_metrics, truth_metrics
from controller.params import Params
from controller.runlog import RunLog
from controller.scenarios import (
    CLOSED_LOOP,
    DEFAULT_SCENARIO,
    SCENARIOS,
    Scenario,
    build_controller,
    get_scenario,
)
from twin.simrig import SimRig

__all__ = [
    "CLOSED_LOOP",
    "DEFAULT_SCENARIO",
    "SCENARIOS",
    "Scenario",
    "Disturbance",
    "Disturbances",
    "START",
    "get_scenario",
    "initial_state",
    "twin_controller",
    "disturbance_observer",
    "make_rig",
    "run_scenario",
]

#: Std of the seeded perturbation of the initial state: (m, m/s, rad, rad/s).
INIT_SPREAD = (0.005, 0.0, 0.005, 0.0)


@dataclass(frozen=True)
class Disturbance:
    """At time ``t`` (s), set the rod's angular velocity to ``theta_dot`` (rad/s)."""

    t: float
    theta_dot: float


@dataclass(frozen=True)
class TwinStart:
    """Where a scenario starts on the twin, (x m, x_dot m/s, theta rad, theta_dot rad/s), and
    what disturbs it."""

    init: tuple[float, float, float, float]
    disturbances: tuple[Disturbance, ...] = ()


#: The twin's start of every scenario in controller.scenarios.SCENARIOS.
START: dict[str, TwinStart] = {
    "swingup": TwinStart((0.0, 0.0, math.pi, 0.0)),
    "hold": TwinStart((0.0, 0.0, 0.03, 0.0)),
    "release": TwinStart((0.0, 0.0, -0.23, 0.0)),
    "kick": TwinStart((0.0, 0.0, 0.0, 0.0), (Disturbance(5.0, -2.0),)),
    "free": TwinStart((0.0, 0.0, math.pi - 0.3, 0.0)),
    "chirp": TwinStart((0.0, 0.0, math.pi, 0.0)),
    "pulses": TwinStart((0.0, 0.0, math.pi, 0.0)),
    "ramp": TwinStart((0.0, 0.0, math.pi, 0.0)),
}
assert set(START) == set(SCENARIOS), "every scenario needs a start on the twin"


def initial_state(
    scenario: Scenario, seed: int, init: Sequence[float] | None = None
) -> tuple[float, ...]:
    """``init`` if given, else the scenario's start plus a seeded perturbation."""
    if init is not None:
        return tuple(float(v) for v in init)
    rng = np.random.default_rng([seed, 1])
    return tuple(
        float(v + s * rng.normal()) for v, s in zip(START[scenario.name].init, INIT_SPREAD)
    )


def twin_controller(
    scenario: Scenario, params: Params, seed: int = 0, duration: float | None = None, **batch
) -> Controller:
    """The scenario's controller; for ``lqr_design = mujoco`` its LQR is designed from this
    twin's linearisation. ``batch``: per-element amplitude and width (Supervisor)."""
    linearisation = None
    if params.lqr_design == "mujoco" and scenario.controller == "supervisor":
        from twin.linearise import mujoco_linearisation

        linearisation = mujoco_linearisation(params)
    return build_controller(scenario, params, seed, duration, linearisation, **batch)


class Disturbances:
    """A scenario's disturbances on the control-period grid, for one rig or a batch of ``shape``:
    each sets the rod's rate at the period nearest its time (its time in periods, rounded), after
    that period's sample and before its physics. The one home of that rule: the loop's observer
    (:func:`disturbance_observer`), the vector environment (twin.envs.vector_env) and the replay of
    a log (twin.replay, :meth:`kicks`)."""

    def __init__(
        self,
        disturbances: Sequence[Disturbance],
        params: Params,
        shape: tuple[int, ...] = (),
    ) -> None:
        pending = sorted(disturbances, key=lambda d: d.t)
        #: (period, theta_dot rad/s) of each disturbance, in time order.
        self.due = [(round(d.t * params.control_rate), d.theta_dot) for d in pending]
        self.done = np.zeros((len(self.due), *shape), bool)

    @classmethod
    def of(cls, scenario_name: str, params: Params, shape: tuple[int, ...] = ()) -> Disturbances:
        """The disturbances of scenario ``scenario_name`` (START)."""
        return cls(START[scenario_name].disturbances, params, shape)

    def apply(self, rig, periods, live=True) -> None:
        """Kick ``rig`` (a SimRig, or a SimBatch where ``periods`` is an array a rig) for every
        disturbance due at ``periods`` (periods since the start) and not yet applied, on the
        rigs where ``live``."""
        for j, (due, theta_dot) in enumerate(self.due):
            now = (np.asarray(periods) >= due) & ~self.done[j] & live
            if now.any():
                if now.ndim:
                    rig.kick(theta_dot, now)
                else:
                    rig.kick(theta_dot)
                self.done[j] |= now

    def restart(self, mask: np.ndarray) -> None:
        """The rigs where ``mask`` is True start again: none of their disturbances is done."""
        self.done &= ~np.asarray(mask)[None, ...]

    def kicks(self, samples: int) -> tuple[tuple[int, float], ...]:
        """(sample, theta_dot) of each disturbance within a log of ``samples`` periods, for a
        replay of that log (twin.replay.Replay)."""
        return tuple((due, w) for due, w in self.due if due < samples)


def disturbance_observer(scenario: Scenario, rig) -> list[Observer]:
    """Observers that apply the scenario's disturbances to the twin (a SimRig or SimBatch) at
    their times (:class:`Disturbances`)."""
    schedule = Disturbances.of(scenario.name, rig.params)
    if not schedule.due:
        return []
    return [lambda row, log: schedule.apply(rig, row.period)]


def make_rig(
    scenario: Scenario, params: Params, seed: int = 0, init: Sequence[float] | None = None
) -> SimRig:
    """A SimRig placed at the scenario's (perturbed) initial state."""
    return SimRig(params, init=initial_state(scenario, seed, init), seed=seed)


def run_scenario(
    name: str,
    params: Params,
    seed: int = 0,
    duration: float | None = None,
    init: Sequence[float] | None = None,
    log: RunLog | None = None,
    observers: Sequence[Observer] = (),
    pacer=None,
    controller: Controller | None = None,
) -> tuple[dict, RunLog]:
    """Run scenario ``name`` on a fresh twin; return (metrics dict, RunLog).

    ``params`` are used as given (apply the scenario's settings with
    ``get_scenario(name).base_params`` first, as the scripts do). ``duration`` (s) and ``init``
    (SI state) override the scenario's; ``log`` receives rows; ``controller`` (a user's
    policy, controller.policy.shielded) replaces the scenario's. The metrics are those every
    rig has, then the twin's ``true_`` extras.
    """
    scenario = get_scenario(name)
    duration = scenario.duration if duration is None else duration
    rig = make_rig(scenario, params, seed, init)
    if controller is None:
        controller = twin_controller(scenario, params, seed, duration)
    log = log if log is not None else RunLog()
    with rig:
        run(
            rig,
            controller,
            duration,
            params,
            log,
            pacer=pacer,
            observers=[*disturbance_observer(scenario, rig), *observers],
        )
    arrays = log.arrays()
    metrics = compute_metrics(arrays, params, getattr(controller, "K", None))
    return {"scenario": name, "seed": seed, **metrics, **truth_metrics(arrays, params)}, log
