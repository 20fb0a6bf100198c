"""The encoder model, counts <-> SI: the one home of how a position becomes a count and back.

The cart encoder counts x_resolution m a count from the middle of the rack (+ toward +X); the
pendulum encoder counts theta_resolution rad a count from the rod hanging at rest (count 0 at
power-up), counting up as theta increases. Functions take floats or numpy arrays
(controller.arrays) and give the same bits for either.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller.arrays import rint, where
from controller.params import Params

#: theta (rad) of the rod hanging at rest, where the pendulum encoder counts 0.
HANGING = math.pi


def wrap_angle(theta: Any) -> Any:
    """An angle (rad) wrapped to (-pi, pi]."""
    wrapped = (
        np.fmod(theta + math.pi, 2.0 * math.pi)
        if isinstance(theta, np.ndarray)
        else math.fmod(theta + math.pi, 2.0 * math.pi)
    )
    return where(wrapped <= 0.0, wrapped + 2.0 * math.pi, wrapped) - math.pi


def to_counts(x: Any, theta: Any, params: Params) -> tuple[Any, Any]:
    """The counts the encoders read at cart position ``x`` (m) and rod angle ``theta`` (rad)."""
    x_counts, theta_counts = exact_counts(x, theta, params)
    return rint(x_counts), rint(theta_counts)


def exact_counts(x: Any, theta: Any, params: Params) -> tuple[Any, Any]:
    """Cart position ``x`` (m) and rod angle ``theta`` (rad, unwrapped) in counts, before the
    encoders' quantisation (continuous: a replay's, to compare with logged counts)."""
    return x / params.x_resolution, (theta - HANGING) / params.theta_resolution


def x_metres(x_counts: Any, params: Params) -> Any:
    """Cart counts in metres (m): the cart's position from the middle of the rack for its
    count, or the length of a difference of counts."""
    return x_counts * params.x_resolution


def theta_radians(theta_counts: Any, params: Params) -> Any:
    """Rod counts in radians (rad), neither offset nor wrapped: the angle from hanging for
    the rod's count, or the angle of a count difference (a swing)."""
    return theta_counts * params.theta_resolution


def from_counts(x_counts: Any, theta_counts: Any, params: Params) -> tuple[Any, Any]:
    """Cart position (m) and rod angle (rad, unwrapped: a turn of the rod's count is 2 pi
    more) of the counts: the inverse of :func:`exact_counts`, where a replay starts."""
    return x_metres(x_counts, params), theta_radians(theta_counts, params) + HANGING


def to_si(x_counts: Any, theta_counts: Any, params: Params) -> tuple[Any, Any]:
    """Cart position (m) and rod angle (rad, wrapped to (-pi, pi]) of the counts."""
    return (
        x_metres(x_counts, params),
        wrap_angle(theta_radians(theta_counts, params) + HANGING),
    )


def rate(count_step: Any, dt: Any, resolution: float) -> Any:
    """The velocity (SI/s) of a change of ``count_step`` counts in ``dt`` s."""
    return count_step * resolution / dt


def quarter_steps(x: float, theta: float, params: Params) -> tuple[int, int]:
    """Where the encoders' quadrature signals stand, in quarter steps of their cycles (x2
    decoding, as the rig's firmware does: two quarter steps a count), at ``x`` (m) and
    ``theta`` (rad). Pin-level emulation (hardware/emulator/avr.py) walks these."""
    return (
        math.floor(x / (params.x_resolution / 2)),
        math.floor((theta - HANGING) / (params.theta_resolution / 2)),
    )


def rail_counts(params: Params) -> int:
    """The cart's count at an end stop (the largest |x_counts| the rail allows), rounded up."""
    return math.ceil(params.x_limit / params.x_resolution)
