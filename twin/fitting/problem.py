"""Stage 2 of identification: the least-squares problem of one latency (the scaled parameters
and each training log's start), its starts and bounds, and what its solution leaves
unidentified."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from controller.params import Params, param_fields, upper_bound
from twin.fitting.fit_report import assign, split_name
from twin.fitting.logs import RigLog
from twin.fitting.residual import START_OFFSET, residual, residual_of, simulate_many
from twin.fitting.structures import MAP, MAP_SMOOTHING, STARTS
from twin.model import knots_read, shifts_alike
from twin.fitting.intervals import JACKKNIFE_LOGS, log_jackknife, sandwich


class Problem:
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
        self._cache: tuple[bytes, list[np.ndarray], list] | None = None
        #: the column of each map knot: its knot
        self._knots = {
            i: knot
            for i, (field_name, knot) in enumerate(map(split_name, self.names))
            if field_name == MAP and knot is not None
        }
        self.penalty = self._penalty_matrix()

    def values(self, z: np.ndarray) -> np.ndarray:
        """The fitted values of ``z`` in their own units (the start offsets left out)."""
        return z[: len(self.names)] * self.scale[: len(self.names)]

    def params(self, z: np.ndarray) -> Params:
        return assign(self.base, dict(zip(self.names, self.values(z).tolist())))

    def _penalty_matrix(self) -> np.ndarray:
        """Rows (per scaled value) of the map's regularisation: MAP_SMOOTHING times each
        difference of neighbouring knots; none without a map."""
        knots = sorted(self._knots)
        out = np.zeros((max(len(knots) - 1, 0), len(self.z0)))
        for row, (a, b) in enumerate(zip(knots, knots[1:])):
            out[row, a] = -MAP_SMOOTHING * self.scale[a]
            out[row, b] = MAP_SMOOTHING * self.scale[b]
        return out

    def offsets(self, z: np.ndarray) -> list[tuple[float, float]]:
        rest = z[len(self.names) :]
        return [(float(rest[2 * j]), float(rest[2 * j + 1])) for j in range(len(self.logs))]

    def _pieces(self, z: np.ndarray) -> list[np.ndarray]:
        return self._replays(z)[0]

    def _replays(self, z: np.ndarray) -> tuple[list[np.ndarray], list]:
        """Each training log's residual at ``z``, and its replay's travel (m; the cart's
        least and most position over its physics steps), kept for the last ``z``."""
        key = z.tobytes()
        if self._cache is None or self._cache[0] != key:
            q, offsets = self.params(z), self.offsets(z)
            replays, travels = simulate_many(
                [(g, q, o) for g, o in zip(self.logs, offsets)], travel=True
            )
            pieces = [residual_of(g, r) for g, r in zip(self.logs, replays)]
            self._cache = (key, pieces, travels)
        return self._cache[1], self._cache[2]

    def data_rows(self, fun: np.ndarray) -> np.ndarray:
        """The logs' rows (counts) of a residual :meth:`fun` gave, without the penalty rows."""
        return fun[: len(fun) - len(self.penalty)]

    def fun(self, z: np.ndarray) -> np.ndarray:
        """The residual (counts) of every training log, then the map's penalty rows."""
        return np.concatenate([*self._pieces(z), self.penalty @ z])

    def jac(self, z: np.ndarray) -> np.ndarray:
        """Forward differences, 1e-3 of each scaled value (backward at an upper bound); every
        column's replays in one :func:`simulate_many`. A rack map's knot that a log's replay
        never read (twin.model.knots_read of its travel) leaves that log's replay as it is, to
        the bit: its rows of that column are 0, and it is not replayed. Where a log's replay
        moved alike shifted along the rail (twin.model.shifts_alike: no map, clear of the
        stops), its cart start's column is 1 on its cart rows and 0 on its rod's, as its
        replay would give but for rounding, and it is not replayed either. (The replayed
        column is within 2e-9 of it on the logs of the tests and an outside review's sweep;
        on a rod that spins chaotically, 24 V chirps of a 0.1 m rod, the replay amplifies
        its rounding to 1.3e-5, the size of the noise of every replayed column there.)"""
        pieces, travels = self._replays(z)
        f0 = np.concatenate(pieces)
        rows = np.cumsum([0, *map(len, pieces)])
        J = np.zeros((len(f0) + len(self.penalty), len(z)))
        J[len(f0) :] = self.penalty
        p = len(self.names)
        at_z = self.params(z)
        steps, jobs, owners = [], [], []  # each replay: (column, log)
        for i in range(len(z)):
            h = 1e-3 * max(1.0, abs(z[i]))
            if z[i] + h > self.upper[i]:
                h = -h
            zi = z.copy()
            zi[i] += h
            steps.append(h)
            if i < p:  # a model parameter: every log it can move
                q, offsets = self.params(zi), self.offsets(zi)
                for j, log in enumerate(self.logs):
                    if i in self._knots and self._knots[i] not in knots_read(at_z, *travels[j]):
                        continue
                    jobs.append((log, q, offsets[j]))
                    owners.append((i, j))
            else:  # log j's start: only log j moves
                j = (i - p) // 2
                if (i - p) % 2 == 0 and shifts_alike(at_z, *travels[j], h * at_z.x_resolution):
                    half = (rows[j + 1] - rows[j]) // 2  # the log's cart rows, then its rod's
                    J[rows[j] : rows[j] + half, i] = 1.0  # counts per count of its start
                    continue
                jobs.append((self.logs[j], at_z, self.offsets(zi)[j]))
                owners.append((i, j))
        for (i, j), replay in zip(owners, simulate_many(jobs)):
            piece = residual_of(self.logs[j], replay)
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


def value_of(params: Params, name: str) -> float:
    """A parameter's value; for ``field[k]``, knot k of a list parameter (0 past its end)."""
    field_name, k = split_name(name)
    if k is None:
        return float(getattr(params, name))
    knots = getattr(params, field_name)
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
        meta = fields[split_name(name)[0]].metadata
        lo = meta["lo"] if meta["lo"] is not None else -np.inf
        lo = lo + 1e-6 if meta["lo_open"] else lo
        hi = upper_bound(meta, params)
        hi = hi if hi is not None else np.inf
        lo, hi = FIT_RANGES.get(name, (lo, hi))
        lower.append(lo)
        upper.append(hi)
    return np.array(lower, float), np.array(upper, float)


def uncertainty(result, problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """The 95 % half-widths and the correlations of the model parameters of a solved
    ``problem`` (the start offsets are in the Jacobian, and out of the result). Each half-width
    is the wider of two (twin.fitting.intervals): the sandwich's, with its fixed-b critical
    value, which sees how the residuals are correlated within each log; and, from
    JACKKNIFE_LOGS training logs on, the delete-one-log jackknife's, with Student's t of one
    degree of freedom fewer than the logs, which sees how far one log's fit differs from the
    next. The correlations are the sandwich's."""
    p = len(problem.names)
    unscale = np.concatenate([1.0 / problem.scale, np.ones(len(result.x) - p)])
    J = result.jac * unscale  # d residual / d parameter (physical units; offsets in counts)
    samples = [len(log.t) - log.score_from for log in problem.logs]
    data = problem.data_rows(result.fun)
    cov, critical = sandwich(J, data, samples)
    cov, critical = cov[:p, :p], critical[:p]
    half = critical * np.sqrt(np.maximum(np.diag(cov), 0.0))
    if len(samples) >= JACKKNIFE_LOGS:
        variance, t = log_jackknife(J, result.fun, samples, p)
        half = np.fmax(half, t * np.sqrt(variance))  # NaN: a value one log alone sees
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    return half, cov / np.outer(d, d)


def unidentified(names, values: dict[str, float], half: np.ndarray, corr: np.ndarray) -> list:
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
