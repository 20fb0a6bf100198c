"""The fit's 95 % intervals (twin.fitting.intervals.sandwich_covariance) on problems whose truth is
known: a linear fit with white and with strongly correlated errors, many times over, and a
long-run variance against its closed form."""

from __future__ import annotations

import numpy as np
import pytest

from twin.fitting.intervals import andrews_bandwidth, bartlett_long_run, sandwich_covariance


def _ar1(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    """An AR(1) series of unit innovations, started from its stationary law."""
    e = rng.normal(size=n)
    x = np.empty(n)
    x[0] = e[0] / np.sqrt(1 - rho**2)
    for t in range(1, n):
        x[t] = rho * x[t - 1] + e[t]
    return x


def test_the_long_run_variance_of_an_ar1_series_is_its_closed_form():
    """sigma^2 / (1 - rho)^2 for unit innovations: 25 at rho 0.8, 1 for white noise."""
    rng = np.random.default_rng(0)
    for rho, closed in ((0.0, 1.0), (0.8, 25.0)):
        x = _ar1(rng, 200_000, rho)
        lags = andrews_bandwidth(x)
        got = bartlett_long_run(x[:, None], lags)[0, 0] / len(x)
        assert got == pytest.approx(closed, rel=0.1), (rho, lags)


def _coverage(rho: float, sandwich: bool, reps: int = 300) -> float:
    """The share of ``reps`` linear fits (two logs of 300 samples, cart and rod rows, 2
    slopes and an offset per log's rows) whose 95 % interval of the first slope holds it."""
    rng = np.random.default_rng(1)
    n = 300
    t = np.linspace(0.0, 6.0, n)
    inside = 0
    for _ in range(reps):
        rows, y = [], []
        for log in range(2):
            for series in range(2):  # cart, rod: a regressor each, and a constant
                a = np.sin((1.3 + 0.4 * series + 0.2 * log) * t * (1 + t / 6))
                b = np.cos((0.7 + 0.3 * series) * t)
                row = np.zeros((n, 2 + 4))
                row[:, 0], row[:, 1], row[:, 2 + 2 * log + series] = a, b, 1.0
                rows.append(row)
                y.append(0.5 * a - 0.2 * b + _ar1(rng, n, rho))
        J, y = np.vstack(rows), np.concatenate(y)
        beta, *_ = np.linalg.lstsq(J, y, rcond=None)
        r = J @ beta - y  # residual rows, as the fit's
        if sandwich:
            var = sandwich_covariance(J, r, [n, n])[0, 0]
        else:  # the textbook sigma^2 (J^T J)^-1
            var = (r @ r / (len(r) - J.shape[1])) * np.linalg.inv(J.T @ J)[0, 0]
        inside += abs(beta[0] - 0.5) <= 1.96 * np.sqrt(var)
    return inside / reps


def test_on_white_errors_the_interval_is_the_textbook_one_and_holds_95_percent():
    assert 0.91 <= _coverage(0.0, sandwich=True) <= 0.98
    assert 0.91 <= _coverage(0.0, sandwich=False) <= 0.98


def test_on_correlated_errors_the_interval_still_holds_the_truth():
    """Errors correlated as a jittered rig's replay (first autocorrelation 0.9): the textbook
    interval holds the truth in 36 % of these fits; the sandwich in 85 % (Bartlett's kernel on
    300 samples still falls a little short of 95 %)."""
    assert _coverage(0.9, sandwich=False) < 0.6
    assert _coverage(0.9, sandwich=True) >= 0.8
