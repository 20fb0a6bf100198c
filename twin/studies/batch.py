"""Batched closed-loop runs of the twin: many candidates x many cases at once.

The batch is one :class:`~twin.simrig.SimBatch` (every rig stepped by one mujoco.rollout call a
control period, on ``nthread`` threads) run by the one control loop (controller.loop.run) with
the one Supervisor, given arrays: the estimator, the laws, the quantiser and the metrics are
the code a single run uses, element by element, so a rig of the batch gives the same bits as
its own run (tests/test_batch.py). Each case has its own model (its friction level).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from controller.loop import RunAborted, run
from controller.metrics import compute_metrics
from controller.params import Params
from controller.runlog import RunLog
from twin.model import build_model
from twin.scenarios import disturbance_observer, get_scenario, initial_state, twin_controller
from twin.simrig import SimBatch

#: The log columns the metrics read (a long batch keeps only these in memory).
METRIC_COLUMNS = ("t", "x_meas", "theta_meas", "u", "mode")


#: The parameters a batch's rigs may each have their own. A batch shares one estimator, one
#: controller and one latency, made from its base parameters (the LQR's design reads five of
#: these, at the base's values), so a rig's own values reach only its MuJoCo model.
MODEL_PARAMETERS = (
    "cart_mass",
    "rod_mass",
    "rod_length",
    "cart_friction",
    "rod_damping",
    "motor_gain",
    "motor_damping",
)


@dataclass(frozen=True)
class Case:
    """One uncertain condition: a scenario, the friction level (N), the seed, and any other
    model parameters of this rig as ``(name, value)`` pairs (names in MODEL_PARAMETERS)."""

    scenario: str
    friction: float
    seed: int
    changes: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        allowed = [n for n in MODEL_PARAMETERS if n != "cart_friction"]  # that is `friction`
        other = [n for n, _ in self.changes if n not in allowed]
        if other:
            raise ValueError(f"a case may change only {', '.join(allowed)}; not {other}")

    def params(self, params: Params) -> Params:
        """This rig's parameters: ``params`` with the case's friction and changes."""
        return params.replace(cart_friction=self.friction, **dict(self.changes))


def _scenario_of(cases: Sequence[Case]):
    """The one scenario of ``cases``; an open-loop programme (drawn from its seed, one for a
    batch) must have one seed too."""
    names = {c.scenario for c in cases}
    if len(names) != 1:
        raise ValueError(f"one scenario per batch, got {sorted(names)}")
    scenario = get_scenario(names.pop())
    seeds = {c.seed for c in cases}
    if scenario.controller != "supervisor" and len(seeds) > 1:
        raise ValueError(
            f"{scenario.name} is an open-loop programme drawn from its seed, and a batch runs "
            f"one: give its cases one seed, not {sorted(seeds)}"
        )
    return scenario


def _rigs(params: Params, scenario, every: Sequence[Case], nthread: int) -> SimBatch:
    """A SimBatch of a rig a case of ``every``, each on the model of its own parameters (one
    model for each distinct friction and changes)."""
    keys = {(c.friction, c.changes): c for c in every}
    models = {key: build_model(c.params(params)) for key, c in keys.items()}
    return SimBatch(
        params,
        [initial_state(scenario, c.seed) for c in every],
        [c.seed for c in every],
        [models[(c.friction, c.changes)] for c in every],
        nthread,
    )


def run_batch(
    params: Params,
    amplitude: Sequence[float],
    width: Sequence[float],
    cases: Sequence[Case],
    duration: float | None = None,
    nthread: int = 2,
    progress: Callable[[int], None] | None = None,
    log: RunLog | None = None,
) -> dict[str, np.ndarray]:
    """Run every (amplitude, width) candidate in every case (all of one scenario).

    Args:
        params: shared parameters (noise, latency, the controller's other settings); the
            scenario's own settings (its fallback) are applied on top.
        amplitude: the candidates' compensation amplitude (V).
        width: the candidates' compensation width (s^2/m^2).
        cases: the conditions; all must be of one scenario.
        duration: s (the scenario's default if None).
        nthread: threads for mujoco.rollout.
        progress: called with the number of control periods just done.
        log: receives the rows (arrays of shape (candidates * cases,), candidate-major); by
            default only the columns the metrics read are kept.
    Returns:
        compute_metrics' metrics, each an array of shape (candidates, cases).
    """
    scenario = _scenario_of(cases)
    params = scenario.base_params(params)  # the scenario's own fallback
    duration = scenario.duration if duration is None else duration
    shape = (len(amplitude), len(cases))
    rig = _rigs(params, scenario, [c for _ in amplitude for c in cases], nthread)
    controller = twin_controller(
        scenario,
        params,
        seed=cases[0].seed,
        duration=duration,
        amplitude=np.repeat(np.asarray(amplitude, float), len(cases)),
        width=np.repeat(np.asarray(width, float), len(cases)),
    )
    observers = disturbance_observer(scenario, rig)
    if progress is not None:
        observers.append(lambda row, log: progress(1))
    log = log if log is not None else RunLog(keep=METRIC_COLUMNS)
    with rig:
        try:
            run(rig, controller, duration, params, log, observers=observers)
        except RunAborted as exc:
            if exc.interrupted:  # Ctrl-C: a study's, not a rig's (no motor to stop)
                raise KeyboardInterrupt from None
            raise
    metrics = compute_metrics(log.arrays(), params)
    return {
        name: np.asarray(v).reshape(shape) for name, v in metrics.items() if name != "lqr_gains"
    }
