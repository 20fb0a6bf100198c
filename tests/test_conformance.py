"""Protocol v1.2 conformance: every rule of hardware/PROTOCOL.md, each test named by the rule
it checks (F framing, M messages, D duties, T timing, E encoders; L, the MCU's loop, in
tests/test_conformance_loop.py), run against every MCU implementation: the Python model, the
emulator, the C core on this PC and the firmware ELF under simavr (tests/fw_targets.py)."""

from __future__ import annotations

import pytest

from hardware import protocol as P
from hardware.firmware import WATCHDOG_S
from hardware.protocol import Fault, MsgType, Status
from tests.fw_targets import TARGETS, X_LIMIT

ALL = list(TARGETS)


@pytest.fixture(params=ALL)
def mcu(request):
    return TARGETS[request.param]()


def armed(mcu):
    ack = mcu.request(P.arm(1))
    assert ack.fields()[0] & Status.ARMED
    return mcu


def bad_frames(n: int) -> bytes:
    """``n`` frames that fail their CRC (a flipped bit in a valid STATE_REQUEST)."""
    good = bytearray(P.state_request(9))
    good[3] ^= 0x40
    return bytes(good) * n


# --- F: framing ---------------------------------------------------------------------------
def test_F1_documented_examples_are_answered_byte_for_byte(mcu):
    """PROTOCOL.md byte examples: ARM seq 1 and MOTOR_COMMAND seq 8 duty -100 give the
    documented ACK of seq 8 (ARMED + MOTOR_ON, duty -100)."""
    mcu.request(P.arm(1))
    mcu.replies()
    mcu.send(bytes.fromhex("08 01 02 08 9c ff e2 bc 00"))
    mcu.wait(mcu.reply_s + 0.001)
    documented = P.StreamDecoder().feed(bytes.fromhex("05 01 82 08 03 05 9c ff 48 cc 00"))
    assert mcu.replies() == documented


def test_F2_an_over_long_run_is_one_rejected_frame_and_the_next_decodes(mcu):
    armed(mcu)
    mcu.send(b"\x11" * 45 + b"\x00")  # 45 bytes without a delimiter
    reply = mcu.request(P.state_request(5))
    assert reply is not None and reply.seq == 5
    mcu.send(bad_frames(9))  # 1 + 9 = 10 rejected: no storm yet
    assert not mcu.request(P.state_request(6)).fields()[4] & Fault.FRAMING_STORM
    mcu.send(bad_frames(1))  # the 11th
    assert mcu.request(P.state_request(7)).fields()[4] & Fault.FRAMING_STORM


def test_F3_empty_frames_are_nothing(mcu):
    armed(mcu)
    mcu.send(b"\x00" * 50)
    reply = mcu.request(P.state_request(3))
    assert reply.fields()[4] == 0 and reply.fields()[3] & Status.ARMED


@pytest.mark.parametrize(
    "body",
    [b"\x02\x01\x07", b"\x01\x55\x07", b"\x01\x02\x07\x05"],
    ids=["version-2", "unknown-type", "wrong-length"],
)
def test_F4_rejected_frames_get_no_reply(mcu, body):
    from cobs import cobs

    frame = cobs.encode(body + P.crc16(body).to_bytes(2, "little")) + b"\x00"
    assert mcu.request(frame) is None
    assert mcu.request(bad_frames(1)) is None


def test_F5_seq_is_echoed(mcu):
    for seq in (0, 1, 77, 255):
        assert mcu.request(P.state_request(seq)).seq == seq


# --- M: messages ----------------------------------------------------------------------------
def test_M1_state_reply_carries_counts_clock_and_flags(mcu):
    mcu.set_cart(1234)
    reply = mcu.request(P.state_request(2))
    assert reply.type == MsgType.STATE_REPLY
    x, theta, t_us, status, faults = reply.fields()
    assert x == 1234 or (mcu.name == "emulator" and abs(x - 1234) <= 1)
    assert status & Status.BOOTED and faults == 0


def test_M2_duty_range_is_checked_not_clipped(mcu):
    armed(mcu)
    assert mcu.request(P.motor_command(2, 255)).fields()[2] == 255
    assert mcu.request(P.motor_command(3, -255)).fields()[2] == -255
    assert mcu.request(P.motor_command(4, 256)) is None, "out of range must be rejected"
    assert mcu.duty == -255, "a rejected command changes nothing"
    mcu.send(bad_frames(10))  # 256 counted as the 1st rejected frame
    assert mcu.request(P.state_request(5)).fields()[4] & Fault.FRAMING_STORM


def test_M3_reply_types_sent_to_the_mcu_are_ignored(mcu):
    armed(mcu)
    for k in range(12):  # not answered, and not counted as bad
        mcu.request(P.motor_command(100 + k, 0))  # (the watchdog fed meanwhile)
        assert mcu.request(P.ack(k, 3, 0, 10)) is None
        assert mcu.request(P.state_reply(k, 1, 2, 3, 1, 0)) is None
    assert mcu.request(P.state_request(1)).fields()[4] == 0


def test_M4_version_request_names_v1_2(mcu):
    reply = mcu.request(P.version_request(4))
    assert reply.type == MsgType.VERSION_REPLY and reply.fields() == (1, 2, 255)


# --- D: duties ------------------------------------------------------------------------------
def test_D1_boots_disarmed_with_the_motor_off_and_booted_set(mcu):
    status, faults, duty = mcu.request(P.disarm(1)).fields()
    assert status == Status.BOOTED and faults == 0 and duty == 0 and mcu.duty == 0


def test_D2_commands_while_disarmed_are_not_stored(mcu):
    assert mcu.request(P.motor_command(1, 100)).fields()[2] == 0
    assert mcu.duty == 0
    status, _, duty = mcu.request(P.arm(2)).fields()
    assert status & Status.ARMED and duty == 0 and mcu.duty == 0


def test_D3_the_first_arm_clears_booted(mcu):
    assert mcu.request(P.arm(1)).fields()[0] == Status.ARMED


def test_D4_watchdog_fires_its_time_after_the_last_command(mcu):
    """WATCHDOG_S after the command's last byte: driving 1 ms before, off 1.5 ms after."""
    armed(mcu)
    command = P.motor_command(2, 100)
    t_cmd = mcu.now + mcu.wire_s(len(command))  # when its last byte is in
    mcu.request(command)
    mcu.wait(t_cmd + WATCHDOG_S - 0.001 - mcu.now)
    assert mcu.duty == 100, f"still driving before {WATCHDOG_S * 1e3:g} ms"
    mcu.wait(t_cmd + WATCHDOG_S + 0.0015 - mcu.now)
    assert mcu.duty == 0
    _, faults, _ = mcu.request(P.disarm(3)).fields()
    assert faults == Fault.WATCHDOG


def test_D5_the_watchdog_runs_from_arm(mcu):
    armed(mcu)
    mcu.wait(WATCHDOG_S - 0.005)
    assert mcu.request(P.state_request(2)).fields()[4] == 0
    mcu.wait(0.01)
    assert mcu.request(P.state_request(3)).fields()[4] == Fault.WATCHDOG


def test_D6_arm_while_armed_does_not_feed_the_watchdog(mcu):
    armed(mcu)
    mcu.request(P.motor_command(2, 50))
    mcu.wait(0.6 * WATCHDOG_S)
    assert mcu.request(P.arm(3)).fields()[0] & Status.ARMED
    assert mcu.duty == 50, "ARM while armed changes nothing"
    mcu.wait(0.45 * WATCHDOG_S)  # 1.05 WATCHDOG_S since the command, 0.45 since the ARM
    assert mcu.duty == 0 and mcu.request(P.state_request(4)).fields()[4] == Fault.WATCHDOG


def test_D7_state_requests_do_not_feed_the_watchdog(mcu):
    armed(mcu)
    mcu.request(P.motor_command(2, 50))
    for k in range(25):  # over 1.25 WATCHDOG_S
        mcu.request(P.state_request(10 + k))
        mcu.wait(WATCHDOG_S / 20)
    assert mcu.request(P.state_request(30)).fields()[4] == Fault.WATCHDOG


def test_D8_storm_window_slides_and_arm_empties_it(mcu):
    armed(mcu)
    for _ in range(15):  # 15 rejected frames, over STORM_WINDOW_S / STORM_FRAMES apart
        mcu.request(P.motor_command(1, 0))
        mcu.send(bad_frames(1))
        mcu.wait(0.055)
        mcu.request(P.motor_command(1, 0))  # (the watchdog fed meanwhile)
        mcu.wait(0.05)
    assert mcu.request(P.state_request(2)).fields()[4] == 0
    mcu.send(bad_frames(10))
    mcu.request(P.disarm(3))
    mcu.request(P.arm(4))  # a fresh window
    mcu.request(P.motor_command(5, 0))
    mcu.send(bad_frames(10))
    assert mcu.request(P.state_request(6)).fields()[4] == 0
    mcu.send(bad_frames(1))
    assert mcu.request(P.state_request(7)).fields()[4] == Fault.FRAMING_STORM


def test_D9_end_of_travel_latches_armed_or_not_and_a_refused_arm_clears_nothing(mcu):
    mcu.set_cart(X_LIMIT + 1)
    mcu.wait(0.002)
    assert mcu.request(P.state_request(1)).fields()[4] == Fault.END_OF_TRAVEL
    status, faults, _ = mcu.request(P.arm(2)).fields()
    assert not status & Status.ARMED and faults == Fault.END_OF_TRAVEL
    mcu.set_cart(X_LIMIT)
    status, faults, _ = mcu.request(P.arm(3)).fields()
    assert status == Status.ARMED and faults == 0


def test_D10_faults_stay_latched_until_arm_and_disarm_clears_none(mcu):
    armed(mcu)
    mcu.wait(WATCHDOG_S + 0.01)  # WATCHDOG
    _, faults, _ = mcu.request(P.disarm(2)).fields()
    assert faults == Fault.WATCHDOG
    assert mcu.request(P.motor_command(3, 80)).fields()[1:] == (Fault.WATCHDOG, 0)
    status, faults, _ = mcu.request(P.arm(4)).fields()
    assert status == Status.ARMED and faults == 0


# --- T: timing ------------------------------------------------------------------------------
def test_T1_t_us_counts_microseconds_since_boot(mcu):
    t_a = mcu.now
    a = mcu.request(P.state_request(1)).fields()[2]
    mcu.wait(0.02 - (mcu.now - t_a))
    t_b = mcu.now
    b = mcu.request(P.state_request(2)).fields()[2]
    # The sample is taken when the main loop reaches the request's delimiter: within 100 us.
    assert abs((b - a) - (t_b - t_a) * 1e6) <= 100
    assert t_b - t_a == pytest.approx(0.02)


@pytest.mark.parametrize("name", ["avr"])
def test_T2_the_reply_starts_within_1_ms_of_the_request(name):
    mcu = TARGETS[name]()
    request = P.state_request(1)
    mcu.send(request)
    delivered = mcu.now + len(request) * 10 / P.BAUD  # the request's last byte is in
    mcu.wait(0.005)
    assert mcu.replies()
    assert mcu.sent_at[0] - delivered <= 0.001


# --- E: encoders (where counts come from quadrature edges) ----------------------------------
@pytest.mark.parametrize("name", [n for n, t in TARGETS.items() if t.decodes_encoders])
def test_E1_encoder_sign_and_x2_decoding(name):
    mcu = TARGETS[name]()
    mcu.move(0, 400)  # cart: 400 quarter steps toward +X
    mcu.move(1, -60)  # rod: 60 quarter steps, theta down
    x, theta = mcu.request(P.state_request(1)).fields()[:2]
    assert (x, theta) == (200, -30)


@pytest.mark.parametrize("name", [n for n, t in TARGETS.items() if t.decodes_encoders])
def test_E2_the_rod_counts_on_across_turns_without_wrapping(name):
    mcu = TARGETS[name]()
    mcu.move(1, 2 * 4000)  # more than a turn (3600 counts)
    assert mcu.request(P.state_request(1)).fields()[1] == 4000
    mcu.move(1, -2 * 1900)  # the other way past -1800
    assert mcu.request(P.state_request(2)).fields()[1] == -1900
