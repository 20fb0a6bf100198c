"""twin/envs/realtime.py in virtual time: the real-time environment over a SerialRig to the
emulated MCU (hardware/virtual.py), its automatic reset and its failures."""

from __future__ import annotations

import math

import pytest

from controller.pacing import RealTimePacer
from controller.params import Params
from hardware.emulator import EmulatorSetup, Mcu
from twin.envs.realtime import RealTimeRigEnv
from hardware.serial_rig import SerialRig
from hardware.virtual import VirtualLink


def _env(
    params: Params, init, events: list | None = None, **kwargs
) -> tuple[RealTimeRigEnv, VirtualLink, SerialRig]:
    """The environment over a SerialRig to the emulated MCU; its events into ``events``."""
    seen = events if events is not None else []
    link = VirtualLink(Mcu(params, EmulatorSetup(init), on_event=lambda t, e: seen.append((t, e))))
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
    link = VirtualLink(Mcu(stuck, EmulatorSetup((0.2, 0.0, math.pi, 0.0))))
    rig = SerialRig(link, params, clock=link)
    rig.connect()
    env = RealTimeRigEnv(
        rig, params, settle_timeout=5.0, pacer=RealTimePacer(params.control_period, clock=link)
    )
    with pytest.raises(RuntimeError, match="did not settle within 10 mm of the middle"):
        env.reset()
    assert link.mcu.volts() == 0.0
    rig.close()


def test_an_agent_may_think_between_episodes_for_as_long_as_it_likes():
    """Between episodes a learner updates its policy, for seconds. An episode is a run: it
    ends at its time limit at 0 V and disarmed (P2a), so the MCU's watchdog
    (hardware.firmware.WATCHDOG_S) does not trip in the pause, and the next reset arms again
    (P2). Before this, the pause latched WATCHDOG and the next reset stopped with a
    RigFault."""
    params, events = Params().replace(rod_damping=0.01), []
    env, link, rig = _env(params, (0.05, 0.0, math.pi, 0.0), events, time_limit=0.4)
    fw = link.mcu.firmware
    for episode in range(3):
        env.reset()
        for _ in range(20):
            *_, truncated, _ = env.step([2.0])
        assert truncated
        assert not fw.armed and fw.duty == 0  # disarmed at 0 V at the limit
        link.sleep_until(link.now() + 2.0)  # the learner's update: 2 s of silence
        assert not fw.faults, (episode, fw.faults)
    arming = [text for _, text in events if text.startswith(("armed", "disarmed"))]
    assert arming == ["armed", "disarmed"] * 3, arming
    env.close()
    rig.close()


def test_a_pause_inside_an_episode_is_stopped_by_the_watchdog_and_the_reset_says_so():
    """The watchdog is the rig's own safety: an agent that stops calling step mid-episode
    has the motor stopped hardware.firmware.WATCHDOG_S after its last command; the next reset
    warns with the fault, its ARM clears it (D3), and the new episode runs."""
    from hardware.serial_rig import FaultBeforeRunWarning

    params = Params().replace(rod_damping=0.01)
    env, link, rig = _env(params, (0.05, 0.0, math.pi, 0.0), time_limit=0.4)
    fw = link.mcu.firmware
    env.reset()
    env.step([2.0])
    link.sleep_until(link.now() + 0.5)  # the agent stalls mid-episode
    assert fw.duty == 0 and fw.faults  # the watchdog stopped the motor
    with pytest.warns(FaultBeforeRunWarning) as said:
        env.reset()
    texts = [str(w.message) for w in said]
    assert any("ended in a fault" in t and "WATCHDOG" in t for t in texts), texts
    assert fw.armed and not fw.faults
    for _ in range(20):
        *_, truncated, _ = env.step([2.0])
    assert truncated and not fw.armed
    env.close()
    rig.close()


def test_a_new_run_cannot_begin_while_one_is_armed():
    """begin_run re-opens the ARM only after stop(): an armed run is never armed twice."""
    params = Params().replace(rod_damping=0.01)
    _, link, rig = _env(params, (0.0, 0.0, math.pi, 0.0))
    rig.read()
    rig.write(0.0)  # the run's ARM
    assert link.mcu.firmware.armed
    with pytest.raises(RuntimeError, match="call stop"):
        rig.begin_run()
    rig.stop()
    rig.begin_run()
    rig.write(0.0)
    assert link.mcu.firmware.armed  # armed again, by the new run's first command
    rig.close()


def test_an_episode_shorter_than_a_period_is_refused_and_close_after_a_pause_keeps_the_rig():
    """A time limit under one period would arm the MCU at reset and never reach the limit's
    stop: it is refused up front. close() after a pause that the watchdog stopped warns, keeps
    the port open, and the next reset runs an episode."""
    from controller.rig import FaultBeforeRunWarning

    params = Params().replace(rod_damping=0.01)
    with pytest.raises(ValueError, match="shorter than one control period"):
        _env(params, (0.0, 0.0, math.pi, 0.0), time_limit=0.01)
    env, link, rig = _env(params, (0.05, 0.0, math.pi, 0.0), time_limit=0.4)
    env.reset()
    env.step([2.0])
    link.sleep_until(link.now() + 0.5)  # the watchdog stops the motor
    with pytest.warns(FaultBeforeRunWarning, match="WATCHDOG"):
        env.close()
    assert rig.ser is not None and not link.mcu.firmware.armed
    with pytest.warns(FaultBeforeRunWarning):
        env.reset()
    for _ in range(20):
        *_, truncated, _ = env.step([2.0])
    assert truncated and not link.mcu.firmware.armed
    rig.close()
