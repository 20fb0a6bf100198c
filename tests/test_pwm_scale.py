"""The PWM's full scale has one home (controller.rig.pwm_period), and the firmware holds it:
under simavr, the share of each PWM period the ELF's pin is high, for a commanded duty d, is
what the PC, the twin and both emulators convert d to (controller.rig.duty_volts). The pin is
the witness, timed in CPU cycles by the harness, not the duty the firmware was asked for."""

from __future__ import annotations

import ctypes

import pytest

from controller.params import Params
from controller.rig import duty_volts, quantise_volts
from hardware import protocol as P
from hardware.protocol import Status
from tests.fw_targets import AvrTarget

DUTIES = [1, 37, 128, 200, 254, 255]


def _high_and_period(mcu: AvrTarget) -> tuple[list[int], list[int]]:
    """From the bridge trace: the PWM pin's high stretches under INA (cycles), and the spans
    between their rising edges (one PWM period each)."""
    n = 8192
    cycles, bits = (ctypes.c_uint64 * n)(), (ctypes.c_uint8 * n)()
    got = mcu.lib.fwsim_bridge_trace(mcu.sim, cycles, bits, n)
    trace = [(cycles[i], bits[i] & 1, bits[i] >> 1 & 1, bits[i] >> 2 & 1) for i in range(got)]
    rises, highs = [], []
    for (c, ina, inb, pwm), (c_next, *_) in zip(trace, trace[1:]):
        if ina and not inb and pwm:
            rises.append(c)
            highs.append(c_next - c)
    periods = [b - a for a, b in zip(rises, rises[1:])]
    return highs[1:-1], periods  # the first and last may be cut by the change of command


@pytest.mark.parametrize("duty", DUTIES)
def test_the_elfs_pin_is_high_for_the_share_of_each_period_the_pc_converts_the_duty_to(duty):
    mcu = AvrTarget()
    mcu.wait(0.001)
    status, faults, _ = mcu.request(P.arm(1)).fields()
    assert status & Status.ARMED and faults == 0
    mcu.lib.fwsim_trace_bridge(mcu.sim, 1)
    assert mcu.request(P.motor_command(2, duty)).fields()[2] == duty
    mcu.wait(0.003)  # about 20 periods of 7.2 kHz
    highs, periods = _high_and_period(mcu)
    if duty == 255:  # 255 of 256 counts high: the low count separates the pulses still
        assert len(periods) >= 15
    # The harness sees a pin's change within a cycle or so: each width within 1 cycle of its
    # median, and the medians are the counts (8 cycles each).
    high, period = sorted(highs)[len(highs) // 2], sorted(periods)[len(periods) // 2]
    assert len(highs) >= 15 and all(abs(h - high) <= 1 for h in highs)
    assert all(abs(t - period) <= 1 for t in periods)
    share = high / period
    p = Params()
    assert share == duty_volts(duty, 1.0, p.pwm_levels)  # exact: both are d/256
    assert duty_volts(duty, p.voltage_limit, p.pwm_levels) == p.voltage_limit * share
    assert mcu.avr.TIMER2_COUNTS * 8 == period  # clk/8: the emulator's volts use it


def test_the_largest_request_is_the_largest_duty_a_step_short_of_the_supply():
    p = Params()
    u, duty = quantise_volts(p.voltage_limit, p.voltage_limit, p.pwm_levels)
    assert duty == p.pwm_levels == 255 and u == p.voltage_limit * 255 / 256
