"""The PC-side pipeline: counts to the paper's conventions, finite-difference velocities."""

from __future__ import annotations

import math

import pytest

from controller.estimator import Estimator, wrap_angle
from controller.params import Params
from controller.rig import Reading, quantise_volts


@pytest.mark.parametrize(
    "angle, wrapped",
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (2 * math.pi + 0.1, 0.1),
        (-0.1, -0.1),
        (-2 * math.pi - 0.1, -0.1),
    ],
)
def test_wrap_angle_to_minus_pi_pi(angle, wrapped):
    assert wrap_angle(angle) == pytest.approx(wrapped, abs=1e-12)


def test_counts_to_state_in_the_papers_conventions():
    p = Params()
    est = Estimator(p)
    hanging = est.update(Reading(0, 0, 1_000_000))
    assert hanging.theta == pytest.approx(math.pi) and hanging.x == 0.0
    assert hanging.t == 0.0 and hanging.x_dot == 0.0
    # 1800 counts of 0.1 degree from hanging is upright; 10 more lean toward +X.
    obs = est.update(Reading(1000, 1810, 1_020_000))
    assert obs.theta == pytest.approx(math.radians(1.0))
    assert obs.x == pytest.approx(1000 * 0.1091e-3)
    assert obs.t == pytest.approx(0.02)
    assert obs.x_dot == pytest.approx(1000 * 0.1091e-3 / 0.02)
    assert obs.theta_dot == pytest.approx((1810 * math.radians(0.1)) / 0.02)


def test_velocity_uses_the_mcu_timestamps():
    est = Estimator(Params())
    est.update(Reading(0, -1800, 0))
    late = est.update(Reading(100, -1800, 25_000))  # a late sample: 25 ms, not 20
    assert late.x_dot == pytest.approx(100 * 0.1091e-3 / 0.025)
    assert late.theta == pytest.approx(0.0, abs=1e-12)


def test_velocity_across_the_wrap_is_continuous():
    est = Estimator(Params())
    est.update(Reading(0, 3595, 0))  # theta just below +pi
    obs = est.update(Reading(0, 3605, 20_000))  # just past it, i.e. near -pi
    assert obs.theta < 0 and obs.theta_dot == pytest.approx(math.radians(1.0) / 0.02)


def test_the_mcu_clock_wrap_at_2_32_us_is_crossed_without_a_jump():
    """PROTOCOL.md: t_us wraps at 2^32. Counts move 10 a sample, 20 ms apart, across it."""
    est = Estimator(Params())
    start = (1 << 32) - 50_000  # 50 ms before the wrap
    obs = [est.update(Reading(10 * k, 0, (start + 20_000 * k) % (1 << 32))) for k in range(6)]
    assert [o.t for o in obs] == pytest.approx([0.02 * k for k in range(6)], abs=1e-12)
    assert all(o.x_dot == pytest.approx(10 * 0.1091e-3 / 0.02) for o in obs[1:])
    assert obs[3].t > obs[2].t  # samples 2 -> 3 straddle the wrap


def test_a_clock_that_goes_back_gives_no_velocity_and_no_time_jump():
    est = Estimator(Params())
    est.update(Reading(0, 0, 5_000_000))
    est.update(Reading(100, 0, 5_020_000))
    back = est.update(Reading(200, 0, 1_000))  # an MCU reset restarts its clock
    assert back.x_dot == 0.0 and back.t == pytest.approx(0.02)


def test_quantise_volts_clips_and_rounds_to_the_pwm_grid():
    # The firmware's 8-bit fast PWM: duty d is on for d of 256 counts (main.c, OCR2 = d - 1),
    # so a step is 24/256 V and the largest duty, 255, is 255/256 of the supply.
    assert quantise_volts(30.0, 24.0, 255) == (24.0 * 255 / 256, 255)
    assert quantise_volts(-30.0, 24.0, 255) == (-24.0 * 255 / 256, -255)
    assert quantise_volts(24.0, 24.0, 255) == (23.90625, 255)
    u, duty = quantise_volts(1.0, 24.0, 255)  # 1 V / 93.75 mV = 10.67 steps
    assert duty == 11 and u == 11 * 24 / 256 == 1.03125
    assert quantise_volts(0.046875, 24.0, 255)[1] == 0  # half a step rounds to even: 0
    assert quantise_volts(0.047, 24.0, 255)[1] == 1
    with pytest.raises(ValueError, match="non-finite"):
        quantise_volts(math.nan, 24.0, 255)
