"""The encoder model (controller/encoder.py), the one home of counts <-> SI: the cart's and
the rod's counts in metres and radians, and the readings' SI, which are made of them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import encoder
from controller.params import Params

P = Params()


def test_a_count_is_the_resolution_and_a_half_turn_of_the_rod_is_pi():
    assert encoder.x_metres(1, P) == P.x_resolution
    assert encoder.x_metres(-4455, P) == -4455 * P.x_resolution
    half_turn = round(math.pi / P.theta_resolution)  # 1800 counts
    assert encoder.theta_radians(half_turn, P) == pytest.approx(math.pi, rel=1e-15)


def test_the_readings_si_are_the_metres_and_the_radians_from_hanging_wrapped():
    """to_si is x_metres and theta_radians + HANGING, wrapped: the same bits, for floats and
    for arrays, and exact_counts takes them back."""
    xs = np.array([-4455, -1, 0, 7, 4455])
    cs = np.array([-5400, -1800, 0, 900, 3601])
    x, theta = encoder.to_si(xs, cs, P)
    assert np.array_equal(x, encoder.x_metres(xs, P))
    assert np.array_equal(theta, encoder.wrap_angle(encoder.theta_radians(cs, P) + math.pi))
    for k in range(len(xs)):
        assert encoder.to_si(int(xs[k]), int(cs[k]), P) == (x[k], theta[k])
    back, _ = encoder.exact_counts(x, theta, P)
    assert np.allclose(back, xs, rtol=0, atol=1e-9)


def test_from_counts_inverts_exact_counts_across_turns():
    """The replay's start: counts of any turn back to an unwrapped angle (and to_si wraps)."""
    from controller.encoder import HANGING, exact_counts, from_counts, to_si

    p = Params()
    counts = np.array([-7250.0, -3600.0, -1.0, 0.0, 1799.0, 1900.0, 3600.0, 5450.5])
    x, theta = from_counts(counts * 0.5, counts, p)
    assert np.allclose(exact_counts(x, theta, p)[1], counts, rtol=0, atol=1e-9)
    assert np.allclose(theta, HANGING + counts * p.theta_resolution)
    wrapped = to_si(counts * 0.5, counts, p)[1]
    assert np.allclose(np.cos(wrapped), np.cos(theta)) and np.all(np.abs(wrapped) <= np.pi)
