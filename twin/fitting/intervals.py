"""The 95 % intervals of a fit whose residuals are correlated in time (twin.fitting.identify's): the
sandwich covariance with a Newey-West long-run covariance of the scores, and Andrews'
bandwidth for it. Pure numpy; tests/test_intervals.py holds them to closed forms and to their
coverage on problems whose truth is known."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: The longest lag (samples) of the long-run covariance, as a share of a log's samples.
MAX_BANDWIDTH_SHARE = 0.5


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


def sandwich_covariance(J: np.ndarray, data: np.ndarray, samples: Sequence[int]) -> np.ndarray:
    """The covariance of a least-squares fit whose residual rows ``data`` (counts) are, log
    after log, ``n`` cart rows then ``n`` rod rows for each ``n`` of ``samples``, with the
    Jacobian ``J`` (rows: those rows, then any penalty rows; columns: the fitted values).

    A replay's error is not white: timing jitter or a law the model lacks leaves residuals
    that stay correlated for a second or more, and the textbook covariance sigma^2 (J^T J)^-1,
    which counts every sample as independent, was 4-40x too narrow on such logs. So it is the
    sandwich (J^T J)^-1 Omega (J^T J)^-1, with Omega the long-run covariance (Newey-West,
    Andrews' bandwidth) of each log's scores J_t r_t (a sample's cart and rod rows summed),
    summed over the logs (independent runs). On white residuals it is the textbook one."""
    # (J^T J)^-1 from the SVD, keeping the small singular values: a direction the logs do not
    # see gets a huge variance (a pseudo-inverse would give it none)
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    sv = np.maximum(sv, 1e-12 * max(sv.max(), 1e-300))
    bread = (vt.T / sv**2) @ vt
    omega = np.zeros((J.shape[1], J.shape[1]))
    start = 0
    for n in samples:
        cart, rod = slice(start, start + n), slice(start + n, start + 2 * n)
        h = J[cart] * data[cart, None] + J[rod] * data[rod, None]
        lags = max(andrews_bandwidth(data[cart]), andrews_bandwidth(data[rod]))
        omega += bartlett_long_run(h, lags)
        start += 2 * n
    dof = max(len(data) - J.shape[1], 1) / max(len(data), 1)  # as sigma^2's n - k
    return bread @ omega @ bread / dof
