"""Named scenarios: the paper's experiments (section 6) and two open-loop model checks.

A scenario fixes the initial true state, the default duration, the controller and any
disturbance. The seed draws a small perturbation of the initial state (unless ``--init`` gives
the state exactly) and the sensor noise, so different seeds give different, reproducible runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.loop import Controller, Observer, run
from controller.metrics import compute_metrics
from controller.openloop import Chirp, ZeroVolts
from controller.params import Params
from controller.runlog import RunLog
from controller.supervisor import Supervisor
from twin.simrig import SimRig

#: Std of the seeded perturbation of the initial state: (m, m/s, rad, rad/s).
INIT_SPREAD = (0.005, 0.0, 0.005, 0.0)


@dataclass(frozen=True)
class Disturbance:
    """At time ``t`` (s), set the rod's angular velocity to ``theta_dot`` (rad/s)."""

    t: float
    theta_dot: float


@dataclass(frozen=True)
class Scenario:
    """A named experiment. ``init`` is (x m, x_dot m/s, theta rad, theta_dot rad/s)."""

    name: str
    description: str
    init: tuple[float, float, float, float]
    duration: float
    controller: str = "supervisor"
    disturbances: tuple[Disturbance, ...] = field(default=())


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("swingup", "paper Fig. 6: swing-up from hanging at rest, then the catch",
             (0.0, 0.0, math.pi, 0.0), 30.0),
    Scenario("hold", "paper Fig. 7: held upright; the cart hunts about 10 cm",
             (0.0, 0.0, 0.03, 0.0), 60.0),
    Scenario("release", "paper Fig. 8: released from theta = -0.23 rad at rest",
             (0.0, 0.0, -0.23, 0.0), 10.0),
    Scenario("kick", "paper Fig. 9: balanced, then theta_dot = -2 rad/s at t = 5 s",
             (0.0, 0.0, 0.0, 0.0), 20.0, disturbances=(Disturbance(5.0, -2.0),)),
    Scenario("free", "open loop: 0 V, rod released 0.3 rad from hanging",
             (0.0, 0.0, math.pi - 0.3, 0.0), 10.0, controller="zero"),
    Scenario("chirp", "open loop: a seeded voltage chirp on the hanging rod",
             (0.0, 0.0, math.pi, 0.0), 10.0, controller="chirp"),
)}
DEFAULT_SCENARIO = "swingup"
CLOSED_LOOP = ("swingup", "hold", "release", "kick")


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; a ValueError lists the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose one of "
                         f"{', '.join(SCENARIOS)}") from None


def initial_state(scenario: Scenario, seed: int, init: Sequence[float] | None = None
                  ) -> tuple[float, ...]:
    """``init`` if given, else the scenario's start plus a seeded perturbation."""
    if init is not None:
        return tuple(float(v) for v in init)
    rng = np.random.default_rng([seed, 1])
    return tuple(float(v + s * rng.normal()) for v, s in zip(scenario.init, INIT_SPREAD))


def build_controller(scenario: Scenario, params: Params, seed: int = 0,
                     duration: float | None = None) -> Controller:
    """The scenario's controller. The supervisor's LQR follows ``params.lqr_design``."""
    if scenario.controller == "zero":
        return ZeroVolts()
    if scenario.controller == "chirp":
        return Chirp(duration=duration or scenario.duration, seed=seed)
    linearisation = None
    if params.lqr_design == "mujoco":
        from twin.linearise import mujoco_linearisation
        linearisation = mujoco_linearisation(params)
    return Supervisor(params, linearisation=linearisation)


def disturbance_observer(scenario: Scenario, rig: SimRig) -> list[Observer]:
    """Observers that apply the scenario's disturbances to the twin at their times."""
    pending = sorted(scenario.disturbances, key=lambda d: d.t)
    if not pending:
        return []

    def apply(row: tuple, log) -> None:
        while pending and row[0] >= pending[0].t - 1e-9:
            rig.kick(pending.pop(0).theta_dot)

    return [apply]


def make_rig(scenario: Scenario, params: Params, seed: int = 0,
             init: Sequence[float] | None = None) -> SimRig:
    """A SimRig placed at the scenario's (perturbed) initial state."""
    return SimRig(params, init=initial_state(scenario, seed, init), seed=seed)



def run_scenario(name: str, params: Params, seed: int = 0, duration: float | None = None,
                 init: Sequence[float] | None = None, log=None,
                 observers: Sequence[Observer] = (), pacer=None):
    """Run scenario ``name`` on a fresh twin; return (metrics dict, RunLog).

    ``duration`` (s) and ``init`` (SI state) override the scenario's; ``log`` receives rows.
    """
    scenario = get_scenario(name)
    duration = scenario.duration if duration is None else duration
    rig = make_rig(scenario, params, seed, init)
    controller = build_controller(scenario, params, seed, duration)
    log = log if log is not None else RunLog()
    with rig:
        run(rig, controller, duration, params, log, pacer=pacer,
            observers=[*disturbance_observer(scenario, rig), *observers])
    metrics = compute_metrics(log.arrays(), params, getattr(controller, "K", None))
    return {"scenario": name, "seed": seed, **metrics}, log
