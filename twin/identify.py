"""Identification of the twin's drive, friction and rod from rig logs (issue #12).

Only what a rig's log has is used: the encoder counts, the MCU's timestamps and the applied
volts. Columns of the true state, where a twin's log has them, are ignored.

The fit has two stages:

1. **A linear start.** On the samples where the cart slides (the sign of its velocity is
   sure), the cart's equation of motion with the rod's reaction,
   (M + m) x_ddot + m l/2 (theta_ddot cos theta - theta_dot^2 sin theta)
   = C1 u_eff - C2 x_dot - (F_c + F_s exp(-(x_dot / v_s)^2)) sgn(x_dot),
   is linear in (C1, C2, F_c, F_s) for a given Stribeck velocity v_s; velocities and
   accelerations are finite differences of the counts, and u_eff is the volts that acted over
   the samples for a given latency. Each latency on the physics-step grid and each v_s of a
   short list is tried (and the fit without F_s); the least residual gives the start. Terms
   this stage sees poorly or not at all (a dead band, static friction, hinge damping) then
   start from a coarse grid scored by the twin's own residual (:func:`robust_start`). This
   avoids the local minima a naive start falls into.
2. **The twin itself.** From that start, ``scipy.optimize.least_squares`` adjusts the
   parameters, and each training log's start (within a count of its first reading), so that
   the twin, fed the logged volts, retraces the logged counts. The latency is scanned on the
   physics-step grid: a fit at the start's latency, a scan of the grid with its values held,
   then a walk from the best toward less residual. The residual is in counts, so its RMS
   compares directly with the quantisation floor, 1/sqrt(12) = 0.29 counts.

scipy's least squares is used rather than MuJoCo's own system identification tools because the
model to fit is the twin as the project runs it (SimRig, with its latency, PWM and Stribeck
friction set every physics step), which a residual function reproduces in a few lines, and
scipy gives the Jacobian for the intervals.

Model structures (STRUCTURES): ``coulomb`` (C1, C2, F_c), ``deadband`` (+ drive_deadband),
``stribeck`` (+ stribeck_friction, stribeck_velocity), ``hinge`` (+ rod_damping),
``direction`` (+ reverse_gain_ratio) and ``rack`` (C1, C2 and the rack's friction as a map along
the rail, rack_friction_map, in place of one level; fitted only when named); ``rod`` adds
rod_mass and rod_length to any. The latency's interval is the profile of the cost over the
physics-step grid, and a step more each side (the rig's delay lies between steps). Each is
fitted on the training logs and scored on the validation logs, whose starts are fitted with the
parameters held. The result is a
twin.fit_report.Fit; twin.fit_report chooses between structures (the simpler of two that score
within 2 %) and writes the TOML."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from controller import encoder
from controller.params import Params, param_fields, upper_bound
from twin.fit_report import MISFIT_FLOORS, QUANTISATION_FLOOR, Fit, assign, misfit
from twin.intervals import sandwich_covariance
from twin.replay import Replay, replay_many, sample_times

#: The parameters each model structure fits.
STRUCTURES: dict[str, tuple[str, ...]] = {
    "coulomb": ("motor_gain", "motor_damping", "cart_friction"),
    "deadband": ("motor_gain", "motor_damping", "cart_friction", "drive_deadband"),
    "stribeck": (
        "motor_gain",
        "motor_damping",
        "cart_friction",
        "stribeck_friction",
        "stribeck_velocity",
    ),
    "hinge": ("motor_gain", "motor_damping", "cart_friction", "rod_damping"),
    "direction": ("motor_gain", "motor_damping", "cart_friction", "reverse_gain_ratio"),
}
#: The ``rack`` structure: the rack's dry friction as a map along the rail (its knots evenly
#: from -x_limit to +x_limit, linear between) in place of one level. RACK_KNOTS of them (8.1
#: cm apart on the paper's rack), or as many as the base parameters' map has (--set
#: rack_friction_map=0,0,0,0,0 fits 5). Its written form is cart_friction = the knots' mean,
#: rack_friction_map = each knot less it.
RACK_KNOTS = 13
MAP = "rack_friction_map"
STRUCTURES["rack"] = ("motor_gain", "motor_damping", MAP)
#: The structures fitted when none are named: all but ``rack``, whose map costs a replay of
#: every log a knot in each step of the fit, and needs logs that travel the rail (``ramp``).
DEFAULT_STRUCTURES = tuple(s for s in STRUCTURES if s != "rack")
#: The map's regularisation (counts per N): each difference of neighbouring knots is a residual
#: row of this weight, so the map stays flat where the logs say little (beyond the range the
#: cart travelled) and smooth where they say much.
MAP_SMOOTHING = 3.0
#: The rod's parameters, fitted on top of any structure with ``rod=True`` (``--rod``).
ROD = ("rod_mass", "rod_length")
#: Coarse starts for the terms the linear start cannot see; the twin's residual at each picks
#: the start (a dead band is started with the same total friction, F_c + C1 band).
STARTS: dict[str, tuple[float, ...]] = {
    "drive_deadband": (0.0, 0.25, 0.5, 1.0, 1.5, 2.0),  # V
    "stribeck_friction": (0.0, 0.25, 0.5, 1.0, 2.0),  # N
    "stribeck_velocity": (0.003, 0.01, 0.03),  # m/s
    "rod_damping": (0.0, 0.001, 0.003, 0.01),  # N m s/rad
    "reverse_gain_ratio": (1.0, 0.7, 0.85, 1.2),
}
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
        t = sample_times(log)
        steps = np.diff(t)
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


#: The Stribeck velocities (m/s) the linear start tries: its friction column is
#: -sgn(x_dot) exp(-(x_dot / v_s)^2), so that static friction, where the data have it, does not
#: bias C2 (a friction falling with speed looks like less viscous damping).
LINEAR_STRIBECK_VELOCITIES = (0.005, 0.01, 0.02, 0.05)


def linear_start(logs: Sequence[RigLog], params: Params) -> tuple[dict[str, float], float]:
    """Stage 1: (C1, C2, F_c, and the Stribeck excess over F_c and its velocity) by linear least
    squares on the sliding samples, and the latency (s, on the physics-step grid) and Stribeck
    velocity whose fit leaves the least residual."""
    best = None
    for steps in range(params.steps_per_period + 1):
        latency = steps * params.physics_timestep
        A, y, v, _ = _regression(logs, params, latency)
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        fits = [(float(np.sum((A @ coef - y) ** 2)), (*coef, 0.0), params.stribeck_velocity)]
        for v_s in LINEAR_STRIBECK_VELOCITIES:
            B = np.column_stack([A, -np.sign(v) * np.exp(-((v / v_s) ** 2))])
            coef, *_ = np.linalg.lstsq(B, y, rcond=None)
            # a column the sliding samples barely see can take any size: keep it plausible
            if coef[2] >= 0 and 0 <= coef[3] <= max(2 * coef[2], 0.5):
                fits.append((float(np.sum((B @ coef - y) ** 2)), tuple(coef), v_s))
        for ssr, coef, v_s in fits:
            if best is None or ssr < best[0]:
                best = (ssr, coef, latency, v_s)
    _, (c1, c2, fc, excess), latency, v_s = best
    return {
        "motor_gain": float(c1),
        "motor_damping": float(c2),
        "cart_friction": float(max(fc, 0.0)),
        "stribeck_friction": float(max(excess, 0.0)),
        "stribeck_velocity": v_s,
    }, latency


def _regression(logs, params: Params, latency: float) -> tuple[np.ndarray, ...]:
    """The linear start's rows [u_eff, -x_dot, -sgn x_dot], right-hand sides (N), and the
    rows' velocities (m/s) and positions (m), from every sliding sample of ``logs``."""
    M, m, l = params.cart_mass, params.rod_mass, params.rod_length
    rows, rhs, speeds, places = [], [], [], []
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
        speeds.append(v[sliding])
        places.append(x[1:-1][sliding])
    A, y = np.concatenate(rows), np.concatenate(rhs)
    if len(y) < 20:
        raise ValueError(
            f"only {len(y)} samples where the cart slides; excite the rig more "
            "(a chirp of a few volts, scripts/hardware.py --scenario chirp)"
        )
    return A, y, np.concatenate(speeds), np.concatenate(places)


def _hats(x: np.ndarray, knots: int, params: Params) -> np.ndarray:
    """(len(x), knots): the weight of each knot in the map's level at positions ``x`` (m)."""
    t = np.clip((x + params.x_limit) / (2 * params.x_limit) * (knots - 1), 0, knots - 1)
    i = np.minimum(np.floor(t).astype(int), knots - 2)
    frac = t - i
    out = np.zeros((len(x), knots))
    out[np.arange(len(x)), i] = 1 - frac
    out[np.arange(len(x)), i + 1] = frac
    return out


def map_start(logs: Sequence[RigLog], params: Params, latency: float, knots: int) -> dict:
    """The linear start of the ``rack`` structure: C1, C2 and the friction level at each knot
    (N), by least squares on the sliding samples with the level's column split over the knots
    by position, and the knots' differences as rows of weight MAP_SMOOTHING (a knot the cart
    never reached takes its neighbours' level)."""
    A, y, v, x = _regression(logs, params, latency)
    friction = A[:, 2:3] * _hats(x, knots, params)  # -sgn(v) split over the knots
    B = np.column_stack([A[:, :2], friction])
    scale = MAP_SMOOTHING * np.sqrt(np.mean(y * y)) / 10.0  # the rows are in N, not counts
    D = np.zeros((knots - 1, 2 + knots))
    for k in range(knots - 1):
        D[k, 2 + k], D[k, 3 + k] = -scale, scale
    coef, *_ = np.linalg.lstsq(np.vstack([B, D]), np.concatenate([y, np.zeros(knots - 1)]))
    out = {"motor_gain": float(coef[0]), "motor_damping": float(coef[1])}
    for k in range(knots):
        out[f"{MAP}[{k}]"] = float(coef[2 + k])
    return out


def simulate_many(jobs, nthread: int = 2) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`simulate` of every ``(log, params, offset)`` of ``jobs``, at once: the one replay
    of a log (twin.replay.replay_many: one ``mujoco.rollout`` call, each on its own model, on
    ``nthread`` threads), from rest at the first reading moved by ``offset``."""
    replays = []
    for log, params, offset in jobs:
        x0, th0 = encoder.to_si(
            log.x_counts[0] + offset[0], log.theta_counts[0] + offset[1], params
        )
        th0 = th0 if th0 >= 0 else th0 + 2 * math.pi  # the rod's hanging side, unwrapped
        replays.append(Replay(params, log.t, log.u, (x0, 0.0, th0, 0.0)))
    return [
        encoder.exact_counts(states[:, 0], states[:, 2], params)
        for states, (_, params, _) in zip(replay_many(replays, nthread), jobs)
    ]


def simulate(
    log: RigLog, params: Params, offset: Sequence[float] = (0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """The twin fed ``log``'s volts from its first sample, at rest (an excitation run starts
    with the rod hanging still), on the log's time base: the cart and rod angle, in counts
    (continuous), at each logged sample. ``offset`` (counts, cart and rod) moves the start
    from the first reading, which is the true start only to within its quantisation."""
    return simulate_many([(log, params, offset)], nthread=1)[0]


def log_residual(log: RigLog, params: Params, offset: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Simulated minus logged counts of one log, cart then rod, from its ``score_from``."""
    return _residual_of(log, simulate(log, params, offset))


def _residual_of(log: RigLog, replay: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    xs, ths = replay
    k = log.score_from
    return np.concatenate([xs[k:] - log.x_counts[k:], ths[k:] - log.theta_counts[k:]])


def residual(logs: Sequence[RigLog], params: Params, offsets=None) -> np.ndarray:
    """Simulated minus logged counts, cart then rod, of every log (``offsets``: each log's
    start offset in counts, as :func:`simulate`; none by default), replayed at once."""
    offsets = offsets if offsets is not None else [(0.0, 0.0)] * len(logs)
    replays = simulate_many([(log, params, o) for log, o in zip(logs, offsets)])
    return np.concatenate([_residual_of(log, r) for log, r in zip(logs, replays)])


#: How far (counts) a log's true start may lie from its first reading, cart and rod: half a
#: count of quantisation, and sensor noise of up to 0.6 counts at 4 standard deviations. (At
#: 1 count, a log with 0.5 counts of noise, one in about six, pinned its start on the bound,
#: and the fit settled 2 ms off in latency, C1 3 % off, at twice the floor.)
START_OFFSET = 3.0


def fit_offsets(logs: Sequence[RigLog], params: Params) -> list[tuple[float, float]]:
    """Each log's start offset (counts) that best fits it with ``params`` held: how a
    validation log is scored (its start is as unknown as a training log's)."""
    out = []
    for log in logs:
        result = least_squares(
            lambda o, log=log: log_residual(log, params, o),
            np.zeros(2),
            bounds=(-START_OFFSET, START_OFFSET),
            diff_step=1e-3,
            max_nfev=30,
        )
        out.append(tuple(result.x.tolist()))
    return out


class _Problem:
    """The least-squares problem of one latency: the scaled parameters, then each training
    log's start offset (counts). Its Jacobian simulates only the log an offset belongs to."""

    def __init__(self, logs, base: Params, names, x0: np.ndarray, offsets0=None) -> None:
        self.logs, self.base, self.names = list(logs), base, tuple(names)
        self.scale = np.array([max(abs(v), 0.05) for v in x0])
        offsets0 = np.zeros(2 * len(self.logs)) if offsets0 is None else np.ravel(offsets0)
        self.z0 = np.concatenate([x0 / self.scale, offsets0])
        p = len(self.names)
        lower, upper = fit_bounds(self.names, base)
        # x0 may sit on a bound (a term started at 0): keep it inside, as least_squares needs
        self.z0[:p] = np.clip(self.z0[:p], lower / self.scale, upper / self.scale)
        self.lower = np.concatenate(
            [lower / self.scale, np.full(2 * len(self.logs), -START_OFFSET)]
        )
        self.upper = np.concatenate([upper / self.scale, np.full(2 * len(self.logs), START_OFFSET)])
        self._cache: tuple[bytes, list[np.ndarray]] | None = None
        self.penalty = self._penalty_matrix()

    def values(self, z: np.ndarray) -> np.ndarray:
        """The fitted values of ``z`` in their own units (the start offsets left out)."""
        return z[: len(self.names)] * self.scale[: len(self.names)]

    def params(self, z: np.ndarray) -> Params:
        return assign(self.base, dict(zip(self.names, self.values(z).tolist())))

    def _penalty_matrix(self) -> np.ndarray:
        """Rows (per scaled value) of the map's regularisation: MAP_SMOOTHING times each
        difference of neighbouring knots; none without a map."""
        knots = [i for i, n in enumerate(self.names) if n.startswith(MAP + "[")]
        out = np.zeros((max(len(knots) - 1, 0), len(self.z0)))
        for row, (a, b) in enumerate(zip(knots, knots[1:])):
            out[row, a] = -MAP_SMOOTHING * self.scale[a]
            out[row, b] = MAP_SMOOTHING * self.scale[b]
        return out

    def offsets(self, z: np.ndarray) -> list[tuple[float, float]]:
        rest = z[len(self.names) :]
        return [(float(rest[2 * j]), float(rest[2 * j + 1])) for j in range(len(self.logs))]

    def _pieces(self, z: np.ndarray) -> list[np.ndarray]:
        key = z.tobytes()
        if self._cache is None or self._cache[0] != key:
            q, offsets = self.params(z), self.offsets(z)
            replays = simulate_many([(g, q, o) for g, o in zip(self.logs, offsets)])
            self._cache = (key, [_residual_of(g, r) for g, r in zip(self.logs, replays)])
        return self._cache[1]

    def data_rows(self, fun: np.ndarray) -> np.ndarray:
        """The logs' rows (counts) of a residual :meth:`fun` gave, without the penalty rows."""
        return fun[: len(fun) - len(self.penalty)]

    def fun(self, z: np.ndarray) -> np.ndarray:
        """The residual (counts) of every training log, then the map's penalty rows."""
        return np.concatenate([*self._pieces(z), self.penalty @ z])

    def jac(self, z: np.ndarray) -> np.ndarray:
        """Forward differences, 1e-3 of each scaled value (backward at an upper bound); every
        column's replays in one :func:`simulate_many`."""
        pieces = self._pieces(z)
        f0 = np.concatenate(pieces)
        rows = np.cumsum([0, *map(len, pieces)])
        J = np.zeros((len(f0) + len(self.penalty), len(z)))
        J[len(f0) :] = self.penalty
        p = len(self.names)
        steps, jobs, owners = [], [], []  # each replay: (column, log)
        for i in range(len(z)):
            h = 1e-3 * max(1.0, abs(z[i]))
            if z[i] + h > self.upper[i]:
                h = -h
            zi = z.copy()
            zi[i] += h
            steps.append(h)
            if i < p:  # a model parameter: every log moves
                q, offsets = self.params(zi), self.offsets(zi)
                for j, log in enumerate(self.logs):
                    jobs.append((log, q, offsets[j]))
                    owners.append((i, j))
            else:  # log j's start: only log j moves
                j = (i - p) // 2
                jobs.append((self.logs[j], self.params(z), self.offsets(zi)[j]))
                owners.append((i, j))
        for (i, j), replay in zip(owners, simulate_many(jobs)):
            piece = _residual_of(self.logs[j], replay)
            J[rows[j] : rows[j + 1], i] = (piece - pieces[j]) / steps[i]
        return J

    def solve(self):
        return least_squares(
            self.fun,
            self.z0,
            jac=self.jac,
            bounds=(self.lower, self.upper),
            max_nfev=60,
            ftol=1e-6,
            xtol=1e-6,
        )


def _value(params: Params, name: str) -> float:
    """A parameter's value; for ``field[k]``, knot k of a list parameter (0 past its end)."""
    field_name, bracket, index = name.partition("[")
    if not bracket:
        return float(getattr(params, name))
    knots, k = getattr(params, field_name), int(index.rstrip("]"))
    return float(knots[k]) if k < len(knots) else 0.0


def robust_start(
    logs: Sequence[RigLog], params: Params, names: Sequence[str], start: dict[str, float]
) -> dict[str, float]:
    """The start for ``names``: ``start`` (the linear stage's values), and for each term it
    sees poorly or not at all (STARTS) the value, its own or a coarse one, whose twin fits
    ``logs`` best, one term at a time. A dead band keeps the total friction: F_c + C1 band
    stays the linear F_c."""
    chosen = {n: start[n] for n in names if n in start}
    total = start["cart_friction"]
    for name in names:
        if name not in STARTS:
            continue
        best = None
        for value in ((start[name],) if name in start else ()) + STARTS[name]:
            trial = {**chosen, name: value}
            if name == "drive_deadband":
                trial["cart_friction"] = max(total - trial["motor_gain"] * value, 0.0)
            cost = float(np.sum(residual(logs, assign(params, trial)) ** 2))
            if best is None or cost < best[0]:
                best = (cost, trial)
        chosen = best[1]
    return chosen


#: Fit ranges narrower than the parameters' own: a Stribeck velocity below 1 mm/s would put
#: the static level only on a cart at exact rest, where the fit cannot see it.
FIT_RANGES: dict[str, tuple[float, float]] = {"stribeck_velocity": (1e-3, 0.5)}


def fit_bounds(names: Sequence[str], params: Params | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) for each parameter: its allowed range in controller/params.py (just
    above 0 where 0 is not allowed; a bound that names a parameter, at its value in
    ``params``, by default the defaults), or FIT_RANGES."""
    fields = param_fields()
    lower, upper = [], []
    for name in names:
        meta = fields[name.partition("[")[0]].metadata
        lo = meta["lo"] if meta["lo"] is not None else -np.inf
        lo = lo + 1e-6 if meta["lo_open"] else lo
        hi = upper_bound(meta, params)
        hi = hi if hi is not None else np.inf
        lo, hi = FIT_RANGES.get(name, (lo, hi))
        lower.append(lo)
        upper.append(hi)
    return np.array(lower, float), np.array(upper, float)


def _uncertainty(result, problem: _Problem) -> tuple[np.ndarray, np.ndarray]:
    """The 95 % half-widths and the correlations of the model parameters of a solved
    ``problem`` (the start offsets are in the Jacobian, and out of the result): from
    :func:`sandwich_covariance`."""
    p = len(problem.names)
    unscale = np.concatenate([1.0 / problem.scale, np.ones(len(result.x) - p)])
    J = result.jac * unscale  # d residual / d parameter (physical units; offsets in counts)
    samples = [len(log.t) - log.score_from for log in problem.logs]
    cov = sandwich_covariance(J, problem.data_rows(result.fun), samples)[:p, :p]
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    return 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0)), cov / np.outer(d, d)


def _unidentified(names, values: dict[str, float], half: np.ndarray, corr: np.ndarray) -> list:
    """What the logs did not identify: an interval wider than its value, a value at the end
    of its fit range (0 at a bound of 0 says "none of it"), a correlation past 0.99."""
    out = [
        f"{name} (interval wider than its value)"
        for name, h in zip(names, half)
        if h > max(abs(values[name]), 1e-9) and "[" not in name  # a knot's level may be 0
    ]
    lower, upper = fit_bounds(names)
    for name, lo, hi in zip(names, lower, upper):
        value = values[name]
        if (lo > 0 and np.isclose(value, lo, rtol=1e-3)) or np.isclose(value, hi, rtol=1e-3):
            out.append(f"{name} (at the end of its fit range, {value:.4g})")
    for i, j in zip(*np.triu_indices(len(names), 1)):
        if abs(corr[i, j]) > 0.99:
            out.append(f"{names[i]} and {names[j]} (correlation {corr[i, j]:+.3f})")
    return out


def _latency_spread(tried: dict, best: int, inside: Sequence[int]) -> np.ndarray:
    """How far the model parameters move over the latency's own uncertainty: the largest
    change from the best fit to a fit at a latency inside its interval, and at least the change
    to a neighbouring step (the rig's delay lies between grid steps, and varies from command to
    command by as much: the MCU acts on a command at its next tick). Each entry is added in
    quadrature to the interval at the best latency, which holds the latency fixed. On a slow
    MCU's logs (10.25 ms, between grid steps; chirp, pulses, chirp; Stribeck) that interval
    alone held the truth in 4-8 of 14 seeded repeats; with this, C1, C2 and F_c in 20 of 20,
    F_s in 16 and v_s in 19."""

    def values(j: int) -> np.ndarray:
        result, problem = tried[j]
        return problem.values(result.x)

    at_best = values(best)
    spread = np.zeros_like(at_best)
    for j in {*inside, best - 1, best + 1} & tried.keys():
        spread = np.maximum(spread, np.abs(values(j) - at_best))
    return spread


def fit(
    train: Sequence[RigLog],
    validation: Sequence[RigLog],
    params: Params,
    structure: str = "coulomb",
    rod: bool = False,
) -> Fit:
    """Fit ``structure`` (and with ``rod`` the rod's mass and length) on ``train``, score it on
    ``validation``; the latency from the scan. Each log's start offset (within a count of its
    first reading) is fitted with it, for the training logs jointly with the parameters, for
    the validation logs with the parameters held."""
    names = STRUCTURES[structure] + (ROD if rod else ())
    start, latency0 = linear_start(train, params)
    if MAP in names:  # the rack's level is its knots: one-level friction is off
        knots = len(params.rack_friction_map) or RACK_KNOTS
        i = names.index(MAP)
        names = names[:i] + tuple(f"{MAP}[{k}]" for k in range(knots)) + names[i + 1 :]
        params = params.replace(cart_friction=0.0, stribeck_friction=0.0)
        start.update(map_start(train, params, latency0, knots))
    start = robust_start(train, params.replace(latency=latency0), names, start)
    step = params.physics_timestep
    grid = params.steps_per_period

    def at(steps: int, near=None):
        """The fit at ``steps`` of latency, started from the linear start, or from ``near``
        (a neighbouring latency's fit: it converges in a few iterations)."""
        base = params.replace(latency=steps * step)
        if near is None:
            x0 = np.array([start.get(n, _value(base, n)) for n in names], float)
            problem = _Problem(train, base, names, x0)
        else:
            result, other = near
            x0 = other.values(result.x)
            problem = _Problem(train, base, names, x0, other.offsets(result.x))
        return problem.solve(), problem

    # The latency: fit at the linear start's (biased by a step or more: finite differences
    # smear the timing, and static friction shifts it), then scan the whole physics-step grid
    # with that fit's values held (one replay a latency), fit at the best, and walk the grid
    # from there toward less residual.
    tried = {}
    k = round(latency0 / step)
    tried[k] = at(k)
    result, problem = tried[k]
    held, offsets = problem.params(result.x), problem.offsets(result.x)
    jobs = [
        (log, held.replace(latency=j * step), o)
        for j in range(grid + 1)
        for log, o in zip(train, offsets)
    ]
    costs = [
        float(np.sum(_residual_of(job[0], r) ** 2)) for job, r in zip(jobs, simulate_many(jobs))
    ]
    scan = np.sum(np.reshape(costs, (grid + 1, len(train))), axis=1)
    if int(np.argmin(scan)) != k:
        near, k = tried[k], int(np.argmin(scan))
        tried[k] = at(k, near=near)
    for direction in (-1, 1):
        j = k + direction
        while 0 <= j <= grid:
            if j not in tried:
                tried[j] = at(j, near=tried[j - direction])
            if tried[j][0].cost >= tried[j - direction][0].cost:
                break
            j += direction
    best = min(tried, key=lambda j: tried[j][0].cost)
    result, problem = tried[best]
    # The latency's interval, from the profile of the cost over the grid (each latency fitted
    # anew): the latencies whose cost is within chi2(1, 95 %) = 3.84 variances of the least.
    # The walk goes on while a neighbour is inside, so both ends of the interval are seen.
    data = problem.data_rows(result.fun)
    variance = float(np.sum(data**2)) / max(len(data) - len(result.x), 1)
    inside = lambda j: 2 * (tried[j][0].cost - result.cost) <= 3.84 * variance  # noqa: E731
    misfitting = np.sqrt(np.mean(data**2)) > MISFIT_FLOORS * QUANTISATION_FLOOR
    for direction in () if misfitting else (-1, 1):  # a misfit's profile says nothing
        j = best + direction
        while 0 <= j <= grid and (j not in tried or inside(j)):
            if j not in tried:
                tried[j] = at(j, near=tried[j - direction])
                if not inside(j):
                    break
            j += direction
    # The rig's delay lies between grid steps (and varies by a tick from command to command),
    # and such a delay may fit best at either neighbouring step: the interval reaches a whole
    # step past the last latency inside. (Half a step left out a slow MCU's 10.3 ms when its
    # logs fit best at 11 ms: tests/test_commissioning.py.)
    steps_in = [j for j in tried if inside(j)]
    latency_half = (max(best - min(steps_in), max(steps_in) - best) + 1) * step
    if misfitting:  # the whole grid
        latency_half = (max(best, grid - best) + 0.5) * step
    values = dict(zip(names, problem.values(result.x).tolist()))
    values["latency"] = problem.base.latency
    fitted = problem.params(result.x)
    half, corr = _uncertainty(result, problem)
    half = np.hypot(half, _latency_spread(tried, best, steps_in))
    unidentified = _unidentified(names, values, half, corr)
    if best in (0, grid) and grid > 0:  # the least cost on an end: the truth may lie past it
        unidentified.append(
            f"latency (at the end of its grid, {values['latency'] * 1e3:g} ms: the rig's delay "
            "may lie beyond it)"
        )
    train_rms = float(np.sqrt(np.mean(data**2)))
    if validation:
        val = residual(validation, fitted, fit_offsets(validation, fitted))
    else:
        val = data
    return Fit(
        structure,
        names,
        values,
        {**dict(zip(names, half.tolist())), "latency": latency_half},
        corr,
        train_rms,
        float(np.sqrt(np.mean(val**2))),
        tuple(log.name for log in train),
        unidentified,
    )


def fit_menu(
    train: Sequence[RigLog],
    validation: Sequence[RigLog],
    params: Params,
    on_escalate=None,
    structures: Sequence[str] = DEFAULT_STRUCTURES,
) -> list[Fit]:
    """The fits commissioning makes: the plain ``coulomb`` structure, and when it leaves more
    than the misfit gate (twin.fit_report.misfit), the other ``structures`` too (by default
    DEFAULT_STRUCTURES; ``on_escalate(coulomb_fit)`` is called first, to say so). Choose with
    twin.fit_report.choose; a best fit still past the gate is not this rig's twin."""
    fits = [fit(train, validation, params, "coulomb")]
    if misfit(fits[0]):
        if on_escalate is not None:
            on_escalate(fits[0])
        fits += [fit(train, validation, params, s) for s in structures if s != "coulomb"]
    return fits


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
