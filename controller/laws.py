"""The paper's control laws as pure functions of the estimated state. Volts out, SI in."""

from __future__ import annotations

import math


def sgn(value: float) -> float:
    """Sign with sgn(0) = 0, as MATLAB's sign() that the paper's eq. (13) was written with."""
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


def lqr(K: tuple[float, float, float, float], x: float, x_dot: float, theta: float,
        theta_dot: float) -> float:
    """u = -K x (V) for the state (m, m/s, rad, rad/s)."""
    return -(K[0] * x + K[1] * x_dot + K[2] * theta + K[3] * theta_dot)


def dither(x_dot: float, amplitude: float, width: float) -> float:
    """Stiction compensation of eq. (13): amplitude * exp(-width x_dot^2) * sgn(x_dot), V.

    ``amplitude`` in V, ``width`` in s^2/m^2, ``x_dot`` in m/s. At x_dot = 0 exactly (the cart
    has not moved by one encoder count in a period) sgn gives 0, so the term is 0: this is the
    paper's form, and part of why its cart hunts.
    """
    return amplitude * math.exp(-width * x_dot * x_dot) * sgn(x_dot)


def feedforward(x_dot: float, u_lqr: float, amplitude: float, width: float) -> float:
    """Friction feed-forward: amplitude * exp(-width x_dot^2) * sgn(u_lqr), V.

    The shape of eq. (13), but the sign comes from the force the LQR asks for, so it also
    acts while the cart sticks (x_dot = 0), when eq. (13) gives nothing.
    """
    return amplitude * math.exp(-width * x_dot * x_dot) * sgn(u_lqr)


def rod_energy_error(theta: float, theta_dot: float, rod_mass: float, rod_length: float,
                     gravity: float) -> float:
    """Delta E (J) of the paper's swing-up: the rod's energy minus its energy at rest upright.

    dE = (1/6) l^2 m theta_dot^2 + (1/2) l m g cos(theta) - g l m / 2.
    """
    m, length, g = rod_mass, rod_length, gravity
    return (length * length * m * theta_dot * theta_dot / 6.0
            + 0.5 * length * m * g * math.cos(theta) - 0.5 * g * length * m)


def swingup(theta: float, theta_dot: float, x_dot: float, gain: float, damping: float,
            rod_mass: float, rod_length: float, gravity: float) -> float:
    """Energy swing-up of eq. (14): u = K' dE sgn(theta_dot cos theta) + 4.5 x_dot, V.

    ``gain`` is K' (V/J) and ``damping`` the back-EMF term (V s/m). Where theta_dot cos theta is
    exactly 0, e.g. hanging at rest, the sign is taken as +1 so that the rest state gets a push
    (sgn(0) = 0 would leave the rod hanging forever).
    """
    delta_e = rod_energy_error(theta, theta_dot, rod_mass, rod_length, gravity)
    s = theta_dot * math.cos(theta)
    direction = 1.0 if s >= 0.0 else -1.0
    return gain * delta_e * direction + damping * x_dot


def brake(x_dot: float, gain: float) -> float:
    """Rail-end braking: u = -gain x_dot (V), ``gain`` in V s/m."""
    return -gain * x_dot
