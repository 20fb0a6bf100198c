"""The shadow twin: re-anchored to the measured state, it predicts the rig over its horizon,
and it warns when the model has gone stale."""

from __future__ import annotations

from controller.loop import run
from controller.params import Params
from controller.scenarios import get_scenario
from twin.scenarios import make_rig, twin_controller
from twin.shadow import ShadowTwin


def _hold_with_shadow(rig_params: Params, shadow_params: Params, seconds: float = 12.0):
    scenario = get_scenario("hold")
    rig_params = scenario.base_params(rig_params)
    warnings: list[str] = []
    shadow = ShadowTwin(shadow_params, warn=warnings.append)
    rig = make_rig(scenario, rig_params, seed=2)
    with rig:
        log = run(
            rig, twin_controller(scenario, rig_params), seconds, rig_params, observers=[shadow]
        )
    return shadow, warnings, log


def test_a_shadow_of_the_same_model_follows_a_balancing_rig():
    p = Params()
    shadow, warnings, log = _hold_with_shadow(p, p)
    m = shadow.metrics()
    assert len(shadow.errors) == 23  # every 0.5 s of 12 s, after the first
    assert m["shadow_x_error"] < 0.003 and m["shadow_theta_error"] < 0.1
    assert warnings == []
    assert max(abs(x) for x, _ in shadow.errors) < 0.01, "re-anchored, it does not fall away"


def test_a_stale_shadow_warns_once_with_the_fix():
    p = Params()
    shadow, warnings, _ = _hold_with_shadow(p, p.replace(motor_gain=0.45, cart_friction=1.8))
    assert shadow.metrics()["shadow_x_error"] > 0.004
    assert len(warnings) == 1 and "gone stale" in warnings[0] and "identify.py" in warnings[0]
