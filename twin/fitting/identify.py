"""Identification of the twin's drive, friction and rod from rig logs (issue #12).

Only what a rig's log has is used: the encoder counts, the MCU's timestamps and the applied
volts. Columns of the true state, where a twin's log has them, are ignored.

The fit has two stages:

1. **A linear start.** On the samples where the cart slides (the sign of its velocity is sure), the
   cart's equation of motion with the rod's reaction, (M + m) x_ddot + m l/2 (theta_ddot cos theta -
   theta_dot^2 sin theta) = C1 u_eff - C2 x_dot - (F_c + F_s exp(-(x_dot / v_s)^2)) sgn(x_dot), is
   linear in (C1, C2, F_c, F_s) for a given Stribeck velocity v_s; velocities and accelerations are
   finite differences of the counts, and u_eff is the volts that acted over the samples for a given
   latency. Each latency on the physics-step grid and each v_s of a short list is tried (and the fit
   without F_s); the least residual gives the start. Terms this stage sees poorly or not at all (a
   dead band, static friction, hinge damping) then start from a coarse grid scored by the twin's own
   residual (twin.fitting.problem.robust_start). This avoids the local minima a naive start falls
   into; its coarse values can lead into others, so the fit starts from the linear values too.
2. **The twin itself.** From that start (and the linear one when it leaves a misfit),
   ``scipy.optimize.least_squares`` adjusts the parameters, and each training log's start (within
   START_OFFSET counts of its first reading), so that the twin, fed the logged volts, retraces the
   logged counts. The latency is scanned on the physics-step grid (twin.fitting.latency): a fit at
   the start's latency, a scan of the grid with its values held, then a walk from the best toward
   less residual. The residual is in counts, so its RMS compares directly with the quantisation
   floor, 1/sqrt(12) = 0.29 counts.

scipy's least squares is used rather than MuJoCo's own system identification tools because the
model to fit is the twin as the project runs it (SimRig, with its latency, PWM and Stribeck
friction set every physics step), which a residual function reproduces in a few lines, and
scipy gives the Jacobian for the intervals.

Model structures (STRUCTURES): ``coulomb`` (C1, C2, F_c), ``deadband`` (+ drive_deadband),
``stribeck`` (+ stribeck_friction, stribeck_velocity), ``hinge`` (+ rod_damping), ``direction`` (+
reverse_gain_ratio) and ``rack`` (C1, C2 and the rack's friction as a map along the rail,
rack_friction_map, in place of one level; fitted only when named); ``rod`` adds rod_mass and
rod_length to any. The latency's interval is the profile of the cost over the physics-step grid, and
a step more each side (the rig's delay lies between steps). Each is fitted on the training logs and
scored on the validation logs, whose starts are fitted with the parameters held. The result is a
twin.fitting.fit_report.Fit; twin.fitting.fit_report chooses between structures (the simpler of two
that score within 2 %) and writes the TOML."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controller.params import Params
from twin.fitting.fit_report import Fit, misfit
from twin.fitting.latency import LatencyScan, latency_spread
from twin.fitting.linear_start import linear_start, map_start
from twin.fitting.logs import RigLog, split
from twin.fitting.problem import fit_bounds, robust_start, uncertainty, unidentified
from twin.fitting.residual import (
    START_OFFSET,
    fit_offsets,
    log_residual,
    residual,
    simulate,
    simulate_many,
)
from twin.fitting.structures import DEFAULT_STRUCTURES, MAP, RACK_KNOTS, ROD, STRUCTURES

__all__ = [
    "DEFAULT_STRUCTURES",
    "ROD",
    "START_OFFSET",
    "STRUCTURES",
    "RigLog",
    "fit",
    "fit_bounds",
    "fit_menu",
    "fit_offsets",
    "log_residual",
    "residual",
    "simulate",
    "simulate_many",
    "split",
]


def fit(
    train: Sequence[RigLog],
    validation: Sequence[RigLog],
    params: Params,
    structure: str = "coulomb",
    rod: bool = False,
) -> Fit:
    """Fit ``structure`` (and with ``rod`` the rod's mass and length) on ``train``, score it on
    ``validation``; the latency from the scan (twin.fitting.latency). Each log's start offset
    (within START_OFFSET counts of its first reading) is fitted with it, for the training logs
    jointly with the parameters, for the validation logs with the parameters held."""
    names, params, starts, latency0 = _start(train, params, structure, rod)
    scan = LatencyScan(train, params, names, starts)
    best = scan.best(latency0)
    result, problem = scan.tried[best]
    latency_half, steps_in = scan.interval(best)
    values = dict(zip(names, problem.values(result.x).tolist()))
    values["latency"] = problem.base.latency
    half, corr = uncertainty(result, problem)
    half = np.hypot(half, latency_spread(scan.tried, best, steps_in))
    missing = unidentified(names, values, half, corr)
    if best in (0, scan.grid) and scan.grid > 0:  # the least cost on an end: past it?
        missing.append(
            f"latency (at the end of its grid, {values['latency'] * 1e3:g} ms: the rig's delay "
            "may lie beyond it)"
        )
    data = problem.data_rows(result.fun)
    fitted = problem.params(result.x)
    val = residual(validation, fitted, fit_offsets(validation, fitted)) if validation else data
    return Fit(
        structure,
        names,
        values,
        {**dict(zip(names, half.tolist())), "latency": latency_half},
        corr,
        float(np.sqrt(np.mean(data**2))),
        float(np.sqrt(np.mean(val**2))),
        tuple(log.name for log in train),
        missing,
    )


def _start(
    train: Sequence[RigLog], params: Params, structure: str, rod: bool
) -> tuple[tuple[str, ...], Params, list[dict], float]:
    """The names to fit (a rack map's knots each by name), the parameters they start from (a
    map's: one-level friction off), their starts (the robust one, the linear one it began
    from, and the linear one without Stribeck friction; twin.fitting.latency.LatencyScan
    tries each while the fit before leaves a misfit), and the linear start's latency (s)."""
    names = STRUCTURES[structure] + (ROD if rod else ())
    start, latency0 = linear_start(train, params)
    if MAP in names:  # the rack's level is its knots: one-level friction is off
        knots = len(params.rack_friction_map) or RACK_KNOTS
        i = names.index(MAP)
        names = names[:i] + tuple(f"{MAP}[{k}]" for k in range(knots)) + names[i + 1 :]
        params = params.replace(cart_friction=0.0, stribeck_friction=0.0)
        start.update(map_start(train, params, latency0, knots))
    robust = robust_start(train, params.replace(latency=latency0), names, start)
    linear = {n: v for n, v in start.items() if n in names}
    # and the linear start with no Stribeck excess: on three 6 s logs of a slow MCU (seed 18),
    # both the robust and the linear start took F_s 0.74 for the truth's 0.4 (a weak first
    # chirp), and both fits ended at 14 counts RMS with v_s 87 % low; from F_s 0, at 0.30
    # counts, every value within 0.3 %
    coulomb = {**linear, "stribeck_friction": 0.0} if "stribeck_friction" in linear else linear
    return names, params, [robust, linear, coulomb], latency0


def fit_menu(
    train: Sequence[RigLog],
    validation: Sequence[RigLog],
    params: Params,
    on_escalate=None,
    structures: Sequence[str] = DEFAULT_STRUCTURES,
) -> list[Fit]:
    """The fits commissioning makes: the plain ``coulomb`` structure, and when it leaves more
    than the misfit gate (twin.fitting.fit_report.misfit), the other ``structures`` too (by default
    DEFAULT_STRUCTURES; ``on_escalate(coulomb_fit)`` is called first, to say so). Choose with
    twin.fitting.fit_report.choose; a best fit still past the gate is not this rig's twin."""
    fits = [fit(train, validation, params, "coulomb")]
    if misfit(fits[0]):
        if on_escalate is not None:
            on_escalate(fits[0])
        fits += [fit(train, validation, params, s) for s in structures if s != "coulomb"]
    return fits
