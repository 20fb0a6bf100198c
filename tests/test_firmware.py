"""The firmware duties, on the pure state machine."""

from __future__ import annotations

from hardware import protocol as P
from hardware.firmware import Firmware
from hardware.protocol import Fault, Status, StreamDecoder


def make(x=0):
    state = {"x": x}
    events = []
    fw = Firmware(255, 4500, lambda: (state["x"], 0), lambda t, text: events.append(text))
    return fw, state, events


def send(fw, frame_bytes, now=0.0):
    (frame,) = StreamDecoder().feed(frame_bytes)
    (reply,) = StreamDecoder().feed(fw.handle(frame, now, int(now * 1e6)))
    return reply


def test_boots_disarmed_with_the_motor_off_and_ignores_commands():
    fw, _, _ = make()
    assert not fw.armed and fw.duty == 0
    reply = send(fw, P.motor_command(1, 100))
    assert reply.fields() == (0, 0, 0) and fw.duty == 0


def test_drives_only_while_armed_and_clips_to_the_pwm_range():
    fw, _, _ = make()
    send(fw, P.arm(1))
    assert send(fw, P.motor_command(2, 300)).fields() == (Status.ARMED | Status.MOTOR_ON, 0, 255)
    send(fw, P.disarm(3))
    assert fw.duty == 0 and send(fw, P.motor_command(4, 50)).fields()[2] == 0


def test_replies_echo_the_sequence_number():
    fw, _, _ = make()
    assert send(fw, P.state_request(77)).seq == 77


def test_watchdog_stops_the_motor_after_100_ms_and_latches_until_rearm():
    fw, _, events = make()
    send(fw, P.arm(1), 0.0)
    send(fw, P.motor_command(2, 100), 0.01)
    fw.tick(0.105, 0)
    assert fw.duty == 100                    # 95 ms of silence: still driving
    fw.tick(0.111, 0)
    assert fw.duty == 0 and fw.faults == Fault.WATCHDOG and not fw.armed
    assert send(fw, P.motor_command(3, 100), 0.2).fields()[2] == 0     # latched
    assert "fault WATCHDOG" in events
    send(fw, P.arm(4), 0.3)
    assert fw.armed and fw.faults == 0
    assert send(fw, P.motor_command(5, 100), 0.31).fields()[2] == 100


def test_end_of_travel_latches_and_rearm_is_refused_while_it_persists():
    fw, state, _ = make()
    send(fw, P.arm(1))
    send(fw, P.motor_command(2, 100), 0.0)
    state["x"] = 4501
    fw.tick(0.02, 4501)
    assert fw.faults & Fault.END_OF_TRAVEL and fw.duty == 0
    reply = send(fw, P.arm(3), 0.03)
    assert not fw.armed and reply.fields()[1] == Fault.END_OF_TRAVEL
    state["x"] = 0
    send(fw, P.arm(4), 0.04)
    assert fw.armed


def test_a_framing_storm_latches():
    fw, _, _ = make()
    send(fw, P.arm(1))
    for i in range(10):
        fw.bad_frame(0.05 * i)
    assert fw.armed                          # 10 bad frames in 1 s: tolerated
    fw.bad_frame(0.6)
    assert fw.faults == Fault.FRAMING_STORM and not fw.armed
