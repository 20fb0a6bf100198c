"""The paper's control laws as pure functions of the estimated state. Volts out, SI in.

Each law is written once over :mod:`controller.arrays`: it takes floats (one rig) or numpy
arrays (a batch of rigs, element by element) and gives the same bits for either.
"""

from __future__ import annotations

from typing import Any

from controller.arrays import cos, exp, sign, where

#: sgn with sgn(0) = 0, as MATLAB's sign() that the paper's eq. (13) was written with.
sgn = sign


def lqr(
    K: tuple[float, float, float, float], x: Any, x_dot: Any, theta: Any, theta_dot: Any
) -> Any:
    """u = -K x (V) for the state (m, m/s, rad, rad/s)."""
    return -(K[0] * x + K[1] * x_dot + K[2] * theta + K[3] * theta_dot)


def dither(x_dot: Any, amplitude: Any, width: Any) -> Any:
    """Stiction compensation of eq. (13): amplitude * exp(-width x_dot^2) * sgn(x_dot), V.

    ``amplitude`` in V, ``width`` in s^2/m^2, ``x_dot`` in m/s. At x_dot = 0 exactly (the cart
    has not moved by one encoder count in a period) sgn gives 0, so the term is 0: this is the
    paper's form, and part of why its cart hunts.
    """
    return amplitude * exp(-width * x_dot * x_dot) * sgn(x_dot)


def feedforward(x_dot: Any, u_lqr: Any, amplitude: Any, width: Any) -> Any:
    """Friction feed-forward: amplitude * exp(-width x_dot^2) * sgn(u_lqr), V.

    The shape of eq. (13), but the sign comes from the force the LQR asks for, so it also
    acts while the cart sticks (x_dot = 0), when eq. (13) gives nothing.
    """
    return amplitude * exp(-width * x_dot * x_dot) * sgn(u_lqr)


def rod_energy_error(
    theta: Any, theta_dot: Any, rod_mass: float, rod_length: float, gravity: float
) -> Any:
    """Delta E (J) of the paper's swing-up: the rod's energy minus its energy at rest upright.

    dE = (1/6) l^2 m theta_dot^2 + (1/2) l m g cos(theta) - g l m / 2.
    """
    m, length, g = rod_mass, rod_length, gravity
    return (
        length * length * m * theta_dot * theta_dot / 6.0
        + 0.5 * length * m * g * cos(theta)
        - 0.5 * g * length * m
    )


def swingup(
    theta: Any,
    theta_dot: Any,
    x_dot: Any,
    gain: float,
    damping: float,
    rod_mass: float,
    rod_length: float,
    gravity: float,
) -> Any:
    """Energy swing-up of eq. (14): u = K' dE sgn(theta_dot cos theta) + damping x_dot, V (the
    paper's damping is 4.5 V s/m).

    ``gain`` is K' (V/J) and ``damping`` the back-EMF term (V s/m). Where theta_dot cos theta is
    exactly 0, e.g. hanging at rest, the sign is taken as +1 so that the rest state gets a push
    (sgn(0) = 0 would leave the rod hanging forever).
    """
    delta_e = rod_energy_error(theta, theta_dot, rod_mass, rod_length, gravity)
    direction = where(theta_dot * cos(theta) >= 0.0, 1.0, -1.0)
    return gain * delta_e * direction + damping * x_dot


def brake(x_dot: Any, gain: float) -> Any:
    """Rail-end braking: u = -gain x_dot (V), ``gain`` in V s/m."""
    return -gain * x_dot


def centring(x: Any, x_dot: Any, tolerance: float, push: float, gain: float, damping: float) -> Any:
    """The cart back to the middle of the rack (V), as the real-time environment's reset
    drives it: 0 inside ``tolerance`` (m; the rack's friction holds the cart there); outside,
    toward x = 0 with ``push`` (V, what overcomes the friction) plus ``gain`` (V/m) for each
    metre beyond the tolerance, damped by ``damping`` (V s/m)."""
    outside = abs(x) >= tolerance
    toward = -sign(x) * (push + gain * (abs(x) - tolerance)) - damping * x_dot
    return where(outside, toward, 0.0)
