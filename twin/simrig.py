"""SimRig: the MuJoCo twin behind the :class:`~controller.rig.Rig` interface; SimBatch: many
twins at once, stepped by ``mujoco.rollout`` on several threads.

Each written voltage is held for one control period (zero-order hold over whole physics steps)
and takes effect ``latency`` after the sample it was computed from; until then the previous
voltage acts (:func:`period_steps`). Reads return quantised encoder counts
(controller.encoder) with optional seeded noise (:class:`SensorNoise`), exactly what the
microcontroller would report, plus the true state for the log. The two classes share each of
these steps (the hold is :func:`hold_steps`, which every replay of a log uses too:
twin.replay); SimRig holds floats and steps one MjData with ``mj_step``, SimBatch holds
arrays, one element a rig, and gives the same bits rig for rig (tests/test_batch.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout

from controller import encoder
from controller.arrays import all_finite, rint, sign, where
from controller.params import Params
from controller.rig import Reading, Rig, check_state, quantise_volts
from twin.model import CART, ROD, build_model

#: The rod hanging at rest with the cart mid-rack: (x m, x_dot m/s, theta rad, theta_dot rad/s).
HANGING_AT_REST = (0.0, 0.0, math.pi, 0.0)
#: Layout of mjSTATE_FULLPHYSICS for the rig: time, qpos (x, theta), qvel (x_dot, theta_dot).
STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
S_TIME, S_X, S_TH, S_XD, S_THD = 0, 1, 2, 3, 4


class SensorNoise:
    """Seeded sensor noise (m, rad) for one rig, drawn in blocks (the same numbers as one draw
    a period: numpy's Generator gives one sequence whatever the block size)."""

    BLOCK = 512

    def __init__(self, params: Params, seed: int) -> None:
        self.scale = np.array([params.x_noise, params.theta_noise])
        self.on = bool(self.scale.any())
        self._rng = np.random.default_rng(seed)
        self._block = np.zeros((0, 2))
        self._k = 0

    def next(self) -> tuple[float, float]:
        """The noise of the next read: (x m, theta rad); (0, 0) if the noise is off."""
        if not self.on:
            return 0.0, 0.0
        if self._k == len(self._block):
            self._block = self.block()
            self._k = 0
        nx, nt = self._block[self._k]
        self._k += 1
        return float(nx), float(nt)

    def block(self, reads: int = BLOCK) -> np.ndarray:
        """The noise of the next ``reads`` reads, (reads, 2): m, rad."""
        return self._rng.normal(size=(reads, 2)) * self.scale


def sense(x: Any, theta: Any, t: Any, noise: tuple[Any, Any], params: Params) -> tuple:
    """(x_counts, theta_counts, t_us) the MCU reads at true ``x`` (m), ``theta`` (rad) and time
    ``t`` (s), with ``noise`` (m, rad) added before quantisation."""
    x_counts, theta_counts = encoder.to_counts(x + noise[0], theta + noise[1], params)
    return x_counts, theta_counts, rint(t * 1e6)


def motor_volts(volts: Any, params: Params) -> Any:
    """The voltage the motor acts on for a driver output of ``volts`` (V): 0 inside the drive's
    deadband, else ``volts`` moved toward 0 by it (``drive_deadband``); toward -X scaled by
    ``reverse_gain_ratio`` (the model's gear is the +X gain, motor_gain)."""
    band, ratio = params.drive_deadband, params.reverse_gain_ratio
    if band != 0.0:
        volts = where(abs(volts) <= band, 0.0, volts - sign(volts) * band)
    if ratio != 1.0:
        volts = where(volts < 0.0, volts * ratio, volts)
    return volts


#: How far short of a physics step's end (in steps) a time may fall and still count that
#: step: a log's times are microseconds, and the grid is counted from its first sample.
STEP_SLACK = 1e-6


def steps_until(t: float, clock: float, dt: float) -> int:
    """Whole physics steps of ``dt`` s from ``clock`` to time ``t`` (s); 0 if ``t`` is past."""
    return max(0, int((t - clock) / dt + STEP_SLACK))


def hold_steps(
    times: Sequence[float], latency: float, dt: float
) -> tuple[list[int], list[int], list[int]]:
    """The twin's zero-order hold with latency, on the physics-step grid: the one law of
    SimRig's and SimBatch's control period and of every replay of a log (twin.replay).

    Command k, computed from the sample at ``times[k]`` (s), acts from ``times[k] + latency``
    until command k+1 does; before command 0 acts, the command already in force does.
    ``times`` holds one time more than there are commands: where the last one ends. A time
    falls on the grid of whole steps of ``dt`` counted from ``times[0]`` (not on MuJoCo's
    running clock, whose rounding would put a long run's period a step short).

    Returns (source, steps, at_sample): segment i holds command ``source[i]`` (-1 for the one
    in force before) for ``steps[i]`` physics steps; ``at_sample[k]`` is how many steps are
    done at ``times[k]``."""
    times = [float(t) for t in times]
    at_sample = [steps_until(t, times[0], dt) for t in times]
    end = max(at_sample)
    source: list[int] = []
    steps: list[int] = []
    done, acting = 0, -1
    for k, t in enumerate(times[:-1]):
        edge = min(steps_until(t + latency, times[0], dt), end)  # where command k acts
        if edge > done:
            _extend(source, steps, acting, edge - done)
            done = edge
        acting = k
    if end > done:
        _extend(source, steps, acting, end - done)
    return source, steps, at_sample


def _extend(source: list[int], steps: list[int], k: int, n: int) -> None:
    """Hold command ``k`` ``n`` steps more (one segment with the one before if it is k's)."""
    if source and source[-1] == k:
        steps[-1] += n
    else:
        source.append(k)
        steps.append(n)


def period_steps(params: Params) -> tuple[list[int], list[int]]:
    """One control period of the hold (:func:`hold_steps` over 0 .. control_period, the same
    whenever it starts): (source, steps), source -1 for the command in force, 0 for the new
    one."""
    source, steps, _ = hold_steps(
        (0.0, params.control_period), params.latency, params.physics_timestep
    )
    return source, steps


def on_rail(state: Sequence[float], params: Params) -> tuple[float, float, float, float]:
    """A measured state (x m, x_dot m/s, theta rad, theta_dot rad/s) as a start of the twin:
    an x a count beyond the end stop (the encoder's quantisation) is placed on it."""
    x, x_dot, theta, theta_dot = (float(v) for v in state)
    return (max(-params.x_limit, min(params.x_limit, x)), x_dot, theta, theta_dot)


def check_finite(t: Any, x: Any, theta: Any) -> None:
    """Raise FloatingPointError if the physics diverged."""
    if not (all_finite(x) and all_finite(theta)):
        raise FloatingPointError(
            f"the simulation diverged at t = {float(np.max(t)):.3f} s; "
            "check physics_timestep and the parameters"
        )


class SimRig(Rig):
    """The twin. ``init`` is the true initial state (x, x_dot, theta, theta_dot) in SI units;
    ``seed`` seeds the sensor noise, so the same seed gives the same run bit for bit."""

    def __init__(
        self,
        params: Params,
        init: Sequence[float] = HANGING_AT_REST,
        seed: int = 0,
        model: mujoco.MjModel | None = None,
        data: mujoco.MjData | None = None,
    ) -> None:
        self.params = params
        self.init = check_state(init, params)
        self.seed = seed
        self.model = model if model is not None else build_model(params)
        # ``data``: step an MjData that another owner holds (a dm_control Physics, twin/envs/env.py)
        self.data = data if data is not None else mujoco.MjData(self.model)
        self._steps = period_steps(params)
        self._pending = self._acting = 0.0

    # --- Rig interface ----------------------------------------------------------------------
    def connect(self) -> None:
        """Reset the physics to the initial state with the motor at 0 V."""
        mujoco.mj_resetData(self.model, self.data)
        self.set_state(self.init)
        self._noise = SensorNoise(self.params, self.seed)
        self._pending = self._acting = 0.0

    def read(self) -> Reading:
        """Quantised encoder counts of the current state, the time in us, and the truth."""
        d = self.data
        x, theta = d.qpos.tolist()  # (CART, ROD) order, checked by build_model
        x_dot, theta_dot = d.qvel.tolist()
        truth = (x, x_dot, theta, theta_dot)
        x_counts, theta_counts, t_us = sense(
            truth[0], truth[2], d.time, self._noise.next(), self.params
        )
        return Reading(x_counts, theta_counts, t_us, truth=truth)

    def write(self, volts: float) -> float:
        """Clip and quantise ``volts`` (V) like the PWM driver; it acts from the next advance."""
        self._pending, _ = quantise_volts(volts, self.params.voltage_limit, self.params.pwm_levels)
        return self._pending

    def advance(self) -> None:
        """Step one control period: the old voltage for ``latency``, then the new one."""
        volts = (self._acting, self._pending)
        for source, steps in zip(*self._steps):
            self.set_volts(volts[source + 1])
            self.step(steps)
        self._acting = self._pending
        d = self.data
        check_finite(d.time, float(d.qpos[CART]), float(d.qpos[ROD]))

    def close(self) -> None:
        """Command 0 V (the twin stays inspectable)."""
        self._pending = 0.0
        self.set_volts(0.0)

    # --- twin-only access (scenarios, viewers, the emulator, tests) ----------------------------
    @property
    def time(self) -> float:
        """The twin's time, s."""
        return float(self.data.time)

    def set_volts(self, volts: float) -> None:
        """Apply ``volts`` (V) to the motor now, as a PWM stage does (no latency, no
        quantisation: the emulator's firmware has quantised it). A drive deadband acts here."""
        self.data.ctrl[0] = motor_volts(volts, self.params)

    def step(self, steps: int) -> None:
        """Run the physics ``steps`` steps of physics_timestep (Stribeck friction and a
        friction map act inside each step: the native plugin of twin/model.py)."""
        mujoco.mj_step(self.model, self.data, steps)

    def step_to(self, t: float) -> None:
        """Run the physics in whole steps up to time ``t`` (s)."""
        behind = steps_until(t, self.data.time, self.model.opt.timestep)
        if behind:
            self.step(behind)

    def hold_still(self, t: float) -> None:
        """Let the clock run to ``t`` (s) with the twin held where it is (a hand holding the
        rod before a run)."""
        self.data.time = t

    def state(self) -> tuple[float, float, float, float]:
        """The true state (x m, x_dot m/s, theta rad unwrapped, theta_dot rad/s)."""
        d = self.data
        return (float(d.qpos[CART]), float(d.qvel[CART]), float(d.qpos[ROD]), float(d.qvel[ROD]))

    def set_state(self, state: Sequence[float]) -> None:
        """Place the twin in the state (x, x_dot, theta, theta_dot), SI units."""
        d = self.data
        d.qpos[CART], d.qvel[CART], d.qpos[ROD], d.qvel[ROD] = state
        mujoco.mj_forward(self.model, d)

    def kick(self, theta_dot: float) -> None:
        """Set the rod's angular velocity (rad/s), as a tap on the rod would."""
        self.data.qvel[ROD] = theta_dot

    def reanchor(self, state: Sequence[float], acting: float) -> None:
        """Place the twin in ``state`` (x, x_dot, theta, theta_dot; SI) with ``acting`` V the
        command in force (it acts until the next write's latency has passed): a prediction
        from a measured state (twin.fitting.compare, the shadow twin). A measured x a count beyond
        the end stop is placed on it."""
        self.set_state(on_rail(state, self.params))
        self._pending = self._acting = acting


class SimBatch(Rig):
    """Many twins as one Rig of arrays: element ``i`` is ``SimRig(params_i, inits[i],
    seeds[i])``, where ``models[i]`` may carry its own parameters (a friction level).

    Reads, writes and observations hold one element a rig; ``advance`` steps every rig one
    control period with one ``mujoco.rollout`` call on ``nthread`` threads.
    """

    def __init__(
        self,
        params: Params,
        inits: Sequence[Sequence[float]],
        seeds: Sequence[int],
        models: Sequence[mujoco.MjModel],
        nthread: int = 2,
    ) -> None:
        if not len(inits) == len(seeds) == len(models):
            raise ValueError(
                f"{len(inits)} initial states, {len(seeds)} seeds and "
                f"{len(models)} models: give one of each per rig"
            )
        self.params = params
        self.inits = [check_state(s, params) for s in inits]
        self.seeds, self.models, self.nthread = list(seeds), list(models), nthread
        self.size = len(self.inits)
        n = params.steps_per_period
        self._steps = period_steps(params)
        self._datas = {}  # scratch MjData for the rollout threads, per kind of model
        self._control = np.zeros((self.size, n, 1))
        self._out = np.zeros((self.size, n, mujoco.mj_stateSize(self.models[0], STATE_SPEC)))
        self._pool: rollout.Rollout | None = None

    def connect(self) -> None:
        """Every rig at its initial state with the motor at 0 V."""
        self.close()
        datas = {id(m): mujoco.MjData(m) for m in self.models}
        self.state = np.stack(
            [_full_state(m, datas[id(m)], s) for m, s in zip(self.models, self.inits)]
        )
        self._noise = [SensorNoise(self.params, s) for s in self.seeds]
        self._blocks = np.zeros((self.size, 0, 2))  # every rig's noise, drawn a block at once
        self._k = 0
        self._pending = self._acting = np.zeros(self.size)
        self._pool = rollout.Rollout(nthread=self.nthread)

    def read(self) -> Reading:
        """Arrays of counts, times and true states, one element a rig."""
        s = self.state
        noise = self._next_noise()
        x_counts, theta_counts, t_us = sense(
            s[:, S_X], s[:, S_TH], s[:, S_TIME], noise, self.params
        )
        truth = (s[:, S_X].copy(), s[:, S_XD].copy(), s[:, S_TH].copy(), s[:, S_THD].copy())
        return Reading(x_counts, theta_counts, t_us, truth=truth)

    def _next_noise(self) -> tuple:
        if not self._noise[0].on:
            return 0.0, 0.0
        if self._k == self._blocks.shape[1]:
            self._blocks = np.stack([n.block() for n in self._noise])
            self._k = 0
        noise = self._blocks[:, self._k, :]
        self._k += 1
        return noise[:, 0], noise[:, 1]

    def write(self, volts: np.ndarray) -> np.ndarray:
        """Clip and quantise each rig's ``volts`` (V); they act from the next advance."""
        self._pending, _ = quantise_volts(
            np.asarray(volts, float), self.params.voltage_limit, self.params.pwm_levels
        )
        return self._pending

    def stop(self) -> None:
        """The end of a run: 0 V on every rig (from the next advance)."""
        self.write(np.zeros(self.size))

    def advance(self) -> None:
        """Step every rig one control period on the rollout threads (one rollout call)."""
        start, volts = 0, (self._acting, self._pending)
        for source, steps in zip(*self._steps):
            self._control[:, start : start + steps, 0] = motor_volts(
                volts[source + 1], self.params
            )[:, None]
            start += steps
        self._rollout(self._control, self._out)
        self._acting = self._pending
        check_finite(self.state[:, S_TIME], self.state[:, S_X], self.state[:, S_TH])

    def _rollout(self, control: np.ndarray, out: np.ndarray) -> None:
        """Step every rig len(control[0]) steps from ``self.state``; the last is the new state."""
        rollout_models(self._pool, self.models, self._datas, self.nthread, self.state, control, out)
        self.state = out[:, -1, :].copy()

    def close(self) -> None:
        """Motor at 0 V everywhere; the rollout threads end."""
        self._pending = np.zeros(self.size)
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def kick(self, theta_dot: float, mask: np.ndarray | None = None) -> None:
        """Set every rod's angular velocity (rad/s), or those where ``mask`` is True."""
        self.state[slice(None) if mask is None else mask, S_THD] = theta_dot

    def restart(
        self,
        mask: np.ndarray,
        inits: Sequence[Sequence[float]],
        seeds: Sequence[int],
        models: Sequence[mujoco.MjModel],
    ) -> None:
        """Start the rigs where ``mask`` is True anew, as ``connect`` would start
        ``SimRig(params, inits[j], seeds[j], models[j])`` for the j-th of them: at time 0, at
        rest on 0 V, with a fresh noise stream. The others are left as they are."""
        scratch = {}
        k = self._k if 0 < self._k < self._blocks.shape[1] else None
        for i, init, seed, model in zip(np.flatnonzero(mask), inits, seeds, models):
            data = scratch.setdefault(id(model), mujoco.MjData(model))
            self.models[i], self.inits[i], self.seeds[i] = (
                model,
                check_state(init, self.params),
                seed,
            )
            self.state[i] = _full_state(model, data, self.inits[i])
            self._noise[i] = SensorNoise(self.params, seed)
            if k is not None and self._noise[i].on:  # the drawn block's rest: its first reads
                self._blocks[i, k:] = self._noise[i].block(self._blocks.shape[1] - k)
        self._pending = np.where(mask, 0.0, self._pending)
        self._acting = np.where(mask, 0.0, self._acting)


def rollout_models(
    pool: rollout.Rollout,
    models: Sequence[mujoco.MjModel],
    datas: dict,
    nthread: int,
    initial: np.ndarray,
    control: np.ndarray,
    out: np.ndarray,
) -> None:
    """``pool.rollout`` of each model from its row of ``initial`` under its row of
    ``control``, into ``out``. A rollout thread's MjData must fit every model it steps: models
    with the friction plugin and models without are stepped in one call each, with scratch
    MjData kept in ``datas`` by kind."""
    kinds: dict = {}
    for i, model in enumerate(models):
        kinds.setdefault((model.nplugin, model.nnumericdata), []).append(i)
    for kind, rows in kinds.items():
        if kind not in datas:
            datas[kind] = [mujoco.MjData(models[rows[0]]) for _ in range(max(1, nthread))]
        whole = len(rows) == len(models)
        part = out if whole else np.zeros((len(rows), *out.shape[1:]))
        pool.rollout(
            list(models) if whole else [models[i] for i in rows],
            datas[kind],
            initial if whole else initial[rows],
            control if whole else np.ascontiguousarray(control[rows]),
            nstep=control.shape[1],
            state=part,
            skip_checks=True,
        )
        if not whole:
            out[rows] = part


def _full_state(model: mujoco.MjModel, data: mujoco.MjData, init: Sequence[float]) -> np.ndarray:
    """mjSTATE_FULLPHYSICS of ``model`` at ``init`` (``data`` is scratch, reset here)."""
    mujoco.mj_resetData(model, data)
    data.qpos[CART], data.qvel[CART], data.qpos[ROD], data.qvel[ROD] = init
    out = np.zeros(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, out, STATE_SPEC)
    return out
