"""The twin with the MCU closing the loop: the integer balance law of controller/mcu_law.py at
every safety tick (625 us), the PC's supervisor at 50 Hz beside it.

The physics steps once a tick (``physics_timestep`` = TICK_S). Each tick the MCU reads the
encoders (the twin's counts, with its sensor noise) and runs its law. Where its law is off (the
rod outside the switch angle), it applies the PC's last MOTOR_COMMAND, which acts ``latency``
after the PC's sample, as on the serial line: so the PC swings up, and the MCU catches and
balances. With ``loop = "pc"`` the MCU only applies the PC's commands: the paper's loop, on the
same physics, for a side-by-side comparison.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controller.estimator import Estimator
from controller.mcu_law import TICK_S, McuLoop, design
from controller.encoder import to_si
from controller.modes import CODE, MODES, OFF
from controller.params import Params
from controller.rig import Reading, duty_volts, quantise_volts
from controller.supervisor import Supervisor
from controller.loop import periods_in
from twin.scenarios import START, Disturbance, Disturbances, get_scenario, initial_state
from twin.simrig import SensorNoise, SimRig, period_steps, sense


def tick_params(params: Params) -> Params:
    """``params`` with the physics stepped once an MCU tick and the latency rounded to the
    nearest whole tick (the MCU applies a command at a tick): the twin of the MCU loop."""
    ticks = max(round(params.latency / TICK_S), 0)
    return params.replace(physics_timestep=TICK_S, latency=ticks * TICK_S)


def run(
    params: Params,
    init: Sequence[float],
    duration: float,
    seed: int = 0,
    loop: str = "mcu",
    disturbances: Sequence[Disturbance] = (),
) -> dict[str, np.ndarray]:
    """Run the twin ``duration`` s from the true state ``init`` (SI) with ``loop`` = ``mcu``
    (the MCU's law, the PC's commands where it is off) or ``pc`` (the PC's commands only).
    ``disturbances`` tap the rod (twin.scenarios.Disturbances: at the PC's sample of the
    period nearest their time, as on the PC's loop). Returns per tick: t (s), x_counts,
    theta_counts (what the MCU read), duty (applied), mode (code; the PC's where it applied
    the PC's) and the true x (m) and theta (rad). ``params`` are taken through
    :func:`tick_params`."""
    if loop not in ("mcu", "pc"):
        raise ValueError(f"loop = {loop!r}; give 'mcu' or 'pc'")
    p = tick_params(params)
    rig = SimRig(p, init, seed)
    rig.connect()
    noise = SensorNoise(p, seed)
    estimator, supervisor = Estimator(p), Supervisor(p)
    law = McuLoop(design(p))
    per_period = p.steps_per_period
    # The PC's command acts as the twin holds every command (twin.simrig.hold_steps): the
    # one before it for the period's first `late` ticks, then it.
    source, steps = period_steps(p)
    late = steps[0] if source[0] == -1 else 0
    schedule = Disturbances(disturbances, p)
    n = round(duration / TICK_S)
    out = {k: np.zeros(n, dtype=int) for k in ("x_counts", "theta_counts", "duty", "mode")}
    out.update({k: np.zeros(n) for k in ("t", "x", "theta")})
    before = latest = (0, CODE[OFF])  # the PC's commands in force: (duty, mode code)
    for k in range(n):
        x, _, theta, _ = rig.state()
        xc, cc, t_us = sense(x, theta, rig.time, noise.next(), p)
        if k % per_period == 0:  # the PC's sample: the MCU's counts of this tick
            obs = estimator.update(Reading(xc, cc, t_us))
            volts, mode = supervisor(obs)
            duty = int(quantise_volts(volts, p.voltage_limit, p.pwm_levels)[1])
            before, latest = latest, (duty, CODE[mode])
            schedule.apply(rig, k // per_period)
        pc_duty, pc_mode = before if k % per_period < late else latest
        duty, mode = law.step(xc, cc) if loop == "mcu" else (0, CODE[OFF])
        if mode == CODE[OFF]:
            duty, mode = pc_duty, pc_mode
        rig.set_volts(duty_volts(duty, p.voltage_limit, p.pwm_levels))
        rig.step(1)
        for key, value in zip(out, (xc, cc, duty, mode, k * TICK_S, x, theta)):
            out[key][k] = value
    return out


def as_log(out: dict[str, np.ndarray], params: Params) -> dict[str, np.ndarray]:
    """A :func:`run`'s ticks as the rows of a run log at the PC's rate (every
    ``steps_per_period`` tick, the PC's samples): t (s), x_meas (m), theta_meas (rad, from
    the counts), u (V applied), mode (names), and the true x, theta; what
    controller.metrics.compute_metrics and twin.viewing.plots.plot_run read."""
    p = tick_params(params)
    rows = slice(0, None, p.steps_per_period)
    x_meas, theta_meas = to_si(out["x_counts"][rows], out["theta_counts"][rows], p)
    return {
        "t": out["t"][rows],
        "x_meas": np.asarray(x_meas, float),
        "theta_meas": np.asarray(theta_meas, float),
        "u": duty_volts(out["duty"][rows].astype(float), p.voltage_limit, p.pwm_levels),
        "mode": np.array([MODES[code] for code in out["mode"][rows]]),
        "x": out["x"][rows],
        "theta": out["theta"][rows],
    }


def run_scenario(name: str, params: Params, seed: int = 0, duration: float | None = None) -> dict:
    """Scenario ``name`` on the twin with the MCU's law closing the loop (its start, seeded
    perturbation, disturbance and duration unless given (s), as twin.scenarios runs it with
    the PC's): the metrics of controller.metrics.compute_metrics."""
    from controller.metrics import compute_metrics

    scenario = get_scenario(name)
    p = scenario.base_params(params)
    duration = scenario.duration if duration is None else duration
    out = run(p, initial_state(scenario, seed), duration, seed, "mcu", START[name].disturbances)
    return compute_metrics(as_log(out, p), p)


def run_cases(params, amplitude, width, cases, duration=None, progress=None) -> dict:
    """twin.studies.batch.run_batch's study with the MCU's law closing the loop: every candidate
    dither (``amplitude`` V, ``width`` s^2/m^2) in every case (twin.studies.batch.Case: one
    scenario, its friction, seed and changes), a run each at the MCU's tick. Returns each metric as
    an array of shape (candidates, cases); ``progress`` gets the control periods as they run."""
    names = {c.scenario for c in cases}
    if len(names) != 1:
        raise ValueError(f"one scenario per study, got {sorted(names)}")
    runs = [
        [
            run_scenario(
                c.scenario,
                c.params(params).replace(dither_amplitude=float(a), dither_width=float(w)),
                c.seed,
                duration,
            )
            for c in cases
        ]
        for a, w in zip(amplitude, width)
    ]
    if progress is not None:
        progress(periods_in(runs[0][0]["duration"], params))
    return {
        key: np.array([[r[key] for r in row] for row in runs])
        for key in runs[0][0]
        if key != "lqr_gains"
    }
