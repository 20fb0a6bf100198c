"""Open-loop trajectories of the twin agree with eq. (7) integrated independently."""

from __future__ import annotations

import numpy as np
import pytest

from controller.loop import run
from controller.params import Params
from tests.reference_model import replay
from twin.scenarios import build_controller, get_scenario, make_rig


def _twin_run(name: str, init, params: Params, seconds: float = 2.0):
    scenario = get_scenario(name)
    rig = make_rig(scenario, params, seed=3, init=init)
    with rig:
        log = run(
            rig, build_controller(scenario, params, seed=3, duration=seconds), seconds, params
        )
    return log.arrays(), rig.init


def _errors(name: str, init, h: float) -> tuple[float, float, float]:
    """Max |x| and |theta| differences (m, rad) from eq. (7), and the cart's travel, at the
    physics step ``h`` (s)."""
    params = Params(cart_friction=0.0, physics_timestep=h)
    a, state0 = _twin_run(name, init, params)
    if name == "chirp":
        assert np.abs(a["u"]).max() > 1.0, "the chirp should excite the rig with volts"
    t_ref, ref = replay(params, state0, list(a["t"]), list(a["u"]), t_end=2.0)
    n = len(t_ref)
    assert n >= 99
    return (
        np.abs(a["x"][:n] - ref[:, 0]).max(),
        np.abs(a["theta"][:n] - ref[:, 2]).max(),
        np.abs(ref[:, 0]).max(),
    )


@pytest.mark.parametrize("name, init", [("free", (0.0, 0.0, 2.6, 0.0)), ("chirp", None)])
def test_twin_converges_to_eq7_at_first_order(name, init):
    """MuJoCo's Euler step against eq. (7) integrated by scipy to 1e-10: halving the step
    halves the difference (first order), e.g. free's theta 2.69/1.34/0.67 mrad at 2/1/0.5 ms."""
    errors = [_errors(name, init, h) for h in (0.002, 0.001, 0.0005)]
    assert errors[1][2] > 2e-3, "the cart should move enough to make this a test"
    for coarse, fine in zip(errors, errors[1:]):
        for k in (0, 1):
            assert 1.9 < coarse[k] / fine[k] < 2.1, (name, errors)


def test_pulses_alternate_in_sign_with_coasts_at_zero_volts():
    """Seeded: the same seed gives the same programme; each pulse is 1.5-4 V, of the other
    sign from the one before, 0.15-0.4 s long, and followed by 0.3-0.8 s at 0 V."""
    from controller.estimator import Observation
    from controller.openloop import Pulses

    a, b, c = Pulses(seed=4), Pulses(seed=4), Pulses(seed=5)
    assert a.edges == b.edges and a.edges != c.edges
    pulses = a.edges[0::2]
    coasts = a.edges[1::2]
    assert len(pulses) >= 10  # over 10 s
    assert all(1.5 <= abs(v) <= 4.0 for _, v in pulses)
    assert all(v1 * v2 < 0 for (_, v1), (_, v2) in zip(pulses, pulses[1:]))
    assert all(v == 0.0 for _, v in coasts)
    for (t_on, _), (t_off, _), (t_next, _) in zip(pulses, coasts, pulses[1:]):
        assert 0.15 <= t_off - t_on <= 0.4 and 0.3 <= t_next - t_off <= 0.8

    def volts(t):
        return a(Observation(t, 0.0, 0.0, 0.0, 0.0))[0]

    assert volts(pulses[1][0] + 0.01) == pulses[1][1]
    assert volts(coasts[1][0] + 0.01) == 0.0


@pytest.mark.parametrize("peak, breaks", [(3.0, False), (5.0, True)])
def test_the_ramp_breaks_the_cart_away_at_the_static_friction(peak, breaks):
    """`ramp` on a rig whose static friction is 1.12 + 1.0 N: the default 3 V peak
    (1.875 N) never moves it; with ramp_peak = 5 V the cart first moves a count under the
    first PWM step above F_s / C1 = 3.39 V (the ramp climbs about 1 V a second, so each step
    of 93.75 mV holds for about 5 periods: the cart moves while that step acts)."""
    from controller.rig import duty_volts
    from twin.scenarios import run_scenario

    p = Params().replace(cart_friction=1.12, stribeck_friction=1.0, ramp_peak=peak)
    _, log = run_scenario("ramp", p, 0, init=(0.0, 0.0, np.pi, 0.0))
    a = log.arrays()
    ramp = a["mode"] == "ramp"  # (a cart that breaks away runs into the rail braking)
    assert np.abs(a["u"][ramp]).max() == pytest.approx(peak, abs=0.1)
    moved = np.flatnonzero(np.abs(a["x_counts"] - a["x_counts"][0]) >= 1)
    assert bool(len(moved)) is breaks
    if breaks:
        static = (p.cart_friction + p.stribeck_friction) / p.motor_gain
        step = duty_volts(1, p.voltage_limit, p.pwm_levels)
        acting = a["u"][moved[0] - 1]  # held since the sample before: the move's volts
        assert static <= acting < static + step
        assert a["u"][moved[0] - 2] == acting  # held a whole period and more


def test_the_pulses_scenario_draws_its_pulses_between_pulse_low_and_pulse_high():
    """controller/params.py's pulse_low and pulse_high (they were literals in
    controller/scenarios.py), capped at excitation_voltage; a low above the high is refused."""
    from controller.params import ParamError
    from controller.scenarios import build_controller, get_scenario

    def programme(params, seed=0):  # the Pulses inside the shield and the wait for rest
        law = build_controller(get_scenario("pulses"), params, seed=seed)
        while not hasattr(law, "edges"):
            law = law.inner
        return law

    p = Params().replace(pulse_low=0.5, pulse_high=1.0)
    pulses = programme(p, seed=3).edges[0::2]
    assert pulses and all(0.5 <= abs(v) <= 1.0 for _, v in pulses)
    capped = Params().replace(pulse_high=10.0, excitation_voltage=3.0)
    assert max(abs(v) for _, v in programme(capped).edges) <= 3.0
    with pytest.raises(ParamError, match="pulse_low = 2 V is above pulse_high = 1 V"):
        Params(pulse_low=2.0, pulse_high=1.0)
