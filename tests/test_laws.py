"""The paper's laws and the supervisor, against closed forms and the independent eq. (7)."""

from __future__ import annotations

import math

import numpy as np

import pytest

from controller import laws
from controller.estimator import Observation
from controller.params import Params
from controller.supervisor import BRAKE, LQR, SWINGUP, Supervisor
from tests.reference_model import eq7_rhs

P = Params()
ENERGY = dict(rod_mass=P.rod_mass, rod_length=P.rod_length, gravity=P.gravity)


def obs(x=0.0, x_dot=0.0, theta=0.0, theta_dot=0.0):
    return Observation(0.0, x, x_dot, theta, theta_dot)


def test_dither_is_eq13():
    assert laws.dither(0.1, 1.5, 20.0) == pytest.approx(1.5 * math.exp(-0.2))
    assert laws.dither(-0.1, 1.5, 20.0) == pytest.approx(-1.5 * math.exp(-0.2))
    assert laws.dither(0.0, 1.5, 20.0) == 0.0  # sgn(0) = 0
    assert laws.dither(0.3, 0.0, 20.0) == 0.0  # amplitude 0 turns it off
    assert laws.dither(1e-6, 1.5, 20.0) == pytest.approx(1.5)


def test_energy_error_closed_forms():
    m, l, g = P.rod_mass, P.rod_length, P.gravity
    assert laws.rod_energy_error(0.0, 0.0, **ENERGY) == pytest.approx(0.0, abs=1e-15)
    assert laws.rod_energy_error(math.pi, 0.0, **ENERGY) == pytest.approx(-g * l * m)
    # Hanging and moving just fast enough to reach the top: (1/6) l^2 m w^2 = g l m.
    w = math.sqrt(6 * g / l)
    assert laws.rod_energy_error(math.pi, w, **ENERGY) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    "theta, theta_dot", [(2.5, 1.0), (-2.0, 3.0), (1.5, -2.0), (-0.8, -1.0), (3.0, 0.5)]
)
def test_swingup_pumps_energy_in_eq7(theta, theta_dot):
    """Below the upright energy, the commanded force makes dE/dt > 0 in the independent
    model of eq. (7)."""
    u = laws.swingup(theta, theta_dot, 0.0, 9.0, 4.5, **ENERGY)
    s = [0.0, 0.0, theta, theta_dot]
    _, xdd, _, thdd = eq7_rhs(P, u)(0.0, s)
    m, l, g = P.rod_mass, P.rod_length, P.gravity
    de_dt = l * l * m * theta_dot * thdd / 3 - 0.5 * l * m * g * math.sin(theta) * theta_dot
    assert laws.rod_energy_error(theta, theta_dot, **ENERGY) < 0
    assert de_dt > 0


def test_swingup_pushes_from_rest_at_the_bottom():
    u = laws.swingup(math.pi, 0.0, 0.0, 9.0, 4.5, **ENERGY)
    assert u == pytest.approx(-9.0 * P.gravity * P.rod_length * P.rod_mass)


def test_swingup_cancels_back_emf():
    assert laws.swingup(2.0, 1.0, 0.5, 9.0, 4.5, **ENERGY) - laws.swingup(
        2.0, 1.0, 0.0, 9.0, 4.5, **ENERGY
    ) == pytest.approx(2.25)


def test_lqr_is_minus_k_times_the_state():
    assert laws.lqr((1.0, 2.0, 3.0, 4.0), 1.0, -1.0, 0.5, 0.25) == -(1 - 2 + 1.5 + 1)
    assert laws.lqr((1.0, 2.0, 3.0, 4.0), 0.0, 0.0, 0.0, 0.0) == 0.0


#: The paper's eq. (12), u = 10 X + 16.099 X_dot + 74.049 theta + 14.815 theta_dot, which the
#: design from the model reproduces to 2e-4 (tests/test_lqr.py).
EQ12 = (10.0, 16.099, 74.049, 14.815)


def test_supervisor_modes_and_saturation():
    """The supervisor's volts in closed form, with the paper's numbers: eq. (12) near upright,
    plus eq. (13)'s dither (1.5 V, 20 s^2/m^2), saturated at 24 V."""
    sup = Supervisor(Params(swingup_law="paper"))
    u, mode = sup(obs(theta=0.1))
    assert mode == LQR and u == pytest.approx(EQ12[2] * 0.1, rel=2e-4)  # 7.405 V toward +X
    assert sup(obs(theta=0.39))[1] == LQR
    assert sup(obs(theta=-0.4))[1] == SWINGUP
    u, mode = sup(obs(x=0.1, x_dot=0.2, theta=0.05))
    expected = EQ12[0] * 0.1 + EQ12[1] * 0.2 + EQ12[2] * 0.05 + 1.5 * math.exp(-20 * 0.2**2)
    assert u == pytest.approx(expected, rel=2e-4)  # 8.596 V
    assert sup(obs(theta=0.39, theta_dot=3))[0] == 24.0  # saturated
    assert sup(obs(theta=-0.39, theta_dot=-3))[0] == -24.0


def test_supervisor_brakes_near_the_ends():
    sup = Supervisor(Params())
    u, mode = sup(obs(x=0.40, x_dot=0.5, theta=3.0))  # in the zone, moving out
    assert mode == BRAKE and u == pytest.approx(-15.0)
    u, mode = sup(obs(x=-0.40, x_dot=-1.0, theta=0.0))
    assert mode == BRAKE and u == 24.0  # -30 * -1 saturates at 24
    # In the zone, stopped, a law that would push further out is replaced by the brake (0 V).
    u, mode = sup(obs(x=0.45, x_dot=0.0, theta=0.2))
    assert mode == BRAKE and u == 0.0
    # Moving back toward the middle: the law acts.
    assert sup(obs(x=0.45, x_dot=-0.3, theta=-0.05))[1] == LQR
    assert sup(obs(x=0.30, x_dot=1.0, theta=0.0))[1] == LQR  # outside the zone
    # Running out at 2 m/s, the zone grows to the stopping distance at brake_decel (8 m/s^2):
    # 2^2 / 16 + 2 * 0.02 = 0.29 m.
    assert sup(obs(x=0.20, x_dot=2.0, theta=0.0))[1] == BRAKE
    assert sup(obs(x=0.19, x_dot=2.0, theta=0.0))[1] == LQR
    assert Supervisor(Params(brake_decel=1e6))(obs(x=0.20, x_dot=2.0))[1] == LQR  # paper


def test_paper_law_is_eq14_unchanged():
    """Eq. (14) written out: u = K' dE sgn(theta_dot cos theta) + 4.5 X_dot, with K' = 9 V/J
    and dE = (1/6) l^2 m theta_dot^2 + (1/2) l m g cos theta - g l m / 2."""
    sup = Supervisor(Params(swingup_law="paper"))
    u, mode = sup(obs(x=0.1, x_dot=0.2, theta=2.0, theta_dot=1.0))
    m, l, g = P.rod_mass, P.rod_length, P.gravity
    d_e = l * l * m / 6 + 0.5 * l * m * g * math.cos(2.0) - 0.5 * g * l * m  # -0.253 J
    assert mode == SWINGUP
    assert u == pytest.approx(9.0 * d_e * -1.0 + 4.5 * 0.2, rel=1e-12)  # cos 2 < 0: sgn -1


def test_fallback_off_leaves_the_motor_off_outside_the_lqr_region():
    sup = Supervisor(Params(fallback="off"))
    assert sup(obs(theta=3.0, theta_dot=1.0)) == (0.0, "off")
    assert sup(obs(theta=0.1))[1] == LQR


def test_the_shield_stops_a_full_voltage_command_before_the_stop():
    """A programme that asks +24 V at all times, inside Shielded, on the twin: the rail
    braking stops the cart short of the end stop."""
    from controller.loop import run
    from controller.supervisor import Shielded
    from twin.simrig import SimRig

    class FullVolts:
        def reset(self) -> None:
            pass

        def __call__(self, obs):
            return 24.0, "off"

    p = Params()
    rig = SimRig(p, init=(0.0, 0.0, math.pi, 0.0))
    with rig:
        log = run(rig, Shielded(FullVolts(), p, cap=24.0), 6.0, p)
    x = log.column("x")
    assert abs(x).max() < p.x_limit - 0.005, abs(x).max()
    assert "brake" in set(log.column("mode")) and log.column("u").max() == 24.0 * 255 / 256


def test_the_centring_law_is_its_closed_form():
    """The real-time environment's reset law: 0 inside the tolerance; outside, toward the
    middle with the push plus the gain beyond the tolerance, damped."""
    from controller.laws import centring

    assert centring(0.009, 0.3, 0.01, 1.5, 20.0, 5.0) == 0.0
    assert centring(0.11, 0.0, 0.01, 1.5, 20.0, 5.0) == pytest.approx(-(1.5 + 20.0 * 0.1))
    assert centring(-0.06, 0.2, 0.01, 1.5, 20.0, 5.0) == pytest.approx(1.5 + 1.0 - 1.0)
    xs = np.array([0.009, 0.11, -0.06])
    batch = centring(xs, np.array([0.3, 0.0, 0.2]), 0.01, 1.5, 20.0, 5.0)
    assert batch.tolist() == [
        centring(0.009, 0.3, 0.01, 1.5, 20.0, 5.0),
        centring(0.11, 0.0, 0.01, 1.5, 20.0, 5.0),
        centring(-0.06, 0.2, 0.01, 1.5, 20.0, 5.0),
    ]
