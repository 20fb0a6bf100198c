"""The shadow twin: re-anchored to the measured state, it predicts the rig over its horizon,
and it warns when the model has gone stale."""

from __future__ import annotations

from controller.loop import run
from controller.params import Params
from controller.scenarios import get_scenario
from twin.scenarios import make_rig, twin_controller
from twin.fitting.compare import X_GATE, X_HORIZON
from twin.fitting.shadow import ShadowTwin


def _hold_with_shadow(rig_params: Params, shadow_params: Params, seconds: float = 12.0):
    warnings: list[str] = []
    shadow = ShadowTwin(shadow_params, warn=warnings.append)
    _, _, log = _hold_with_shadow_of(shadow, rig_params, seconds)
    return shadow, warnings, log


def test_a_shadow_of_the_same_model_follows_a_balancing_rig():
    p = Params()
    shadow, warnings, log = _hold_with_shadow(p, p)
    m = shadow.metrics()
    assert len(shadow.errors) == round(12.0 / X_HORIZON) - 1  # every horizon, after the first
    assert m["shadow_x_error"] < 0.003 and m["shadow_theta_error"] < 0.1
    assert warnings == []
    assert max(abs(x) for x, _ in shadow.errors) < 0.01, "re-anchored, it does not fall away"


def test_a_stale_shadow_warns_once_with_the_fix():
    p = Params()
    shadow, warnings, _ = _hold_with_shadow(p, p.replace(motor_gain=0.45, cart_friction=1.8))
    assert shadow.metrics()["shadow_x_error"] > X_GATE
    assert len(warnings) == 1 and "gone stale" in warnings[0] and "identify.py" in warnings[0]


def test_the_shadow_compiles_its_model_before_the_run_not_at_its_first_period(monkeypatch):
    """Compiling the model at the first period held hardware.py's second command past the MCU's
    watchdog on a busy PC: the shadow's twin is built when the shadow is, and no period of
    the run builds another (a SimRig built during the run fails this test)."""
    import twin.fitting.shadow as shadow_module

    shadow = ShadowTwin(Params())
    built = shadow.rig
    assert built is not None and shadow.state() == (0.0, 0.0, 0.0, 0.0)

    def no_build(*args, **kwargs):
        raise AssertionError("the shadow built a twin during the run")

    monkeypatch.setattr(shadow_module, "SimRig", no_build)
    _, _, log = _hold_with_shadow_of(shadow, Params(), seconds=1.2)
    assert shadow.rig is built and len(shadow.errors) == 2 and len(log.column("t")) == 60


def _hold_with_shadow_of(shadow: ShadowTwin, rig_params: Params, seconds: float):
    scenario = get_scenario("hold")
    rig_params = scenario.base_params(rig_params)
    rig = make_rig(scenario, rig_params, seed=2)
    with rig:
        log = run(
            rig, twin_controller(scenario, rig_params), seconds, rig_params, observers=[shadow]
        )
    return shadow, [], log
