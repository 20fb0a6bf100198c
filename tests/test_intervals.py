"""The fit's 95 % intervals (twin.fitting.intervals.sandwich) on problems whose truth is known: a
linear fit with white and with strongly correlated errors, many times over, over one to three
logs; a long-run variance against its closed form; the fixed-b critical values against a
Monte Carlo of their law; the delete-one-log jackknife against exact refits, and on logs that
each move the fit their own way."""

from __future__ import annotations

import numpy as np
import pytest

from twin.fitting import intervals
from twin.fitting.intervals import (
    andrews_bandwidth,
    bartlett_long_run,
    fixed_b_critical,
    log_jackknife,
    sandwich,
)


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


def test_the_fixed_b_critical_values_are_the_quantiles_of_a_monte_carlo_of_their_law():
    """The 95 % point of |t| for the mean of white noise, its variance a Bartlett long-run
    variance of lag b T - 1 (written here from the FFT's autocovariances, not
    bartlett_long_run), over 20000 series of 400: within 3 % of the cubic at each b."""
    rng = np.random.default_rng(0)
    n, reps = 400, 20_000
    x = rng.normal(size=(reps, n))
    mean = x.mean(axis=1)
    f = np.fft.rfft(x - mean[:, None], n=2 * n)
    autocov = np.fft.irfft(f * np.conj(f), n=2 * n)[:, :n] / n
    for b in (0.05, 0.2, 0.5):
        lag = round(b * n) - 1
        w = np.clip(1.0 - np.arange(n) / (lag + 1), 0.0, None) * np.where(np.arange(n), 2, 1)
        t = np.sqrt(n) * mean / np.sqrt(autocov @ w)
        assert np.quantile(np.abs(t), 0.95) == pytest.approx(fixed_b_critical(b), rel=0.03), b
    assert fixed_b_critical(0.0) == 1.96


def _coverage(rho: float, how: str, logs: int = 2, reps: int = 300) -> float:
    """The share of ``reps`` linear fits (``logs`` logs of 300 samples, cart and rod rows, 2
    slopes and an offset per log's rows) whose 95 % interval of the first slope holds it.
    ``how``: "textbook" (sigma^2 (J^T J)^-1 and 1.96), "andrews" (the sandwich at Andrews' lag
    and 1.96, as before the fixed-b values), "fit" (twin.fitting.intervals.sandwich)."""
    rng = np.random.default_rng(1)
    n = 300
    t = np.linspace(0.0, 6.0, n)
    inside = 0
    for _ in range(reps):
        rows, y = [], []
        for log in range(logs):
            for series in range(2):  # cart, rod: a regressor each, and a constant
                a = np.sin((1.3 + 0.4 * series + 0.2 * log) * t * (1 + t / 6))
                b = np.cos((0.7 + 0.3 * series) * t)
                row = np.zeros((n, 2 + 2 * logs))
                row[:, 0], row[:, 1], row[:, 2 + 2 * log + series] = a, b, 1.0
                rows.append(row)
                y.append(0.5 * a - 0.2 * b + _ar1(rng, n, rho))
        J, y = np.vstack(rows), np.concatenate(y)
        beta, *_ = np.linalg.lstsq(J, y, rcond=None)
        r = J @ beta - y  # residual rows, as the fit's
        if how == "textbook":
            half = 1.96 * np.sqrt((r @ r / (len(r) - J.shape[1])) * np.linalg.inv(J.T @ J)[0, 0])
        else:
            cov, critical = sandwich(J, r, [n] * logs)
            half = (critical[0] if how == "fit" else 1.96) * np.sqrt(cov[0, 0])
        inside += abs(beta[0] - 0.5) <= half
    return inside / reps


def test_on_white_errors_the_interval_is_the_textbook_one_and_holds_95_percent():
    assert 0.91 <= _coverage(0.0, "fit") <= 0.98
    assert 0.91 <= _coverage(0.0, "textbook") <= 0.98


@pytest.mark.parametrize("logs", [1, 3])
def test_on_correlated_errors_the_interval_still_holds_the_truth(logs, monkeypatch):
    """Errors correlated as a jittered rig's replay (first autocorrelation 0.9): the textbook
    interval holds the truth in 36 % of these fits (two logs). The sandwich at Andrews' lag
    with 1.96 held it in 84 % (one log), 85 % (two) and 87 % (three): its Bartlett weights
    leave the variance low, and 1.96 takes the estimated variance for exact. At twice his lag
    with the fixed-b critical values: 90 %, 92 % and 92 %."""
    if logs == 1:
        assert _coverage(0.9, "textbook", 2) < 0.6
    fit = _coverage(0.9, "fit", logs)
    assert 0.89 <= fit <= 0.98
    monkeypatch.setattr(intervals, "BANDWIDTH_FACTOR", 1.0)
    assert _coverage(0.9, "andrews", logs) < fit - 0.02


def _logs_of_their_own(rng: np.random.Generator, logs: int, spread: float, n: int = 300):
    """A linear fit as _coverage's (2 slopes, an offset per log's cart and rod rows), over
    ``logs`` logs whose first slope is 0.5 plus a log's own N(0, spread^2) (what a log shares
    and the next does not), with white errors: (J, residual rows, slopes)."""
    t = np.linspace(0.0, 6.0, n)
    rows, y = [], []
    for log in range(logs):
        own = rng.normal(0.0, spread)
        for series in range(2):
            a = np.sin((1.3 + 0.4 * series + 0.2 * log) * t * (1 + t / 6))
            b = np.cos((0.7 + 0.3 * series) * t)
            row = np.zeros((n, 2 + 2 * logs))
            row[:, 0], row[:, 1], row[:, 2 + 2 * log + series] = a, b, 1.0
            rows.append(row)
            y.append((0.5 + own) * a - 0.2 * b + rng.normal(size=n))
    J, y = np.vstack(rows), np.concatenate(y)
    beta, *_ = np.linalg.lstsq(J, y, rcond=None)
    return J, J @ beta - y, beta


def _refits(J, y, n, logs, shared):
    """Each log of ``n`` rows left out (its 2 offsets with it) and the rest refitted by lstsq,
    rows past the logs' (penalty rows) kept: the shared values of each refit."""
    out = []
    for k in range(logs):
        rows = np.r_[0 : k * n, (k + 1) * n : len(y)]
        own = (shared + 2 * k, shared + 2 * k + 1)
        cols = [c for c in range(J.shape[1]) if c not in own]
        out.append(np.linalg.lstsq(J[np.ix_(rows, cols)], y[rows], rcond=None)[0][:shared])
    return np.array(out)


def test_the_one_step_jackknife_of_a_linear_fit_is_its_refits():
    """Each log left out and the rest refitted by lstsq (its offsets gone with it; a penalty
    row on the first slope kept, as a rack map's smoothing): the jackknife's variance, from
    the exact fit and from a fit that stopped short of it, and Student's t with G - 1 degrees
    of freedom (3.182 for 4 logs)."""
    rng = np.random.default_rng(3)
    J, r, beta = _logs_of_their_own(rng, 4, 0.05)
    y = J @ beta - r
    J = np.vstack([J, np.eye(1, J.shape[1]) * 3.0])  # 3 (slope - 0) as a penalty row
    y = np.append(y, 0.0)
    beta = np.linalg.lstsq(J, y, rcond=None)[0]
    n = (len(y) - 1) // 4
    refits = _refits(J, y, n, 4, 2)
    closed = 3 / 4 * np.sum((refits - refits.mean(axis=0)) ** 2, axis=0)
    for stop in (beta, beta + rng.normal(0.0, 1e-2, len(beta))):
        variance, t = log_jackknife(J, J @ stop - y, [n // 2] * 4, 2)
        assert variance == pytest.approx(closed, rel=1e-9)
    assert t == pytest.approx(3.1824, abs=1e-4)
    assert np.isnan(log_jackknife(J[:n], J[:n] @ beta - y[:n], [n // 2], 2)[1])  # one log


def test_a_value_that_one_log_alone_sees_has_no_jackknife_variance_and_spoils_no_other():
    """A third value whose column is 0 but in log 0's rows: without log 0 no fit sees it. Its
    variance is NaN (the sandwich's interval stands), and the other two values' variance is
    that of refits without it (a near-singular solve had spread rounding into them)."""
    rng = np.random.default_rng(5)
    J, r, beta = _logs_of_their_own(rng, 4, 0.05)
    y = J @ beta - r
    n = len(y) // 4
    extra = np.zeros(len(y))
    extra[:n] = np.sin(np.arange(n) / 7.0)
    J = np.column_stack([J[:, :2], extra, J[:, 2:]])
    y = y + 0.3 * extra
    beta = np.linalg.lstsq(J, y, rcond=None)[0]
    variance, _ = log_jackknife(J, J @ beta - y, [n // 2] * 4, 3)
    assert np.isnan(variance[2]) and np.all(np.isfinite(variance[:2]))
    refits = _refits(J, y, n, 4, 3)[:, :2]  # lstsq's least norm: log 0 out, no third value
    closed = 3 / 4 * np.sum((refits - refits.mean(axis=0)) ** 2, axis=0)
    assert variance[:2] == pytest.approx(closed, rel=1e-9)


def test_logs_that_each_move_the_fit_their_own_way_are_covered_by_the_wider_of_the_two():
    """Four logs, each with its own first slope (sd 0.2: their mean's, 0.1, is about 3 times
    the sandwich's standard error, 0.03): the sandwich held the truth in 47 % of 200 fits
    (87 % at sd 0.05); the wider of it and the jackknife's in 96 % (98 % at sd 0.05)."""
    rng = np.random.default_rng(4)
    sandwich_in = wider_in = 0
    reps = 200
    for _ in range(reps):
        J, r, beta = _logs_of_their_own(rng, 4, 0.2)
        n = len(r) // 8
        cov, critical = sandwich(J, r, [n] * 4)
        half = critical[0] * np.sqrt(cov[0, 0])
        variance, t = log_jackknife(J, r, [n] * 4, 2)
        sandwich_in += abs(beta[0] - 0.5) <= half
        wider_in += abs(beta[0] - 0.5) <= max(half, t * np.sqrt(variance[0]))
    assert sandwich_in / reps < 0.6
    assert 0.93 <= wider_in / reps <= 0.99
