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
    # The firmware's 8-bit PWM grid: steps of 24/256 V, the largest duty 255 of 256.
    assert rig.write(7.0) == round(7 / 24 * 256) * 24 / 256 == 75 * 0.09375
    assert rig.write(100.0) == 23.90625 and rig.write(-100.0) == -23.90625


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


# --- the friction and loss options (issue #12): each against a closed form ----------------------


def _breakaway_volts(params: Params) -> float:
    """Raise the motor's volts 0.005 V a control period from 0, the rod hanging at rest; the
    volts at which the cart first moves (0.01 mm/s; held, it creeps less than 1e-5 mm/s)."""
    rig = SimRig(params)
    rig.connect()
    for k in range(2000):
        volts = 0.005 * k
        rig.set_volts(volts)
        rig.step(params.steps_per_period)
        if abs(rig.state()[1]) > 1e-5:
            return volts
    raise AssertionError("the cart never broke away")


@pytest.mark.parametrize("stribeck", [0.0, 0.8])
def test_the_cart_breaks_away_at_the_static_friction(stribeck):
    """Static friction is cart_friction + stribeck_friction: the breakaway volts are F_s / C1
    (within the ramp's step)."""
    p = Params().replace(cart_friction=0.9, stribeck_friction=stribeck)
    expected = (p.cart_friction + stribeck) / p.motor_gain
    assert _breakaway_volts(p) == pytest.approx(expected, abs=0.01)


def _push_speeds(params: Params, force: float, times) -> list[float]:
    """The cart's speed (m/s) at ``times`` (s) under a constant push ``force`` (N) from rest,
    the rod hanging."""
    rig = SimRig(params, init=(-0.45, 0.0, math.pi, 0.0))
    rig.connect()
    rig.set_volts(force / params.motor_gain)
    speeds = []
    for t in times:
        rig.step_to(t)
        speeds.append(rig.state()[1])
    return speeds


def test_the_stribeck_curve_follows_an_independent_model_of_the_cart():
    """A push F = 1.5 N above the static 1.3 N (F_c 0.3 N + 1.0 N Stribeck, v_s 0.01 m/s).
    The reference is the cart alone, (M + m) v' = F - C2 v - F(v), integrated by scipy: the
    Stribeck twin's lag behind the Coulomb twin equals the reference's lag (the rod's sway,
    common to both, cancels), and once the cart is well above v_s its speed is the sliding
    closed form (F - F_c) / C2 * (1 - exp(-t C2 / (M + m)))."""
    from scipy.integrate import solve_ivp

    coulomb = Params().replace(cart_friction=0.3)
    stribeck = coulomb.replace(stribeck_friction=1.0, stribeck_velocity=0.01)
    force, mass, c2 = 1.5, coulomb.cart_mass + coulomb.rod_mass, coulomb.motor_damping
    times = [0.1, 0.2, 0.4, 0.8, 1.2]

    def reference(excess):
        def dv(t, v):
            level = 0.3 + excess * math.exp(-((v[0] / 0.01) ** 2))
            return [(force - c2 * v[0] - level) / mass]

        return solve_ivp(dv, (0, 1.2), [0.0], t_eval=times, rtol=1e-10, max_step=1e-3).y[0]

    slow = _push_speeds(stribeck, force, times)
    twin_lag = np.subtract(_push_speeds(coulomb, force, times), slow)
    ref_lag = reference(0.0) - reference(1.0)
    assert ref_lag[0] > 0.015  # the test can tell: the Stribeck cart is 20 mm/s behind at 0.1 s
    np.testing.assert_allclose(twin_lag[:3], ref_lag[:3], rtol=0.1)
    for t, speed in zip(times[3:], slow[3:]):
        sliding = (force - 0.3) / c2 * (1 - math.exp(-t * c2 / mass))
        assert speed == pytest.approx(sliding, rel=0.03), t


def test_the_native_friction_law_is_the_level_set_before_every_step():
    """The plugin (twin/native) against the law written out here: MuJoCo's own frictionloss
    set from the cart's position and velocity before each mj_step, Stribeck plus a map along
    the rail (linear between knots over -x_limit..x_limit, held beyond). The same bits over
    4 s of random pushes that slide the cart across several knots."""
    import mujoco

    from twin.model import CART, build_model

    knots = (0.3, -0.2, 0.5, 0.0, -0.4, 0.6, 0.1)
    law = Params().replace(stribeck_friction=0.4, stribeck_velocity=0.02, rack_friction_map=knots)
    plain = law.replace(stribeck_friction=0.0, rack_friction_map=())
    native, written = build_model(law), build_model(plain)
    assert native.nplugin == 1 and written.nplugin == 0
    lim = law.x_limit

    def level(x, v):
        t = (x + lim) / (2 * lim) * (len(knots) - 1)
        i = min(max(math.floor(t), 0), len(knots) - 2)
        frac = min(max(t - i, 0.0), 1.0)
        bump = knots[i] + frac * (knots[i + 1] - knots[i])
        return max(law.cart_friction + bump + 0.4 * math.exp(-((v / 0.02) ** 2)), 0.0)

    d1, d2 = mujoco.MjData(native), mujoco.MjData(written)
    pushes = np.repeat(np.random.default_rng(3).uniform(-14, 14, 40), 100)
    xs = []
    for u in pushes:
        d1.ctrl[0] = d2.ctrl[0] = u
        written.dof_frictionloss[CART] = level(d2.qpos[CART], d2.qvel[CART])
        mujoco.mj_step(native, d1)
        mujoco.mj_step(written, d2)
        assert np.array_equal(d1.qpos, d2.qpos) and np.array_equal(d1.qvel, d2.qvel)
        xs.append(d1.qpos[CART])
    assert np.ptp(xs) > 2 * 2 * lim / (len(knots) - 1)  # it crossed two knot spans


def test_the_reverse_gain_scales_the_force_toward_minus_x_only():
    p = Params().replace(reverse_gain_ratio=0.8)
    rig = SimRig(p)
    rig.connect()
    for volts, gain in (
        (5.0, p.motor_gain),
        (-5.0, 0.8 * p.motor_gain),
        (-24.0, 0.8 * p.motor_gain),
    ):
        rig.set_volts(volts)
        rig.set_state(rig.state())  # mj_forward with the new control
        assert rig.data.actuator_force[0] == pytest.approx(gain * volts, abs=1e-12)


def test_a_stuck_cart_holds_below_the_static_friction_without_creep():
    p = Params().replace(cart_friction=0.5, stribeck_friction=0.7)
    rig = SimRig(p)
    rig.connect()
    rig.set_volts(0.9 * 1.2 / p.motor_gain)  # 90 % of the 1.2 N static level
    for _ in range(100):  # 2 s, a control period at a time
        rig.step(p.steps_per_period)
    assert abs(rig.state()[0]) < 1e-6


@pytest.mark.parametrize("volts", [-3.0, -0.9, 0.5, 0.99, 1.01, 4.0])
def test_the_drive_deadband_takes_its_width_off_the_volts(volts):
    """No force inside the deadband; outside it the motor sees u - sgn(u) * band."""
    p = Params().replace(cart_friction=0.0, drive_deadband=1.0)
    rig = SimRig(p)
    rig.connect()
    rig.set_volts(volts)
    rig.set_state(rig.state())  # mj_forward with the new control
    acting = 0.0 if abs(volts) <= 1.0 else volts - math.copysign(1.0, volts)
    assert rig.data.actuator_force[0] == pytest.approx(p.motor_gain * acting, abs=1e-12)


def test_hinge_damping_decays_a_small_swing_at_b_over_2I():
    """A small free swing (the cart held by its friction) decays as exp(-b t / (2 I)) with
    I = m l^2 / 3 about the hinge; without damping it does not decay."""
    amplitudes = {}
    for b in (0.0, 0.002):
        p = Params().replace(rod_damping=b, cart_friction=5.0)
        rig = SimRig(p, init=(0.0, 0.0, math.pi + 0.05, 0.0))
        rig.connect()
        peaks = []
        for _ in range(2):
            swing = []
            for _ in range(int(1.0 / p.physics_timestep)):  # the peak within this second
                rig.step(1)
                swing.append(abs(rig.state()[2] - math.pi))
            peaks.append(max(swing))
            rig.step_to(rig.time + 9.0)
        amplitudes[b] = peaks
    inertia = Params().rod_mass * Params().rod_length ** 2 / 3
    decay = math.exp(-0.002 * 10.0 / (2 * inertia))
    assert amplitudes[0.0][1] / amplitudes[0.0][0] == pytest.approx(1.0, abs=0.002)
    assert amplitudes[0.002][1] / amplitudes[0.002][0] == pytest.approx(decay, rel=0.03)
