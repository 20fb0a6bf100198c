"""Protocol v1.2 conformance: the MCU's own loop (hardware/PROTOCOL.md, rules L1-L9), on every
MCU implementation (tests/fw_targets.py): the Python model, the emulator, the C core on this
PC and the firmware ELF under simavr.

The rules on who closes the loop, the watchdog and the status bits run on all four. Those that
need the rod placed upright (the law's own duty, the hold after the PC is lost, the rest and
the disarm) run where the test places the encoders: the model, the C core and the ELF, whose
encoder pins are driven edge by edge. The emulator's counts are its twin's, which hangs; it
balances a real rod in tests/test_mcu_loop_rig.py.

The expected duties come from controller/mcu_law.py's McuLoop on the same counts (the one
reference, itself held to python-control's design in tests/test_mcu_law.py), and the law's
identity from its Deployment: the firmware's build computed its own from its generated tables.
"""

from __future__ import annotations

import pytest

from controller.mcu_law import STILL_TICKS, TICK_S, McuLoop
from hardware import protocol as P
from hardware.firmware import WATCHDOG_S
from hardware.protocol import Fault, Loop, MsgType, Status
from tests.fw_targets import DEPLOYMENT, TARGETS
from tests.test_conformance import armed, bad_frames

LAW = DEPLOYMENT.law
IDENT = DEPLOYMENT.ident()
UP = LAW.turn // 2  # the rod's count upright (0 hanging)
PLACED = [name for name in TARGETS if name != "emulator"]


@pytest.fixture(params=list(TARGETS))
def mcu(request):
    return TARGETS[request.param]()


@pytest.fixture(params=PLACED)
def placed(request):
    return TARGETS[request.param]()


def select(mcu, loop: int = Loop.MCU, ident: int = IDENT, seq: int = 7) -> P.Frame:
    reply = mcu.request(P.loop_select(seq, loop, ident))
    assert reply is not None and reply.type == MsgType.ACK and reply.seq == seq
    return reply


def status(mcu, seq: int = 40) -> Status:
    """The status of a STATE_REPLY now (a STATE_REQUEST: it feeds the watchdog only while the
    PC is linked in the MCU's loop)."""
    mcu.wait(mcu.queued_s() + mcu.reply_s)
    mcu.replies()
    return Status(mcu.request(P.state_request(seq)).fields()[3])


def law_duty(x: int, c: int) -> int:
    """The reference's duty for counts that stand still at (x, c)."""
    return McuLoop(LAW).step(x, c)[0]


def upright(mcu, x: int = 100, lean: int = 20):
    """The cart at ``x`` counts and the rod ``lean`` counts from upright, armed, the MCU's loop
    selected; returns the law's duty there."""
    mcu.set_cart(x)
    mcu.set_rod(UP + lean)
    armed(mcu)
    assert select(mcu).fields()[0] & Status.MCU_LOOP
    return law_duty(x, UP + lean)


# --- L1, L2: LOOP_SELECT ---------------------------------------------------------------------
def test_L1_the_mcu_loop_is_taken_only_armed_and_for_the_law_it_holds(mcu):
    assert not select(mcu).fields()[0] & Status.MCU_LOOP, "disarmed: refused"
    armed(mcu)
    st, faults, duty = select(mcu, ident=IDENT ^ 0x0100).fields()
    assert not st & Status.MCU_LOOP and faults == 0, "another law's identity: refused"
    st = select(mcu).fields()[0]
    assert st & Status.MCU_LOOP and st & Status.ARMED and not st & Status.PC_LOST
    assert status(mcu) & Status.MCU_LOOP, "every reply says who closes the loop"


def test_L2_a_loop_byte_other_than_pc_or_mcu_is_a_rejected_frame(mcu):
    armed(mcu)
    assert mcu.request(P.loop_select(3, 2, IDENT)) is None
    assert not status(mcu) & Status.MCU_LOOP
    mcu.send(bad_frames(10))  # with the loop byte 2, the 11th rejected frame
    assert mcu.request(P.state_request(5)).fields()[4] & Fault.FRAMING_STORM


# --- L3, L4: who drives the motor ---------------------------------------------------------------
def test_L3_where_the_law_is_off_the_pcs_command_drives(mcu):
    armed(mcu)  # the rod hangs: outside the switch angle, the law is off
    select(mcu)
    assert mcu.request(P.motor_command(8, 120)).fields()[2] == 120
    mcu.wait(2 * TICK_S)
    assert mcu.duty == 120
    assert mcu.request(P.motor_command(9, -60)).fields()[2] == -60


def test_L4_with_the_rod_up_the_law_drives_bit_for_bit(placed):
    for x, lean in ((100, 20), (-700, -35), (0, 0)):
        want = upright(placed, x, lean)
        placed.wait(4 * TICK_S)
        assert placed.duty == want, (x, lean)
        ack = placed.request(P.motor_command(11, 200))
        assert ack.fields()[2] == want, "a PC's command does not override the law"
        placed.wait(4 * TICK_S)
        assert placed.duty == want
        placed.request(P.disarm(12))
    assert want == 0 and law_duty(100, UP + 20) != 0, "the cases are not all 0"


# --- L5-L7: the watchdog in the MCU's loop, and surviving the PC -------------------------------
def test_L5_in_the_mcus_loop_any_request_feeds_the_watchdog(mcu):
    armed(mcu)
    select(mcu)
    for k in range(10):  # 5 WATCHDOG_S of STATE_REQUESTs only, each half of it apart
        mcu.wait(WATCHDOG_S / 2)
        st = status(mcu, seq=k)
        assert st & Status.ARMED and st & Status.MCU_LOOP and not st & Status.PC_LOST, k


def test_L6_silence_leaves_the_rod_to_the_mcu_which_holds_it_then_rests_and_disarms(placed):
    mcu = placed
    want = upright(mcu)
    mcu.wait(WATCHDOG_S - 0.01)
    assert not status(mcu) & Status.PC_LOST, "silence short of WATCHDOG_S is not a loss"
    heard = mcu.now  # the last request's 0x00 was in just before its reply
    mcu.wait(WATCHDOG_S + 0.01)
    st = status(mcu)
    assert st & Status.PC_LOST and st & Status.ARMED and not st & Status.RESTING
    assert mcu.duty == want, "the MCU holds the rod with its law"
    hold_s = DEPLOYMENT.hold * TICK_S
    t_rest = None
    while mcu.now < heard + WATCHDOG_S + hold_s + 0.5:
        mcu.wait(0.02)
        st = status(mcu)  # these requests no longer feed anything: the PC is lost
        if st & Status.RESTING:
            t_rest = mcu.now
            break
        assert st & Status.PC_LOST and mcu.duty == want
    assert t_rest is not None, "the hold never ended"
    assert heard + WATCHDOG_S + hold_s - 0.01 <= t_rest <= heard + WATCHDOG_S + hold_s + 0.05
    assert mcu.duty == 0, "standing still, the rest brakes with duty 0"
    st = Status(0)
    while mcu.now < t_rest + 0.5 and not st & Status.FAULT:
        mcu.wait(0.01)
        reply = mcu.request(P.state_request(60))
        st, faults = Status(reply.fields()[3]), Fault(reply.fields()[4])
    assert faults == Fault.WATCHDOG and not st & (Status.ARMED | Status.MCU_LOOP)
    assert mcu.now - t_rest <= STILL_TICKS * TICK_S + 0.05, "at rest, it disarms in time"
    assert not select(mcu).fields()[0] & Status.MCU_LOOP, "disarmed: refused"


def test_L7_a_rod_that_falls_during_the_hold_ends_it_at_once(placed):
    mcu = placed
    upright(mcu)
    mcu.wait(WATCHDOG_S + 0.05)
    assert status(mcu) & Status.PC_LOST
    mcu.set_rod(0)  # it fell: the law is off
    mcu.wait(2 * TICK_S)
    st = status(mcu)
    assert st & Status.RESTING and st & Status.ARMED


def test_L8_loop_select_pc_takes_it_back_with_the_pcs_duty_but_not_once_the_pc_was_lost(mcu):
    armed(mcu)
    select(mcu)
    mcu.request(P.motor_command(5, 90))
    st, _, duty = select(mcu, loop=Loop.PC).fields()
    assert not st & Status.MCU_LOOP and duty == 90
    mcu.wait(WATCHDOG_S + 0.01)  # the PC's loop again: STATE_REQUESTs do not feed the watchdog
    assert status(mcu) & Status.FAULT
    armed(mcu)
    select(mcu)
    mcu.wait(WATCHDOG_S + 0.05)  # lost: the MCU finishes what it began
    st = select(mcu, loop=Loop.PC).fields()[0]
    assert st & Status.MCU_LOOP and st & Status.PC_LOST


def test_L9_disarm_and_every_fault_end_the_mcus_loop(mcu):
    armed(mcu)
    select(mcu)
    assert not mcu.request(P.disarm(3)).fields()[0] & Status.MCU_LOOP
    armed(mcu)
    assert not status(mcu) & Status.MCU_LOOP, "a new ARM starts with the PC's loop"
    select(mcu)
    mcu.send(bad_frames(11))  # a framing storm latches
    st = status(mcu)
    assert st & Status.FAULT and not st & (Status.MCU_LOOP | Status.ARMED)


def report(mcu, seq: int = 50) -> tuple[int, int, int, int, int]:
    reply = mcu.request(P.loop_report_request(seq))
    assert reply is not None and reply.type == MsgType.LOOP_REPORT and reply.seq == seq
    return reply.fields()


def test_L10_the_loop_report_gives_every_tick_since_the_last_one(placed):
    """LOOP_REPORT: the armed ticks since the last report (or the ARM), the applied duty's
    range and sum over them, and how many the MCU's law drove: its own 1600 samples a second,
    summed for the PC's 50 Hz."""
    mcu = placed
    want = upright(mcu)
    report(mcu)  # from here
    mcu.wait(0.02)
    ticks, low, high, total, law = report(mcu, 51)
    # the 20 ms, and the line's time of the reply before and the request after (the ELF's)
    assert 0.02 / TICK_S - 1 <= ticks <= (0.02 + mcu.reply_s + 0.001) / TICK_S + 1
    assert low == high == want and total == ticks * want and law == ticks
    mcu.request(P.disarm(9))
    mcu.set_rod(0)
    armed(mcu)  # the PC's loop: its duty, none of it the law's
    mcu.request(P.motor_command(10, -77))
    report(mcu, 52)
    mcu.wait(0.01)
    ticks, low, high, total, law = report(mcu, 53)
    assert ticks >= 15 and low == high == -77 and total == -77 * ticks and law == 0


def test_L10_a_report_while_disarmed_counts_nothing(mcu):
    mcu.wait(0.01)
    assert report(mcu) == (0, 0, 0, 0, 0)


def test_L10_in_the_pcs_loop_the_report_counts_the_firmwares_ticks_not_its_callers(mcu):
    """5 WATCHDOG_S (0.5 s) armed in the PC's loop: a tick every 625 us (800) on every target,
    however often the caller lets time pass (the emulator counted its update calls; an
    outside review found it). The ELF's count also holds the line's time of the reports (a
    few ticks)."""
    armed(mcu)
    mcu.request(P.motor_command(3, 40))
    report(mcu)
    start = mcu.now
    for k in range(10):  # commands keep the watchdog fed
        mcu.wait(WATCHDOG_S / 2)
        mcu.request(P.motor_command(60 + k, 40))
    ticks, low, high, total, law = report(mcu, 51)
    elapsed = mcu.now - start
    assert elapsed / TICK_S - 2 <= ticks <= (elapsed + 0.002) / TICK_S + 2, (ticks, elapsed)
    assert low == high == 40 and total == 40 * ticks and law == 0
