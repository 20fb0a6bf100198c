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

from controller.loop import run
from controller.metrics import compute_metrics
from controller.params import Params
from controller.runlog import RunLog
from twin.model import build_model
from twin.scenarios import disturbance_observer, get_scenario, initial_state, twin_controller
from twin.simrig import SimBatch

#: The log columns the metrics read (a long batch keeps only these in memory).
METRIC_COLUMNS = ("t", "x_meas", "theta_meas", "u", "mode")


@dataclass(frozen=True)
class Case:
    """One uncertain condition: a scenario, the friction level (N), the seed."""

    scenario: str
    friction: float
    seed: int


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
        amplitude, width: the candidates' compensation amplitude (V) and width (s^2/m^2).
        cases: the conditions; all must be of one scenario.
        duration: s (the scenario's default if None).
        nthread: threads for mujoco.rollout.
        progress: called with the number of control periods just done.
        log: receives the rows (arrays of shape (candidates * cases,), candidate-major); by
            default only the columns the metrics read are kept.
    Returns:
        compute_metrics' metrics, each an array of shape (candidates, cases).
    """
    names = {c.scenario for c in cases}
    if len(names) != 1:
        raise ValueError(f"one scenario per batch, got {sorted(names)}")
    scenario = get_scenario(names.pop())
    params = scenario.base_params(params)  # the scenario's own fallback
    duration = scenario.duration if duration is None else duration
    shape = (len(amplitude), len(cases))
    models = {f: build_model(params.replace(cart_friction=f)) for f in {c.friction for c in cases}}
    every = [c for _ in amplitude for c in cases]
    rig = SimBatch(
        params,
        [initial_state(scenario, c.seed) for c in every],
        [c.seed for c in every],
        [models[c.friction] for c in every],
        nthread,
    )
    controller = twin_controller(
        scenario,
        params,
        duration=duration,
        amplitude=np.repeat(np.asarray(amplitude, float), len(cases)),
        width=np.repeat(np.asarray(width, float), len(cases)),
    )
    observers = disturbance_observer(scenario, rig)
    if progress is not None:
        observers.append(lambda row, log: progress(1))
    log = log if log is not None else RunLog(keep=METRIC_COLUMNS)
    with rig:
        run(rig, controller, duration, params, log, observers=observers)
    metrics = compute_metrics(log.arrays(), params)
    return {
        name: np.asarray(v).reshape(shape) for name, v in metrics.items() if name != "lqr_gains"
    }
