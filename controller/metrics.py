"""Metrics of a run log (pure numpy): what the scenarios, regressions and tuning compare.

All take the log's arrays (see controller.runlog) and use the true state where the log has it
(the twin) and the measured state otherwise (the real rig).
"""

from __future__ import annotations

import math

import numpy as np

from controller.estimator import wrap_angles
from controller.params import Params

#: A sample within this distance (m) of an end stop counts as touching it.
ENDSTOP_MARGIN = 0.5e-3
#: The rod has fallen if |theta| (rad) reached this in the last 2 s of the run.
FALLEN_ANGLE = 0.4


def state_columns(log: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """x (m) and theta (rad, wrapped) from the log: the truth if known, else the measurement."""
    x, theta = log["x"], log["theta"]
    if len(x) and np.isnan(x).all():
        x, theta = log["x_meas"], log["theta_meas"]
    return x, wrap_angles(theta)


def continuous_angle(theta: np.ndarray) -> np.ndarray:
    """theta (rad) without the jumps of 2 pi that wrapping puts where the rod passes hanging
    (+/-pi), shifted by whole turns so the last sample is in (-pi, pi]. A rod that swings about
    hanging reads as a swing about pi, not as a square wave between -pi and pi."""
    theta = np.asarray(theta, float)
    if not len(theta):
        return theta
    smooth = np.unwrap(theta)
    return smooth - 2.0 * np.pi * np.round((smooth[-1] - wrap_angles(smooth[-1:])[0])
                                           / (2.0 * np.pi))


def caught_at(log: dict[str, np.ndarray], params: Params, hold: float = 2.0) -> float | None:
    """The first time (s) LQR takes over and then holds for ``hold`` s, or None."""
    lqr = log["mode"] == "lqr"
    n = max(1, round(hold * params.control_rate))
    if len(lqr) < n:
        return None
    run_len = np.convolve(lqr.astype(int), np.ones(n, int), mode="valid")
    starts = np.flatnonzero(run_len == n)
    return float(log["t"][starts[0]]) if len(starts) else None


def endstop_hits(x: np.ndarray, params: Params) -> int:
    """How many times the cart arrived at an end stop (rising edges of touching)."""
    touching = np.abs(x) >= params.x_limit - ENDSTOP_MARGIN
    return int(np.count_nonzero(touching[1:] & ~touching[:-1]) + (touching[:1].sum()))


def settle_time(t: np.ndarray, theta: np.ndarray, band: float = 0.05) -> float | None:
    """The time (s) after which |theta| stays below ``band`` rad, or None if it never does."""
    outside = np.flatnonzero(np.abs(theta) >= band)
    if len(outside) == 0:
        return float(t[0]) if len(t) else None
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < len(t) else None


def compute_metrics(log: dict[str, np.ndarray], params: Params,
                    K: tuple[float, ...] | None = None) -> dict:
    """The metrics of one run, as a JSON-ready dict (SI units)."""
    t = log["t"]
    x, theta = state_columns(log)
    mode = log["mode"]
    late = t >= t[-1] - 5.0 + 1e-9
    second_half = x[len(x) // 2:]
    u = log["u"]
    turning = continuous_angle(theta)[len(theta) // 2:]
    balanced = bool((mode == "lqr").any())
    finite = lambda v: None if v is None or not math.isfinite(v) else float(v)  # noqa: E731
    return {
        "duration": float(t[-1] + params.control_period),
        "caught_at": caught_at(log, params),
        # None: the rod was never balanced (an open-loop run, a hanging rod), so it cannot fall.
        "fell": bool(np.abs(theta[t >= t[-1] - 2.0 + 1e-9]).max() >= FALLEN_ANGLE)
        if balanced else None,
        "hunting_amplitude": float((second_half.max() - second_half.min()) / 2.0),
        "theta_pp": float(turning.max() - turning.min()),
        "max_abs_x": float(np.abs(x).max()),
        "endstop_hits": endstop_hits(x, params),
        "mode_switches": int(np.count_nonzero(mode[1:] != mode[:-1])),
        "theta_late_max": float(np.abs(theta[late]).max()),
        "theta_final": float(theta[-1]),
        "x_final": float(x[-1]),
        "settle_time": finite(settle_time(t, theta)),
        "u_rms": float(np.sqrt(np.mean(u * u))),
        "lqr_gains": None if K is None else [round(float(k), 6) for k in K],
    }
