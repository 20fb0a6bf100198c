"""Identification of the twin's drive and friction from rig logs (issue #12).

Only what a rig's log has is used: the encoder counts, the MCU's timestamps and the applied
volts. Columns of the true state, where a twin's log has them, are ignored.

The fit has two stages:

1. **A linear start.** On the samples where the cart slides (the sign of its velocity is
   sure), the cart's equation of motion with the rod's reaction,
   (M + m) x_ddot + m l/2 (theta_ddot cos theta - theta_dot^2 sin theta)
   = C1 u_eff - C2 x_dot - F_c sgn(x_dot),
   is linear in (C1, C2, F_c); velocities and accelerations are finite differences of the
   counts, and u_eff is the volts that acted over the samples for a given latency. Each
   latency on the physics-step grid is tried; the least residual gives the start. This avoids
   the local minima a naive start falls into.
2. **The twin itself.** From that start, ``scipy.optimize.least_squares`` adjusts the
   parameters so that the twin, fed the logged volts from the logged start, retraces the
   logged counts, at the start's latency and its neighbours. The residual is in counts, so its
   RMS compares directly with the quantisation floor, 1/sqrt(12) = 0.29 counts.

scipy's least squares is used rather than MuJoCo's own system identification tools because the
model to fit is the twin as the project runs it (SimRig, with its latency and PWM), which a
residual function reproduces in a few lines, and scipy gives the Jacobian for the intervals.

Model structures: ``coulomb`` (C1, C2, F_c), ``deadband`` (+ drive_deadband) and ``hinge``
(+ rod_damping). Each is fitted on the training logs and scored on the validation logs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from controller import encoder
from controller.estimator import CLOCK_WRAP_US
from controller.params import Params
from twin.simrig import SimRig

#: The parameters each model structure fits.
STRUCTURES: dict[str, tuple[str, ...]] = {
    "coulomb": ("motor_gain", "motor_damping", "cart_friction"),
    "deadband": ("motor_gain", "motor_damping", "cart_friction", "drive_deadband"),
    "hinge": ("motor_gain", "motor_damping", "cart_friction", "rod_damping"),
}
#: The RMS residual (counts) of perfect quantisation of a continuous signal.
QUANTISATION_FLOOR = 1.0 / math.sqrt(12.0)
#: A sample counts as sliding when the cart moved at least this many counts a period.
SLIDING_COUNTS = 4


@dataclass(frozen=True)
class RigLog:
    """What identification reads of one log: counts, MCU time and applied volts."""

    name: str
    x_counts: np.ndarray
    theta_counts: np.ndarray
    t: np.ndarray  # s, from the MCU's timestamps, starting at 0
    u: np.ndarray  # V applied
    score_from: int = 0  # the residual counts from this sample on (the run starts at 0)

    @classmethod
    def from_arrays(cls, name: str, log: dict[str, np.ndarray]) -> RigLog:
        """Take the rig's columns of a run log (controller.runlog.read_log)."""
        for column in ("x_counts", "theta_counts", "mcu_time_us", "u"):
            if column not in log:
                raise ValueError(f"log {name!r} has no column {column!r}; is it a run log?")
        t_us = log["mcu_time_us"].astype(np.int64)
        steps = np.diff(t_us) % CLOCK_WRAP_US
        t = np.concatenate([[0.0], np.cumsum(steps) * 1e-6])
        u = np.nan_to_num(log["u"])
        # A rig's first period is irregular (the first command arms the MCU): start at the
        # first sample from which the periods are regular.
        regular = np.abs(steps - np.median(steps)) <= 0.25 * np.median(steps) if len(steps) else []
        first = int(np.argmax(regular)) if len(steps) and regular.any() else 0
        return cls(
            name,
            log["x_counts"][first:].astype(float),
            log["theta_counts"][first:].astype(float),
            t[first:] - t[first],
            u[first:],
        )


@dataclass
class Fit:
    """A fitted structure: its values, 95 % intervals, correlations and residuals."""

    structure: str
    names: tuple[str, ...]
    values: dict[str, float]
    intervals: dict[str, float]  # +/- half-width, 95 %
    correlation: np.ndarray
    train_rms: float  # counts
    validation_rms: float  # counts
    logs: tuple[str, ...] = ()
    unidentified: list[str] = field(default_factory=list)

    def params(self, base: Params) -> Params:
        """``base`` with the fitted values."""
        return base.replace(**self.values)


def linear_start(logs: Sequence[RigLog], params: Params) -> tuple[dict[str, float], float]:
    """Stage 1: (C1, C2, F_c) by linear least squares on the sliding samples, and the latency
    (s, on the physics-step grid) whose fit leaves the least residual."""
    best = None
    for steps in range(params.steps_per_period + 1):
        latency = steps * params.physics_timestep
        A, y = _regression(logs, params, latency)
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        ssr = float(np.sum((A @ coef - y) ** 2))
        if best is None or ssr < best[0]:
            best = (ssr, coef, latency)
    _, (c1, c2, fc), latency = best
    return {
        "motor_gain": float(c1),
        "motor_damping": float(c2),
        "cart_friction": float(max(fc, 0.0)),
    }, latency


def _regression(logs, params: Params, latency: float) -> tuple[np.ndarray, np.ndarray]:
    M, m, l = params.cart_mass, params.rod_mass, params.rod_length
    rows, rhs = [], []
    for log in logs:
        x, theta = encoder.to_si(log.x_counts, log.theta_counts, params)
        theta = np.unwrap(theta)
        dt = np.diff(log.t)
        T = float(np.median(dt))
        v_mid = np.diff(x) / dt
        w_mid = np.diff(theta) / dt
        v = (v_mid[1:] + v_mid[:-1]) / 2  # at samples 1..n-2
        a = np.diff(v_mid) / ((dt[1:] + dt[:-1]) / 2)
        w = (w_mid[1:] + w_mid[:-1]) / 2
        alpha = np.diff(w_mid) / ((dt[1:] + dt[:-1]) / 2)
        th = theta[1:-1]
        # volts acting over period k (samples k -> k+1): u[k-1] for the latency, then u[k]
        share = latency / T
        acting = (1 - share) * log.u + share * np.concatenate([[0.0], log.u[:-1]])
        u_eff = (acting[:-2] + acting[1:-1]) / 2  # the two periods around sample k
        y = (M + m) * a + m * l / 2 * (alpha * np.cos(th) - w * w * np.sin(th))
        moving = np.abs(np.diff(log.x_counts)) >= SLIDING_COUNTS
        sliding = moving[1:] & moving[:-1] & (np.sign(v_mid[1:]) == np.sign(v_mid[:-1]))
        regular = np.abs(dt - T) <= 0.1 * T  # a late or early sample smears the differences
        sliding &= regular[1:] & regular[:-1]
        rows.append(np.column_stack([u_eff, -v, -np.sign(v)])[sliding])
        rhs.append(y[sliding])
    A, y = np.concatenate(rows), np.concatenate(rhs)
    if len(y) < 20:
        raise ValueError(
            f"only {len(y)} samples where the cart slides; excite the rig more "
            "(a chirp of a few volts, scripts/hardware.py --scenario chirp)"
        )
    return A, y


def simulate(log: RigLog, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """The twin fed ``log``'s volts from its first sample, at rest (an excitation run starts
    with the rod hanging still), on the log's time base: the cart and rod angle, in counts
    (continuous), at each logged sample."""
    x0, th0 = encoder.to_si(log.x_counts[0], log.theta_counts[0], params)
    th0 = th0 if th0 >= 0 else th0 + 2 * math.pi  # the rod's hanging side, unwrapped
    rig = SimRig(params.replace(x_noise=0.0, theta_noise=0.0), init=(x0, 0.0, th0, 0.0))
    rig.connect()
    n = len(log.u)
    xs, ths = np.empty(n), np.empty(n)
    # On the log's own time base: a rig's periods are not all 20 ms, and a command acts from
    # its sample's time plus the latency until the next command does.
    times = np.append(log.t, log.t[-1] + params.control_period).tolist()
    for k, u in enumerate(log.u.tolist()):
        x, _, theta, _ = rig.state()
        xs[k], ths[k] = x, theta
        rig.step_to(times[k] + params.latency)
        rig.set_volts(u)
        rig.step_to(times[k + 1])
    return (xs / params.x_resolution, (ths - encoder.HANGING) / params.theta_resolution)


def residual(logs: Sequence[RigLog], params: Params) -> np.ndarray:
    """Simulated minus logged counts, cart then rod, of every log."""
    out = []
    for log in logs:
        xs, ths = simulate(log, params)
        k = log.score_from
        out += [xs[k:] - log.x_counts[k:], ths[k:] - log.theta_counts[k:]]
    return np.concatenate(out)


def fit(
    train: Sequence[RigLog],
    validation: Sequence[RigLog],
    params: Params,
    structure: str = "coulomb",
) -> Fit:
    """Fit ``structure`` on ``train``, score it on ``validation``; latency from the scan."""
    names = STRUCTURES[structure]
    start, latency0 = linear_start(train, params)
    step = params.physics_timestep
    grid = params.steps_per_period

    def at(steps: int):
        base = params.replace(latency=steps * step)
        x0 = np.array([start.get(n, getattr(base, n)) for n in names], float)
        scale = np.array([max(abs(v), 0.05) for v in x0])

        def fun(z):
            return residual(train, base.replace(**dict(zip(names, (z * scale).tolist()))))

        result = least_squares(
            fun, x0 / scale, bounds=(np.zeros(len(names)), np.inf), diff_step=1e-3, max_nfev=60
        )
        return result, base, scale

    # The latency: walk the physics-step grid from the linear start's toward less residual
    # (its estimate is biased by a step or two: finite differences smear the timing).
    tried = {}
    k = round(latency0 / step)
    tried[k] = at(k)
    for direction in (-1, 1):
        j = k + direction
        while 0 <= j <= grid:
            tried[j] = at(j)
            if tried[j][0].cost >= tried[j - direction][0].cost:
                break
            j += direction
    best = min(tried.values(), key=lambda r: r[0].cost)
    result, base, scale = best
    values = dict(zip(names, (result.x * scale).tolist()))
    values["latency"] = base.latency
    fitted = base.replace(**{n: values[n] for n in names})
    n, p = len(result.fun), len(names)
    sigma2 = 2 * result.cost / max(n - p, 1)
    J = result.jac * (1.0 / scale)  # d residual / d parameter (physical units)
    cov = np.linalg.pinv(J.T @ J) * sigma2
    half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(d, d)
    unidentified = [
        f"{name} (interval wider than its value)"
        for name, h in zip(names, half)
        if h > max(abs(values[name]), 1e-9)
    ]
    for i, j in zip(*np.triu_indices(p, 1)):
        if abs(corr[i, j]) > 0.99:
            unidentified.append(f"{names[i]} and {names[j]} (correlation {corr[i, j]:+.3f})")
    train_rms = float(np.sqrt(np.mean(result.fun**2)))
    val = residual(validation, fitted) if validation else result.fun
    return Fit(
        structure,
        names,
        values,
        dict(zip(names, half.tolist())),
        corr,
        train_rms,
        float(np.sqrt(np.mean(val**2))),
        tuple(log.name for log in train),
        unidentified,
    )


def split(logs: Sequence[RigLog], share: float = 0.7) -> tuple[list[RigLog], list[RigLog]]:
    """Training and validation logs: every third log validates; a single log is cut in time:
    its first ``share`` trains, and the rest validates (simulated from the log's start)."""
    if len(logs) >= 2:
        val = [log for k, log in enumerate(logs) if k % 3 == 2] or [logs[-1]]
        return [log for log in logs if log not in val], val
    log = logs[0]
    cut = int(len(log.u) * share)
    head = RigLog(
        f"{log.name}[:{cut}]", log.x_counts[:cut], log.theta_counts[:cut], log.t[:cut], log.u[:cut]
    )
    tail = RigLog(f"{log.name}[{cut}:]", log.x_counts, log.theta_counts, log.t, log.u, cut)
    return [head], [tail]


def to_toml(fits: Sequence[Fit], best: Fit) -> str:
    """Flat ``key = value`` lines of ``best`` (keys as in controller/params.py), with each
    value's interval and the logs it came from as comments, and the other structures'
    residuals."""
    lines = [
        f"# identified by scripts/identify.py: structure {best.structure!r} from "
        f"{', '.join(best.logs)}",
        f"# residual RMS: train {best.train_rms:.3f} counts, validation "
        f"{best.validation_rms:.3f} counts (quantisation floor {QUANTISATION_FLOOR:.3f})",
    ]
    for other in fits:
        lines.append(f"#   {other.structure:9s} validation {other.validation_rms:.3f} counts")
    if best.unidentified:
        lines.append(f"# not identified by these logs: {'; '.join(best.unidentified)}")
    for name in best.names:
        lines.append(f"{name} = {best.values[name]!r}  # +/- {best.intervals[name]:.3g} (95 %)")
    lines.append(f"latency = {best.values['latency']!r}  # scanned on the physics-step grid")
    return "\n".join(lines) + "\n"
