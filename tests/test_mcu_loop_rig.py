"""The MCU's own loop end to end, in virtual time: hardware.py's SerialRig with ``loop="mcu"``
over a virtual line to the emulator (the Python model) and to the firmware's ELF under simavr,
both in front of the MuJoCo twin. The PC swings the rod up, the MCU's law catches and balances
it; the PC falls silent and the MCU holds the rod, brings the cart to rest and disarms. The
real-time SIGKILL of hardware.py is in tests/test_hardware_realtime.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.loop import run
from controller.metrics import compute_metrics
from controller.pacing import RealTimePacer
from controller.params import Params
from controller.runlog import RunLog
from controller.supervisor import Supervisor
from hardware import protocol as P
from hardware.emulator import EmulatorSetup, Mcu
from hardware.firmware import WATCHDOG_S
from hardware.protocol import Status
from hardware.serial_rig import RigFault, SerialRig
from hardware.virtual import VirtualLink
from tests.fw_targets import make

PARAMS = Params()
HANGING = (0.0, 0.0, math.pi, 0.0)
NEAR_UPRIGHT = (0.0, 0.0, 0.05, 0.0)


def _mcu(target: str, init, events: list):
    def on_event(t, text):
        events.append((t, text))

    if target == "firmware":
        make(["all", "sim"])
        from hardware.emulator.avr import AvrMcu

        return AvrMcu(PARAMS, EmulatorSetup(init), on_event=on_event)
    return Mcu(PARAMS, EmulatorSetup(init), on_event=on_event)


def _lean(theta: float) -> float:
    """theta from upright, wrapped to (-pi, pi] (rad)."""
    return (theta + math.pi) % (2 * math.pi) - math.pi


def _run(target: str, init, loop: str, duration: float) -> tuple[dict, RunLog]:
    mcu = _mcu(target, init, [])
    link = VirtualLink(mcu)
    rig = SerialRig(link, PARAMS, clock=link, loop=loop)
    log, supervisor = RunLog(), Supervisor(PARAMS)
    with rig:
        run(
            rig, supervisor, duration, PARAMS, log, RealTimePacer(PARAMS.control_period, clock=link)
        )
    return compute_metrics(log.arrays(), PARAMS, supervisor.K), log


@pytest.mark.parametrize("target", ["emulator", "firmware"])
def test_the_mcu_catches_the_pcs_swing_up_and_says_so_in_every_reply(target, tmp_path):
    """From hanging: the PC's swing-up (its commands, where the MCU's law is off), the MCU's
    catch; every reply after the ARM reports the MCU's loop."""
    m, log = _run(target, HANGING, "mcu", 14.0)
    assert m["caught_at"] is not None and m["caught_at"] < 9.0, m
    assert not m["fell"] and m["endstop_hits"] == 0 and m["theta_late_max"] < 0.05, m
    flags = np.array([int(f) for f in log.column("flags")])[1:]
    assert ((flags & Status.MCU_LOOP) != 0).all()
    # The MCU's own samples, a period's worth in each row (LOOP_REPORT): 32 ticks of 625 us;
    # none of them its law's as the swing-up starts (the PC's; later its braking near the rail
    # ends is the law's), all of them once it holds the rod.
    ticks, law = (np.array(log.column(c), dtype=float)[2:] for c in ("mcu_ticks", "mcu_law_ticks"))
    assert np.abs(ticks - 32).max() <= 2 and ticks.sum() == pytest.approx(14.0 / 625e-6, rel=0.01)
    t = np.array(log.column("t"), dtype=float)[2:]
    assert (
        law[t < 0.3].sum() == 0
        and (law[t > m["caught_at"] + 1.0] == ticks[t > m["caught_at"] + 1.0]).all()
    )
    lo, mean, hi = (
        np.array(log.column(f"mcu_volts_{k}"), dtype=float) for k in ("min", "mean", "max")
    )
    assert (lo <= mean + 1e-12).all() and (mean <= hi + 1e-12).all() and (hi - lo).max() > 0.5
    from twin.viewing.plots import plot_run  # hardware.py --plot: the MCU's band on the u panel

    assert plot_run(log.arrays(), PARAMS, tmp_path / "run.png", "mcu").stat().st_size > 10_000


@pytest.mark.parametrize("target", ["emulator", "firmware"])
def test_the_mcus_loop_hunts_less_than_the_pcs_50_hz_loop(target):
    """Holding from near upright, 20 s each, the same physics and friction: the cart's hunting
    (half its range over the last 10 s) is smaller with the MCU's law (6.1 cm on the emulator,
    6.4 cm on the ELF) than with the PC's (7.4 cm, 7.6 cm), and neither is near the stops."""
    hunting = {}
    for loop in ("pc", "mcu"):
        m, log = _run(target, NEAR_UPRIGHT, loop, 20.0)
        assert not m["fell"] and m["endstop_hits"] == 0, (loop, m)
        flags = np.array([int(f) for f in log.column("flags")])[1:]
        assert ((flags & Status.MCU_LOOP) != 0).all() == (loop == "mcu")
        hunting[loop] = m["hunting_amplitude"]
    assert 0.03 < hunting["mcu"] < hunting["pc"] - 0.005, hunting


@pytest.mark.parametrize("target", ["emulator", "firmware"])
def test_a_pc_that_falls_silent_leaves_the_rod_up_for_the_hold_then_the_cart_rests(target):
    """Balancing in the MCU's loop, the PC stops mid-run (no close, no DISARM: as if killed).
    The MCU reports each step; the rod stays within 0.05 rad of upright for the hold
    (mcu_hold_time, 3 s); then it brakes the cart, stops it inside the rail and disarms."""
    events: list[tuple[float, str]] = []
    mcu = _mcu(target, NEAR_UPRIGHT, events)
    link = VirtualLink(mcu)
    rig = SerialRig(link, PARAMS, clock=link, loop="mcu")
    rig.connect()
    rig.stop = lambda: None  # killed after its last period: not even the run's end disarms
    run(
        rig,
        Supervisor(PARAMS),
        3.0,
        PARAMS,
        RunLog(),
        RealTimePacer(PARAMS.control_period, clock=link),
    )
    silent_from = link.now()
    states = []
    while link.now() < silent_from + 6.0:
        link.sleep_until(link.now() + 0.02)
        states.append((link.now(), *mcu.rig.state()))
    t, x, x_dot, theta, _ = np.array(states).T

    def when(text: str) -> float:
        (at,) = [at for at, e in events if e.startswith(text)]
        return at

    lost, rest, fault = when("pc lost"), when("resting"), when("fault WATCHDOG")
    hold = PARAMS.mcu_hold_time
    assert silent_from < lost <= silent_from + 0.1 + 0.002
    assert rest - lost == pytest.approx(hold, abs=0.002)
    assert 0 < fault - rest <= PARAMS.mcu_rest_time
    held = (t > lost) & (t < rest)
    assert np.abs([_lean(a) for a in theta[held]]).max() < 0.05, "the rod stayed up"
    after = t > fault + 2.0
    assert np.abs(x[after]).max() < PARAMS.x_limit - PARAMS.brake_zone, "inside the rail"
    assert np.abs(x_dot[after]).max() < 0.01, "the cart is at rest"
    assert "disarmed by fault" in [e for _, e in events]


def test_the_pc_stops_its_run_when_the_mcu_says_it_lost_it():
    """A PC that paused past the watchdog's WATCHDOG_S (its process stopped) finds the MCU
    holding the rod alone: it stops with a message that says so, rather than steering a rod
    it no longer owns."""
    mcu = Mcu(PARAMS, EmulatorSetup(NEAR_UPRIGHT))
    link = VirtualLink(mcu)
    rig = SerialRig(link, PARAMS, clock=link, loop="mcu")
    rig.connect()
    rig.write(0.0)
    rig.read()
    link.sleep_until(link.now() + WATCHDOG_S + 0.05)
    with pytest.raises(RigFault, match="lost this PC.*holding the rod"):
        rig.read()
    assert not mcu.firmware.armed and mcu.firmware.duty == 0


def test_a_law_the_firmware_does_not_hold_is_refused_with_what_to_do():
    mcu = Mcu(PARAMS, EmulatorSetup(NEAR_UPRIGHT))
    link = VirtualLink(mcu)
    other = PARAMS.replace(dither_amplitude=PARAMS.dither_amplitude * 0.8)
    rig = SerialRig(link, other, clock=link, loop="mcu")
    rig.connect()
    with pytest.raises(RigFault, match="refused to close the loop.*PARAMS="):
        rig.write(0.0)
    assert not mcu.firmware.armed


def test_v1_1_firmware_runs_the_pcs_loop_and_refuses_the_mcus_by_name():
    """Old firmware (VERSION_REPLY minor 1, no LOOP_SELECT): the PC's loop runs as before; the
    MCU's loop is refused at connect, before anything is armed."""
    for loop, works in (("pc", True), ("mcu", False)):
        mcu = Mcu(PARAMS, EmulatorSetup(NEAR_UPRIGHT))
        handle = mcu.firmware.handle

        def v1_1(frame, now, us, handle=handle):
            if frame.type == P.MsgType.LOOP_SELECT:
                return None  # v1.1: an unknown type, rejected
            if frame.type == P.MsgType.VERSION_REQUEST:
                return P.version_reply(frame.seq, 1, 1, PARAMS.pwm_levels)
            return handle(frame, now, us)

        mcu.firmware.handle = v1_1
        link = VirtualLink(mcu)
        rig = SerialRig(link, PARAMS, clock=link, loop=loop)
        if works:
            rig.connect()
            assert rig.version == (1, 1)
            rig.write(1.0)
            assert mcu.firmware.armed and mcu.firmware.duty != 0
            rig.close()
        else:
            with pytest.raises(RigFault, match="v1.1, which has no LOOP_SELECT.*--loop pc"):
                rig.connect()
            assert not mcu.firmware.armed
