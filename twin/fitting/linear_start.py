"""Stage 1 of identification: a linear least-squares start on the samples where the cart
slides (twin.fitting.identify's docstring gives the equation), and the rack map's start."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controller import encoder
from controller.params import Params
from twin.fitting.logs import RigLog
from twin.fitting.problem import fit_bounds
from twin.fitting.structures import MAP, MAP_SMOOTHING

#: A sample counts as sliding when the cart moved at least this many counts a period.
SLIDING_COUNTS = 4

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
    values = {
        "motor_gain": c1,
        "motor_damping": c2,
        "cart_friction": fc,
        "stribeck_friction": excess,
        "stribeck_velocity": v_s,
    }
    # inside the fit's bounds: on noisy counts (4 counts of cart noise, differenced twice for
    # the acceleration) C2 came out negative, and no twin can be built from it
    lower, upper = fit_bounds(list(values), params)
    return {
        name: float(np.clip(value, lo, hi))
        for (name, value), lo, hi in zip(values.items(), lower, upper)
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
