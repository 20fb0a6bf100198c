"""The 95 % intervals of a fit whose residuals are correlated in time (twin.fitting.identify's): the
sandwich covariance with a Newey-West long-run covariance of the scores, twice Andrews'
bandwidth for it, and the fixed-b critical value of Kiefer and Vogelsang (2005) in place of
1.96; and the delete-one-log jackknife, which sees what varies from log to log and not within
one. Numpy and scipy's t law; tests/test_intervals.py holds them to closed forms, to a Monte
Carlo of the fixed-b law, to exact refits, and to their coverage on problems whose truth is
known."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats

#: The longest lag (samples) of the long-run covariance, as a share of a log's samples.
MAX_BANDWIDTH_SHARE = 0.5
#: The lag of the long-run covariance, in Andrews' (1991) bandwidths. His is the lag of least
#: mean square error, and on strongly correlated residuals its Bartlett weights leave the
#: variance biased low (on AR(1) errors of autocorrelation 0.9, 300 samples, by about a
#: quarter); twice his lag, with the fixed-b critical value that a longer lag needs, held a
#: slope's truth in 90-95 % of fits where his lag and 1.96 held it in 83-87 %
#: (tests/test_intervals.py).
BANDWIDTH_FACTOR = 2.0
#: The fewest training logs whose delete-one jackknife widens an interval (log_jackknife). Of
#: two, each left out leaves one log's fit, and Student's t of one degree of freedom is 12.7:
#: on three 6 s logs of a slow MCU (two training), one seed's C2 came out +-152 %.
JACKKNIFE_LOGS = 3


def bartlett_long_run(h: np.ndarray, lags: int) -> np.ndarray:
    """The Newey-West long-run covariance of the rows of ``h`` (T samples, k columns): the sum
    of the autocovariances to ``lags``, weighted by Bartlett's 1 - l/(lags + 1) (positive
    semi-definite by construction). Not centred: a fit's scores sum to zero anyway."""
    out = h.T @ h
    for lag in range(1, lags + 1):
        gamma = h[lag:].T @ h[:-lag]
        out += (1.0 - lag / (lags + 1.0)) * (gamma + gamma.T)
    return out


def andrews_bandwidth(r: np.ndarray) -> int:
    """Andrews' (1991) rule for the Bartlett kernel, with his AR(1) plug-in: the lag of the
    long-run covariance for a series whose first autocorrelation is that of ``r``'s
    (clipped to 0.97, and the lag to MAX_BANDWIDTH_SHARE of the series)."""
    n = len(r)
    if n < 3 or not np.any(r):
        return 0
    rho = float(np.clip(np.sum(r[1:] * r[:-1]) / np.sum(r * r), 0.0, 0.97))
    alpha = 4 * rho**2 / ((1 - rho) ** 2 * (1 + rho) ** 2)
    return int(min(1.1447 * (alpha * n) ** (1 / 3), MAX_BANDWIDTH_SHARE * n))


def fixed_b_critical(b: float | np.ndarray) -> float | np.ndarray:
    """The two-sided 95 % critical value of a t statistic whose variance is a Bartlett
    long-run variance of bandwidth share ``b`` = (lag + 1) / samples, under the fixed-b
    asymptotics of Kiefer and Vogelsang (2005): their cubic fit 1.96 + 2.9694 b + 0.4160 b^2
    - 0.5324 b^3 (1.96 at b = 0, 2.57 at 0.2, 3.49 at 0.5). The long-run variance estimated
    from a finite series is itself random, the more so the longer its lag: 1.96 treats it as
    exact."""
    b = np.clip(b, 0.0, 1.0)
    return 1.96 + 2.9694 * b + 0.4160 * b**2 - 0.5324 * b**3


def _bread(J: np.ndarray) -> np.ndarray:
    """(J^T J)^-1 from the SVD, keeping the small singular values: a direction the logs do
    not see gets a huge variance (a pseudo-inverse would give it none)."""
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    sv = np.maximum(sv, 1e-12 * max(sv.max(), 1e-300))
    return (vt.T / sv**2) @ vt


def _log_parts(J: np.ndarray, data: np.ndarray, samples: Sequence[int]):
    """Each log's long-run covariance of its scores (Newey-West, BANDWIDTH_FACTOR times
    Andrews' lag of its cart's or rod's residual, whichever is longer) and its bandwidth
    share (lag + 1) / samples."""
    start = 0
    for n in samples:
        cart, rod = slice(start, start + n), slice(start + n, start + 2 * n)
        h = J[cart] * data[cart, None] + J[rod] * data[rod, None]
        lags = max(andrews_bandwidth(data[cart]), andrews_bandwidth(data[rod]))
        lags = min(int(BANDWIDTH_FACTOR * lags), int(MAX_BANDWIDTH_SHARE * n))
        yield bartlett_long_run(h, lags), (lags + 1) / max(n, 1)
        start += 2 * n


def sandwich(
    J: np.ndarray, data: np.ndarray, samples: Sequence[int]
) -> tuple[np.ndarray, np.ndarray]:
    """The covariance of a least-squares fit whose residual rows ``data`` (counts) are, log
    after log, ``n`` cart rows then ``n`` rod rows for each ``n`` of ``samples``, with the
    Jacobian ``J`` (rows: those rows, then any penalty rows; columns: the fitted values); and
    each value's 95 % critical value (fixed_b_critical).

    A replay's error is not white: timing jitter or a law the model lacks leaves residuals
    that stay correlated for a second or more, and the textbook covariance sigma^2 (J^T J)^-1,
    which counts every sample as independent, was 4-40x too narrow on such logs. So it is the
    sandwich (J^T J)^-1 Omega (J^T J)^-1, with Omega the long-run covariance (Newey-West) of
    each log's scores J_t r_t (a sample's cart and rod rows summed), summed over the logs
    (independent runs). On white residuals it is the textbook one.

    The logs' long-run covariances are independent estimates, and a sum of them is less random
    than one: a value's critical value is fixed_b_critical of sum_k w_k^2 b_k, with b_k log k's
    bandwidth share and w_k its share of the value's variance (for Bartlett's kernel the
    estimate's variance grows as b; one log gives its own b, K equal logs b / K)."""
    bread = _bread(J)
    dof = max(len(data) - J.shape[1], 1) / max(len(data), 1)  # as sigma^2's n - k
    parts = list(_log_parts(J, data, samples))
    total = sum((omega for omega, _ in parts), np.zeros_like(bread))
    shares = np.array([b for _, b in parts])
    variances = np.array([np.diag(bread @ omega @ bread) for omega, _ in parts])
    w = variances.reshape(len(parts), len(bread)) / np.maximum(variances.sum(axis=0), 1e-300)
    return bread @ total @ bread / dof, fixed_b_critical(shares @ w**2)


def log_jackknife(
    J: np.ndarray, fun: np.ndarray, samples: Sequence[int], shared: int
) -> tuple[np.ndarray, float]:
    """The delete-one-log jackknife of the first ``shared`` columns of ``J`` (the values every
    log sees; the rest are the logs' own, an equal number each, log after log), with ``fun``
    the fit's whole residual: rows as in :func:`sandwich`, then any penalty rows, which every
    fit keeps. Returns each value's variance (G - 1) / G sum_k (theta_(k) - mean)^2 over the G
    logs, and the 95 % point of Student's t with G - 1 degrees of freedom; NaN for fewer than
    2 logs.

    theta_(k), the fit without log k, is one Gauss-Newton step from where the fit of them all
    stopped: -(J_-k^T J_-k)^-1 J_-k^T f_-k over the rows and columns left (log k's own go with
    it). For a linear fit it is the refit exactly, wherever the fit stopped; on a slow MCU's six
    emulator logs it was within 0.24 % of refitting each. It is the unconstrained jackknife: a
    value or a start on its bound is not held there. A value that a left-out fit no longer sees
    (its column is 0 without log k) has no jackknife variance (NaN): the spread of the others'
    fits cannot say how well one log pins it down, and its column is left out of the step.
    The logs count alike: of one long log and two short ones, it overstates the variance.

    The sandwich sees only how the residuals are correlated within each log. What each log
    shares and the next does not (where a command falls between the MCU's ticks, a log's own
    excitation) moves a whole log's fit, and only the spread between the logs' fits sees it:
    on those six logs, the sandwich's interval of the Stribeck velocity held the truth in 16 of
    20 seeded repeats."""
    count = len(samples)
    if count < 2:
        return np.full(shared, np.nan), np.nan
    own = (J.shape[1] - shared) // count
    bounds = np.cumsum([0, *(2 * n for n in samples)])
    rows = np.arange(len(J))
    scale = np.linalg.norm(J, axis=0)
    steps = np.full((count, shared), np.nan)
    for k in range(count):
        kept = (rows < bounds[k]) | (rows >= bounds[k + 1])
        cols = np.array(
            [c for c in range(J.shape[1]) if not shared + own * k <= c < shared + own * (k + 1)]
        )
        Jk = J[kept][:, cols]
        seen = np.linalg.norm(Jk, axis=0) > 1e-9 * np.maximum(scale[cols], 1e-300)
        step = -_bread(Jk[:, seen]) @ (Jk[:, seen].T @ fun[kept])
        shared_cols = cols[seen] < shared
        steps[k, cols[seen][shared_cols]] = step[shared_cols]
    variance = (count - 1) / count * np.sum((steps - steps.mean(axis=0)) ** 2, axis=0)
    return variance, float(stats.t.ppf(0.975, count - 1))
