"""The firmware's CPU budget with its law running (hardware/emulator/budget.py), in AVR time
under simavr: the safety tick and the main loop keep room at the cart's top speed with the
PC's traffic, and a flood past what the main loop can take ends in a latched storm (motor off,
disarmed)."""

from __future__ import annotations

import pytest

from hardware.emulator import budget
from hardware.protocol import Fault
from tests.fw_targets import make


@pytest.fixture(scope="module")
def table():
    make(["all", "sim"])
    return budget.table(1.0)


def test_at_top_speed_the_law_leaves_the_tick_and_the_main_loop_room(table):
    fast = table["mcu loop, 50 Hz, top speed"]
    assert fast.faults == Fault(0) and fast.replies_per_s == pytest.approx(100, abs=2)
    assert fast.tick_longest < 0.75 * fast.tick_cycles, "the tick ends well within its period"
    assert fast.tick_mean < 0.5 * fast.tick_cycles
    assert fast.idle_share > 0.3, "the main loop idles a third of the time"
    law = table["mcu loop, 50 Hz"].tick_mean - table["pc loop, 50 Hz"].tick_mean
    assert 500 < law < 0.25 * fast.tick_cycles, f"the law costs {law:.0f} cycles a tick"


def test_a_flood_with_the_cart_still_is_answered_in_the_pcs_loop(table):
    b = table["pc loop, flood"]
    assert b.faults == Fault(0) and b.replies_per_s > 600, b


def test_a_flood_the_main_loop_cannot_take_is_a_safe_stop(table):
    """A full line of requests outruns the main loop with the cart at top speed in either loop,
    and with the MCU's law running even with the cart still (the law's ticks leave it too
    little time); the bytes it loses are rejected frames, and the storm stops the motor."""
    for case in ("mcu loop, flood", "pc loop, flood, top speed", "mcu loop, flood, top speed"):
        b = table[case]
        assert b.faults == Fault.FRAMING_STORM, (case, b)  # lost bytes: rejected frames
    assert table["idle"].idle_share == pytest.approx(1.0, abs=0.01)
