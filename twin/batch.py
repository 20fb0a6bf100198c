"""Batched closed-loop runs of the twin: many candidates x many cases at once.

One mujoco.rollout call per control period steps every rig of the batch (on ``nthread``
threads, one MjData each); between calls the PC side (quantised counts with noise, the
finite-difference estimator, the supervisor, PWM quantisation, latency) runs vectorised in
numpy (controller.batch). Each case has its own model (its friction level).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from controller.batch import BatchEstimator, BatchSupervisor
from controller.metrics import ENDSTOP_MARGIN, FALLEN_ANGLE
from controller.params import Params
from twin.model import build_model
from twin.scenarios import get_scenario, initial_state

# Layout of mjSTATE_FULLPHYSICS for this model: time, qpos (x, theta), qvel (x_dot, theta_dot).
S_X, S_TH, S_XD, S_THD = 1, 2, 3, 4


@dataclass(frozen=True)
class Case:
    """One uncertain condition: a scenario, the friction level (N), the seed."""

    scenario: str
    friction: float
    seed: int


@dataclass
class BatchResult:
    """Metrics of every candidate x case, arrays of shape (ncandidates, ncases)."""

    hunting_amplitude: np.ndarray
    theta_pp: np.ndarray
    u_rms: np.ndarray
    fell: np.ndarray
    endstop_hits: np.ndarray
    max_abs_x: np.ndarray


def run_batch(params: Params, amplitude: Sequence[float], width: Sequence[float],
              cases: Sequence[Case], duration: float | None = None, nthread: int = 2,
              progress: Callable[[int], None] | None = None) -> BatchResult:
    """Run every (amplitude, width) candidate in every case (all with one scenario).

    Args:
        params: shared parameters (noise, latency, the controller's other settings).
        amplitude, width: the candidates' compensation amplitude (V) and width (s^2/m^2).
        cases: the conditions; all must be of one scenario.
        duration: s (the scenario's default if None).
        nthread: threads for mujoco.rollout.
        progress: called with the number of control periods just done.
    """
    names = {c.scenario for c in cases}
    if len(names) != 1:
        raise ValueError(f"one scenario per batch, got {sorted(names)}")
    scenario = get_scenario(names.pop())
    duration = scenario.duration if duration is None else duration
    ncand, ncase = len(amplitude), len(cases)
    size = ncand * ncase
    amp = np.repeat(np.asarray(amplitude, float), ncase)
    wid = np.repeat(np.asarray(width, float), ncase)

    models_by_friction = {f: build_model(params.replace(cart_friction=f))
                          for f in sorted({c.friction for c in cases})}
    models = [models_by_friction[cases[j].friction] for _ in range(ncand) for j in range(ncase)]
    datas = [mujoco.MjData(models[0]) for _ in range(nthread)]
    state = np.tile(np.stack([_initial(models[0], scenario, c.seed) for c in cases]),
                    (ncand, 1))

    n, n_late = params.steps_per_period, params.latency_steps
    periods = round(duration * params.control_rate)
    noise = _noise(params, cases, periods)                       # (ncase, periods, 2)
    estimator = BatchEstimator(params, size)
    controller = BatchSupervisor(params, amp, wid)
    kicks = [(round(d.t * params.control_rate), d.theta_dot) for d in scenario.disturbances]

    control = np.zeros((size, n, 1))
    out = np.zeros((size, n, state.shape[1]))
    xs = np.zeros((periods, size))
    ths = np.zeros((periods, size))
    us = np.zeros((periods, size))
    touching = np.zeros(size, bool)
    hits = np.zeros(size, int)
    limit = params.x_limit - ENDSTOP_MARGIN
    u_prev = np.zeros(size)
    with rollout.Rollout(nthread=nthread) as pool:
        for k in range(periods):
            xs[k], ths[k] = state[:, S_X], state[:, S_TH]
            nx = np.tile(noise[:, k, 0], ncand)
            nt = np.tile(noise[:, k, 1], ncand)
            x_counts = np.round((state[:, S_X] + nx) / params.x_resolution)
            th_counts = np.round((state[:, S_TH] + nt - math.pi) / params.theta_resolution)
            u, _ = controller(*estimator.update(x_counts, th_counts))
            u = np.round(u / params.voltage_limit * params.pwm_levels) * (
                params.voltage_limit / params.pwm_levels)
            us[k] = u
            for when, theta_dot in kicks:    # after the sample at t, as the scalar run does
                if k == when:
                    state[:, S_THD] = theta_dot
            control[:, :n_late, 0] = u_prev[:, None]
            control[:, n_late:, 0] = u[:, None]
            pool.rollout(models, datas, state, control, nstep=n, state=out, skip_checks=True)
            step_touch = np.abs(out[:, :, S_X]) >= limit
            rising = step_touch & ~np.concatenate([touching[:, None], step_touch[:, :-1]], 1)
            hits += rising.sum(axis=1)
            touching = step_touch[:, -1]
            state = out[:, -1, :].copy()
            u_prev = u
            if progress is not None:
                progress(1)
    return _metrics(xs, ths, us, hits, params, ncand, ncase)


def _initial(model: mujoco.MjModel, scenario, seed: int) -> np.ndarray:
    data = mujoco.MjData(model)
    x, xd, th, thd = initial_state(scenario, seed)
    data.qpos[:] = [x, th]
    data.qvel[:] = [xd, thd]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    s = np.zeros(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, s, spec)
    return s


def _noise(params: Params, cases: Sequence[Case], periods: int) -> np.ndarray:
    """Sensor noise (m, rad) per case and period; the same for every candidate."""
    out = np.zeros((len(cases), periods, 2))
    for j, case in enumerate(cases):
        rng = np.random.default_rng([case.seed, 2])
        out[j] = rng.normal(size=(periods, 2)) * [params.x_noise, params.theta_noise]
    return out


def _metrics(xs, ths, us, hits, params: Params, ncand: int, ncase: int) -> BatchResult:
    periods = xs.shape[0]
    half = xs[periods // 2:]
    theta = np.arctan2(np.sin(ths), np.cos(ths))
    late = theta[max(0, periods - round(2.0 * params.control_rate)):]
    shape = (ncand, ncase)
    return BatchResult(
        hunting_amplitude=((half.max(0) - half.min(0)) / 2).reshape(shape),
        theta_pp=(theta[periods // 2:].max(0) - theta[periods // 2:].min(0)).reshape(shape),
        u_rms=np.sqrt(np.mean(us * us, axis=0)).reshape(shape),
        fell=(np.abs(late).max(0) >= FALLEN_ANGLE).reshape(shape),
        endstop_hits=hits.reshape(shape),
        max_abs_x=np.abs(xs).max(0).reshape(shape),
    )
