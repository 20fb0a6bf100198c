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
        log = run(rig, build_controller(scenario, params, seed=3, duration=seconds), seconds,
                  params)
    return log.arrays(), rig.init


@pytest.mark.parametrize("name, init", [("free", (0.0, 0.0, 2.6, 0.0)), ("chirp", None)])
def test_twin_matches_eq7_replay(name, init):
    params = Params(cart_friction=0.0)
    a, state0 = _twin_run(name, init, params)
    if name == "chirp":
        assert np.abs(a["u"]).max() > 1.0, "the chirp should excite the rig with volts"
    t_ref, ref = replay(params, state0, list(a["t"]), list(a["u"]), t_end=2.0)
    n = len(t_ref)
    assert n >= 99
    x_err = np.abs(a["x"][:n] - ref[:, 0]).max()
    th_err = np.abs(a["theta"][:n] - ref[:, 2]).max()
    assert np.abs(ref[:, 0]).max() > 2e-3, "the cart should move enough to make this a test"
    assert x_err < 1e-3, f"x differs from eq. (7) by {x_err * 1e3:.3f} mm"
    assert th_err < 2e-3, f"theta differs from eq. (7) by {th_err * 1e3:.3f} mrad"
