"""Metrics of a run log (pure numpy): what the scenarios, regressions and tuning compare.

:func:`compute_metrics` reads only what every rig logs: the measured state (x_meas,
theta_meas), the volts and the modes, so a metric means the same on the twin and on the real
rig. :func:`truth_metrics` adds the twin's extras, computed from the true state that only the
twin knows, under names that start with ``true_``.

Each metric is written once over the log's columns along axis 0: a log of one rig has columns of
shape (periods,) and gives floats; a batch's log has (periods, rigs) and gives an array, one
element a rig, with the same bits as the rig's own run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controller.estimator import wrap_angles
from controller.modes import LQR, POLICY
from controller.params import Params

#: A log whose cart moved less than this (m, end to end) hardly excites the rig: the twin's
#: replay of it says little about the drive and the friction (a fit rests on the other logs, a
#: comparison's pass is trivial).
LEAST_TRAVEL = 0.005


def travel_warning(what: str, x: np.ndarray) -> str | None:
    """What to say of ``what`` (a log) when its cart's positions ``x`` (m) span less than
    LEAST_TRAVEL, else None."""
    x = np.asarray(x, float)
    travel = float(np.nanmax(x) - np.nanmin(x)) if np.any(np.isfinite(x)) else 0.0
    if travel >= LEAST_TRAVEL:
        return None
    return (
        f"the cart moved only {travel * 1e3:.1f} mm in {what} (less than "
        f"{LEAST_TRAVEL * 1e3:g} mm): it hardly excites the rig; record one that moves the "
        "cart (a chirp of more volts, --set chirp_amplitude=4.5, or --scenario pulses)"
    )


#: A sample within this distance (m) of an end stop counts as touching it.
ENDSTOP_MARGIN = 0.5e-3
#: The windows (s) at the end of a run: `fell` looks at the last 2 s, `theta_late_max` at 5 s.
FALL_WINDOW, LATE_WINDOW = 2.0, 5.0
#: |theta| (rad) within which the rod counts as settled (settle_time).
SETTLE_BAND = 0.05
#: LQR must hold this long (s) for the rod to count as caught.
CATCH_HOLD = 2.0


def _rows(seconds: float, params: Params) -> int:
    return max(1, round(seconds * params.control_rate))


def _value(v: Any) -> Any:
    """A 0-d result as a plain Python value (float, int, bool or None), else the array."""
    v = np.asarray(v)
    if v.ndim:
        return v
    v = v.item()
    return v.item() if isinstance(v, np.generic) else v


def continuous_angle(theta: np.ndarray) -> np.ndarray:
    """theta (rad) along axis 0 without the jumps of 2 pi that wrapping puts where the rod passes
    hanging (+/-pi), shifted by whole turns so the last sample is in (-pi, pi]. A rod that swings
    about hanging reads as a swing about pi, not as a square wave between -pi and pi."""
    theta = np.asarray(theta, float)
    if not len(theta):
        return theta
    smooth = np.unwrap(theta, axis=0)
    last = smooth[-1]
    return smooth - 2.0 * np.pi * np.round((last - wrap_angles(last)) / (2.0 * np.pi))


def holding(mode: np.ndarray, theta: np.ndarray, params: Params) -> np.ndarray:
    """Where the rod is being balanced: LQR in command (which the supervisor gives only inside
    the switch angle), or a user's policy with the rod inside the switch angle (rad)."""
    return (mode == LQR) | ((mode == POLICY) & (np.abs(theta) < params.switch_angle))


def caught_at(t: np.ndarray, held: np.ndarray, params: Params) -> Any:
    """The first time (s) the rod is caught (``held``, see :func:`holding`) and then held for
    CATCH_HOLD s, or None."""
    n = _rows(CATCH_HOLD, params)
    lqr = np.asarray(held).astype(int)
    if len(lqr) < n:
        return np.full(lqr.shape[1:], None, dtype=object)
    total = np.concatenate([np.zeros((1, *lqr.shape[1:]), int), np.cumsum(lqr, axis=0)])
    held = (total[n:] - total[:-n]) == n
    first = held.argmax(axis=0)
    return np.where(
        held.any(axis=0), np.take_along_axis(t, first[None], 0)[0] if t.ndim > 1 else t[first], None
    ).astype(object)


def endstop_hits(x: np.ndarray, params: Params) -> np.ndarray:
    """How many times the cart arrived at an end stop (rising edges of touching, per sample)."""
    touching = np.abs(x) >= params.x_limit - ENDSTOP_MARGIN
    return np.count_nonzero(touching[1:] & ~touching[:-1], axis=0) + touching[0]


def settle_time(t: np.ndarray, theta: np.ndarray, band: float = SETTLE_BAND) -> Any:
    """The time (s) after which |theta| stays below ``band`` rad, or None if it never does."""
    outside = np.abs(theta) >= band
    n = len(theta)
    last = n - 1 - outside[::-1].argmax(axis=0)  # the last sample outside the band
    after = np.where(outside.any(axis=0), last + 1, 0)
    times = (
        np.take_along_axis(t, np.minimum(after, n - 1)[None], 0)[0]
        if t.ndim > 1
        else t[min(int(after), n - 1)]
    )
    return np.where(after < n, times, None).astype(object)


def compute_metrics(
    log: dict[str, np.ndarray], params: Params, K: tuple[float, ...] | None = None
) -> dict:
    """The metrics of a run (SI units) from what every rig logs: JSON-ready for one rig."""
    t, x, mode, u = log["t"], log["x_meas"], log["mode"], log["u"]
    theta = wrap_angles(log["theta_meas"])
    held = holding(mode, theta, params)
    balanced = held.any(axis=0)
    fell = np.abs(theta[-_rows(FALL_WINDOW, params) :]).max(axis=0) >= params.switch_angle
    out = {
        "duration": t[-1] + params.control_period,
        "caught_at": caught_at(t, held, params),
        # None: the rod was never balanced (an open-loop run, a hanging rod), so it cannot fall.
        "fell": np.where(balanced, fell, None).astype(object),
        **_position_metrics(x, theta, params),
        "mode_switches": np.count_nonzero(mode[1:] != mode[:-1], axis=0),
        "theta_final": theta[-1],
        "x_final": x[-1],
        "settle_time": settle_time(t, theta),
        # a running sum: the same order of additions for one rig's column and a batch's
        "u_rms": np.sqrt(np.cumsum(u * u, axis=0)[-1] / len(u)),
    }
    metrics = {name: _value(v) for name, v in out.items()}
    metrics["lqr_gains"] = None if K is None else [round(float(k), 6) for k in K]
    return metrics


def truth_metrics(log: dict[str, np.ndarray], params: Params) -> dict:
    """The twin's extras: the position metrics of the true state, as ``true_<name>``."""
    theta = wrap_angles(log["theta"])
    return {
        f"true_{name}": _value(v) for name, v in _position_metrics(log["x"], theta, params).items()
    }


def _position_metrics(x: np.ndarray, theta: np.ndarray, params: Params) -> dict:
    half = len(x) // 2
    turning = continuous_angle(theta)[half:]
    return {
        "hunting_amplitude": (x[half:].max(axis=0) - x[half:].min(axis=0)) / 2.0,
        "theta_pp": turning.max(axis=0) - turning.min(axis=0),
        "max_abs_x": np.abs(x).max(axis=0),
        "endstop_hits": endstop_hits(x, params),
        "theta_late_max": np.abs(theta[-_rows(LATE_WINDOW, params) :]).max(axis=0),
    }
