"""An independent model of the rig for the tests: the paper's eq. (7) and (9), integrated
with scipy. It shares nothing with the twin but the parameter values."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp


def eq7_rhs(params, u: float):
    """d/dt (X, X_dot, theta, theta_dot) of eq. (7) with F = C1 u - C2 X_dot (eq. 9)."""
    M, m, l, g = params.cart_mass, params.rod_mass, params.rod_length, params.gravity
    c1, c2 = params.motor_gain, params.motor_damping

    def rhs(t, s):
        x, xd, th, thd = s
        F = c1 * u - c2 * xd
        xdd = (8 * F - 3 * g * m * math.sin(2 * th) + 4 * thd**2 * l * m * math.sin(th)) / (
            -3 * m * math.cos(2 * th) + 5 * m + 8 * M
        )
        thdd = (
            6 * F * math.cos(th)
            - 6 * g * math.sin(th) * (m + M)
            + 3 * thd**2 * l * m * math.sin(th) * math.cos(th)
        ) / (3 * l * m * math.cos(th) ** 2 - 4 * l * (m + M))
        return [xd, xdd, thd, thdd]

    return rhs


def replay(params, state0, t_rows, u_rows, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """Integrate eq. (7) from ``state0`` with the logged volts: u_rows[k] acts from
    t_rows[k] + latency until the next one does. Returns the states at t_rows (< t_end)."""
    lat = params.latency
    switch_t = [t + lat for t in t_rows]
    out_t = [t for t in t_rows if t <= t_end + 1e-12]
    states = []
    s = np.asarray(state0, float)
    t = 0.0
    u = 0.0
    events = sorted({*switch_t, *out_t})
    ui = 0
    for te in events:
        if te > t_end + 1e-12:
            break
        if te > t:
            sol = solve_ivp(eq7_rhs(params, u), (t, te), s, method="DOP853", rtol=1e-11, atol=1e-12)
            s, t = sol.y[:, -1], te
        while ui < len(switch_t) and switch_t[ui] <= t + 1e-12:
            u = u_rows[ui]
            ui += 1
        if any(abs(t - o) < 1e-12 for o in out_t):
            states.append(s.copy())
    return np.array(out_t[: len(states)]), np.array(states)
