"""One replay of a log through the twin: the twin from a given state, fed logged volts on the
log's own time base, with the twin's hold and latency (twin.simrig.hold_steps).

Identification (twin.fitting.identify: every residual), comparison (twin.fitting.compare: the free
replay and the k-step predictions) and the tests replay a log this way, and only this way. Many
replays are stepped by one ``mujoco.rollout`` call on several threads (twin.simrig.rollout_models),
the stepping SimBatch uses; SimRig's and SimBatch's control periods are the same hold on a regular
time base. So the replay of a twin run's own log, from the run's true start and with its
disturbances, gives that run's true states bit for bit (tests/test_replay.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import mujoco
import numpy as np
from mujoco import rollout

from controller.estimator import clock_step
from controller.params import Params
from twin.model import build_model
from twin.simrig import (
    S_TH,
    S_THD,
    S_X,
    S_XD,
    _full_state,
    hold_steps,
    motor_volts,
    rollout_models,
)


@dataclass(frozen=True)
class Replay:
    """One replay: the twin with ``params`` (its noise is not used), at ``init`` (x m, x_dot
    m/s, theta rad, theta_dot rad/s) at the first sample, fed ``volts``.

    ``times`` (s) are the samples' times, the first being the start; command k (V, what the
    driver applied, ``volts[k]``) is computed from sample k, and acts from ``times[k]`` plus
    the latency until command k+1 does; before command 0 acts, ``acting`` V does (the command
    in force at the start). ``volts`` has one entry a sample; the last sample's command acts
    on no sample, so it is not stepped. ``kicks``: (sample, theta_dot rad/s) pairs: the rod's
    rate is set so right after that sample, as a scenario's disturbance is
    (twin.scenarios.Disturbances)."""

    params: Params
    times: np.ndarray
    volts: np.ndarray
    init: Sequence[float]
    acting: float = 0.0
    kicks: tuple[tuple[int, float], ...] = ()


def sample_times(log: dict[str, np.ndarray]) -> np.ndarray:
    """A run log's sample times (s, from its first sample) on the MCU's clock: ``mcu_time_us``
    unwrapped (a rig's periods are not all 20 ms); the PC's ``t`` in a log without it."""
    if "mcu_time_us" not in log:
        return np.asarray(log["t"], float) - float(log["t"][0])
    stamps = np.asarray(log["mcu_time_us"]).astype(np.int64)
    steps, forward = clock_step(stamps[1:], stamps[:-1])
    if not np.all(forward):
        k = int(np.argmin(forward)) + 1
        raise ValueError(
            f"the MCU clock does not go forward at sample {k} (mcu_time_us {stamps[k - 1]} "
            f"then {stamps[k]}): the MCU reset or the log was edited; replay the samples "
            "before or after it as logs of their own"
        )
    return np.concatenate([[0.0], np.cumsum(steps) * 1e-6])


def replay_many(jobs: Sequence[Replay], nthread: int = 2, travel: bool = False):
    """Every replay's true state at each of its samples, an array (samples, 4) of x m, x_dot
    m/s, theta rad (continuous), theta_dot rad/s, from one ``mujoco.rollout`` call for all
    of them (one more a kick), each on the model of its own parameters (built once for each
    distinct set, the latency aside). With ``travel``, (states, travels): each replay's
    least and most cart position (m) over every physics step, its start included: where on
    the rack its physics read the friction."""
    models: dict = {}
    datas: dict = {}  # scratch for the start states, one a model
    starts = []
    for job in jobs:
        if len(job.volts) != len(job.times) or len(job.times) < 1:
            raise ValueError(
                f"a replay needs one command a sample, at least one: got {len(job.volts)} "
                f"commands for {len(job.times)} samples"
            )
        if not np.isfinite(np.asarray(job.volts, float)).all():
            raise ValueError(
                "a replay's volts must be finite numbers: a NaN is a command that was never "
                "applied (a run's failed write); say what acted instead (0 V after a safe stop)"
            )
        key = _model_key(job.params)
        if key not in models:
            models[key] = _model(key)
            datas[key] = mujoco.MjData(models[key])
        init = tuple(float(v) for v in job.init)
        starts.append(_full_state(models[key], datas[key], init))
    states, travels = _replay_full(list(jobs), starts, models, nthread)
    rows = [_rows(s) for s in states]
    return (rows, travels) if travel else rows


@lru_cache(maxsize=256)
def _model_key(params: Params) -> Params:
    """The parameters a replay's model is built from: the latency is in the hold, not in the
    model, and the noise in no replay. (Kept for the parameters seen last: a fit replays
    the same ones many times, and a copy of Params is validated anew.)"""
    return params.replace(latency=0.0, x_noise=0.0, theta_noise=0.0)


@lru_cache(maxsize=64)
def _model(key: Params) -> mujoco.MjModel:
    """The physics model of ``key`` (a :func:`_model_key`), compiled once for the last
    parameters seen: a fit's replays at many latencies and start offsets share one. A replay
    only reads it (rollout steps its own MjData)."""
    return build_model(key)


@lru_cache(maxsize=64)
def _hold(times: bytes, latency: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """twin.simrig.hold_steps of the sample ``times`` (their float64 bytes), as arrays
    (source, steps, at_sample), kept for the last time bases: every replay of a log at one
    latency holds its commands alike."""
    plan = tuple(np.array(a, int) for a in hold_steps(np.frombuffer(times), latency, dt))
    for a in plan:  # shared by every caller: read-only
        a.flags.writeable = False
    return plan


def _rows(full: np.ndarray) -> np.ndarray:
    return full[:, [S_X, S_XD, S_TH, S_THD]]


def _replay_full(jobs: list[Replay], starts: list[np.ndarray], models: dict, nthread: int):
    """The full physics state at each sample of each job from its full start state; a job
    with kicks is split at its first, and its tail replayed from the kicked state."""
    heads, tails = [], {}
    for i, job in enumerate(jobs):
        if job.kicks:
            # in sample order; two at one sample in their given order, the last one's rate stays
            (at, theta_dot), *rest = sorted(job.kicks, key=lambda kick: kick[0])
            if not 0 <= at < len(job.times):
                raise ValueError(f"a kick at sample {at} of a {len(job.times)}-sample replay")
            tails[i] = (at, theta_dot, tuple(rest))
            heads.append(replace(job, times=job.times[: at + 1], volts=job.volts[: at + 1]))
        else:
            heads.append(job)
    out, travels = _rollout_all(heads, starts, models, nthread)
    if not tails:
        return out, travels
    order = sorted(tails)
    tail_jobs, tail_starts = [], []
    for i in order:
        at, theta_dot, rest = tails[i]
        job, state = jobs[i], out[i][at].copy()
        state[S_THD] = theta_dot
        tail_starts.append(state)
        tail_jobs.append(
            replace(
                job,
                times=job.times[at:],
                volts=job.volts[at:],
                acting=float(job.volts[at - 1]) if at > 0 else job.acting,
                kicks=tuple((k - at, w) for k, w in rest),
            )
        )
    rests, rest_travels = _replay_full(tail_jobs, tail_starts, models, nthread)
    for i, rest, (lo, hi) in zip(order, rests, rest_travels):
        at = tails[i][0]  # the sample itself is read before the kick, as a run reads it
        out[i] = np.concatenate([out[i][: at + 1], rest[1:]])
        travels[i] = (min(travels[i][0], lo), max(travels[i][1], hi))  # the head's: past at
    return out, travels


def _rollout_all(jobs: list[Replay], starts: list[np.ndarray], models: dict, nthread: int):
    """One rollout call: each job's hold (twin.simrig.hold_steps, up to its last sample) as a
    control array; the full state at each of its samples, and its travel (replay_many)."""
    plans = []
    for job, start in zip(jobs, starts):
        p = job.params
        times = np.ascontiguousarray(job.times, float).tobytes()
        source, steps, at_sample = _hold(times, p.latency, p.physics_timestep)
        volts = motor_volts(np.concatenate([[job.acting], np.asarray(job.volts[:-1], float)]), p)
        plans.append((np.repeat(volts[source + 1], steps), at_sample))
    nstep = max(1, max(len(control) for control, _ in plans))
    control = np.zeros((len(jobs), nstep, 1))
    for i, (c, _) in enumerate(plans):
        control[i, : len(c), 0] = c
    initial = np.stack(starts)
    result = np.zeros((len(jobs), nstep, initial.shape[1]))
    chosen = [models[_model_key(job.params)] for job in jobs]
    with rollout.Rollout(nthread=nthread) as pool:
        rollout_models(pool, chosen, {}, nthread, initial, control, result)
    out, travels = [], []
    for i, (c, at_sample) in enumerate(plans):
        # the state after n steps: the start for n = 0, else the rollout's row n - 1
        rows = result[i, np.maximum(at_sample - 1, 0)]
        rows[at_sample == 0] = initial[i]
        out.append(rows)
        xs = np.append(result[i, : len(c), S_X], initial[i][S_X])  # only this job's steps
        travels.append((float(xs.min()), float(xs.max())))
    return out, travels
