"""hardware/gym_env.py in virtual time: the real-time environment over a SerialRig to the
emulated MCU (hardware/virtual.py), its automatic reset and its failures."""

from __future__ import annotations

import math

import pytest

from controller.pacing import RealTimePacer
from controller.params import Params
from hardware.emulator import Mcu
from hardware.emulator.faults import parse_faults
from hardware.gym_env import RealTimeRigEnv
from hardware.serial_rig import SerialRig
from hardware.virtual import VirtualLink


def _env(params: Params, init, **kwargs) -> tuple[RealTimeRigEnv, VirtualLink, SerialRig]:
    link = VirtualLink(Mcu(params, init, 0, parse_faults("")))
    rig = SerialRig(link, params, clock=link)
    rig.connect()
    pacer = RealTimePacer(params.control_period, clock=link)
    return RealTimeRigEnv(rig, params, pacer=pacer, **kwargs), link, rig


@pytest.mark.parametrize("x0", [-0.3, 0.12])
def test_reset_centres_the_cart_and_waits_for_the_rod_to_hang_still(x0):
    params = Params().replace(rod_damping=0.01)
    env, link, rig = _env(params, (x0, 0.0, math.pi, 0.0), time_limit=1.0)
    for _ in range(2):
        obs, _ = env.reset()
        x, x_dot, theta, theta_dot = rig_state = link.mcu.rig.state()
        assert abs(obs[0]) < 0.01 and abs(x) < 0.011 and abs(x_dot) < 0.01, rig_state
        assert abs(theta_dot) < 0.05 and abs(abs(obs[2]) - math.pi) < 0.02
        steps = [env.step([3.0]) for _ in range(50)]
        assert [s[3] for s in steps] == [False] * 49 + [True]  # truncated at 1 s
        assert steps[-1][0][0] > 0.05  # 3 V drove it toward +X
        with pytest.raises(RuntimeError, match="call reset"):
            env.step([0.0])
    env.close()
    assert link.mcu.volts() == 0.0
    rig.close()


def test_a_cart_that_cannot_reach_the_middle_is_a_clear_error_at_0_V():
    params = Params().replace(rod_damping=0.01)
    stuck = params.replace(cart_friction=20.0)  # the emulated rack holds the cart
    link = VirtualLink(Mcu(stuck, (0.2, 0.0, math.pi, 0.0), 0, parse_faults("")))
    rig = SerialRig(link, params, clock=link)
    rig.connect()
    env = RealTimeRigEnv(
        rig, params, settle_timeout=5.0, pacer=RealTimePacer(params.control_period, clock=link)
    )
    with pytest.raises(RuntimeError, match="did not settle within 10 mm of the middle"):
        env.reset()
    assert link.mcu.volts() == 0.0
    rig.close()
