"""SimRig: the twin behind the Rig interface."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.loop import run
from controller.openloop import Chirp
from controller.params import Params
from twin.simrig import SimRig


def _chirp_log(params, seed):
    with SimRig(params, init=(0.0, 0.0, math.pi - 0.2, 0.0), seed=seed) as rig:
        return run(rig, Chirp(duration=3.0, seed=seed), 3.0, params).rows


def test_same_seed_same_log_bit_for_bit():
    p = Params(x_noise=2e-4, theta_noise=2e-3)
    a, b = _chirp_log(p, 7), _chirp_log(p, 7)
    assert a == b
    assert a != _chirp_log(p, 8)


def test_reads_are_quantised_counts_of_the_true_state():
    p = Params()
    rig = SimRig(p, init=(0.1234567, 0.0, 0.3, 0.0))
    rig.connect()
    r = rig.read()
    assert r.x_counts == round(0.1234567 / 0.1091e-3)
    assert r.theta_counts == round((0.3 - math.pi) / math.radians(0.1))
    assert r.truth[0] == pytest.approx(0.1234567) and r.t_us == 0


def test_write_clips_quantises_and_holds_after_the_latency():
    p = Params(cart_friction=0.0)
    rig = SimRig(p, init=(0.0, 0.0, math.pi, 0.0))
    rig.connect()
    assert rig.write(7.0) == round(7 / 24 * 255) * 24 / 255  # the 8-bit PWM grid
    assert rig.write(100.0) == 24.0 and rig.write(-100.0) == -24.0


@pytest.mark.parametrize("latency", [0.0, 0.006, 0.02])
def test_a_command_acts_after_the_latency_for_the_rest_of_the_period(latency):
    """From rest with the rod hanging, the cart's speed after one period grows with how long
    the voltage acted: (period - latency) / period of the speed with no latency, to first
    order (the back-EMF and the rod's sway bend it by < 2 % over 20 ms)."""
    speeds = []
    for lat in (0.0, latency):
        rig = SimRig(Params(cart_friction=0.0, latency=lat), init=(0.0, 0.0, math.pi, 0.0))
        rig.connect()
        rig.write(6.0)
        rig.advance()
        speeds.append(rig.state()[1])
    share = (0.02 - latency) / 0.02
    assert speeds[1] == pytest.approx(share * speeds[0], rel=0.02, abs=1e-12)
    assert speeds[0] > 0.01


def test_close_commands_zero():
    p = Params()
    rig = SimRig(p)
    with rig:
        rig.write(10.0)
        rig.advance()
    assert rig.data.ctrl[0] == 0.0


def test_bad_initial_state_is_a_clear_error():
    with pytest.raises(ValueError, match="beyond the end stops"):
        SimRig(Params(), init=(0.6, 0, 0, 0))
    with pytest.raises(ValueError, match="4 values"):
        SimRig(Params(), init=(0, 0, 0))
    with pytest.raises(ValueError, match="NaN"):
        SimRig(Params(), init=(0, 0, np.nan, 0))
