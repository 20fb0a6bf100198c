"""The emulator's MCU against the reference firmware model, frame by frame: whatever bytes
arrive in one read, it must act as hardware/firmware.py fed one frame at a time. Also the
emulator's real-time serving (it must never block on a PC that stops reading)."""

from __future__ import annotations

import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.params import Params
from hardware import protocol as P
from hardware.emulator import EmulatorSetup, Mcu, parse_faults
from hardware.firmware import WATCHDOG_S, Firmware
from tests.emulator_process import EmulatorProcess

PARAMS = Params()
INIT = (0.05, 0.0, 0.3, 0.0)
NOW = 0.25


def reference_replies(stream: bytes, sample) -> tuple[bytes, Firmware]:
    """Feed ``stream`` to firmware.py one frame at a time, split by the spec's rules written
    out here (PROTOCOL.md, Framing): 0x00 ends a frame, an empty frame is nothing, a frame of
    more than 20 encoded bytes or one that does not decode is a rejected frame; bytes after the
    last 0x00 are still waiting."""
    fw = Firmware(PARAMS.pwm_levels, _x_limit(), sample)
    out = bytearray()
    *complete, _waiting = stream.split(b"\x00")
    for piece in complete:
        if not piece:
            continue
        try:
            if len(piece) > P.MAX_ENCODED:
                raise P.ProtocolError("too long")
            frame = P.decode_frame(piece)
        except P.ProtocolError:
            fw.bad_frame(NOW)
            continue
        out += fw.handle(frame, NOW, round(NOW * 1e6)) or b""
    return bytes(out), fw


def _x_limit() -> int:
    from hardware.firmware import travel_limit_counts

    return travel_limit_counts(PARAMS)


def emulator_replies(stream: bytes) -> tuple[bytes, Mcu]:
    """The same bytes given to the emulator's MCU in one read."""
    mcu = Mcu(PARAMS, EmulatorSetup(INIT, faults=parse_faults("")))
    mcu.update(NOW)
    mcu.receive(stream, NOW)
    return mcu.transmit(NOW + 1.0), mcu


def _sample_of(mcu: Mcu):
    counts = mcu._sample()
    return lambda: counts


def _agree(stream: bytes) -> None:
    got, mcu = emulator_replies(stream)
    want, fw = reference_replies(stream, _sample_of(mcu))
    assert got == want
    assert (mcu.firmware.armed, mcu.firmware.duty, mcu.firmware.faults) == (
        fw.armed,
        fw.duty,
        fw.faults,
    )


def test_the_reproducer_of_the_batched_bad_frames():
    """ARM, 11 bad frames, then a command, in one write: frame by frame the storm latches
    after the ARM, so the command must be refused (duty 0)."""
    stream = bytes.fromhex(
        "06 01 03 03 9c 9e 00" + " 04 01 01 90 01 01 00" * 11 + " 05 01 02 04 64 03 1b 4d 00"
    )
    got, mcu = emulator_replies(stream)
    assert mcu.firmware.faults == P.Fault.FRAMING_STORM
    assert not mcu.firmware.armed and mcu.firmware.duty == 0
    _agree(stream)


_valid = st.one_of(
    st.builds(P.arm, st.integers(0, 255)),
    st.builds(P.disarm, st.integers(0, 255)),
    st.builds(P.state_request, st.integers(0, 255)),
    st.builds(P.motor_command, st.integers(0, 255), st.integers(-400, 400)),
    st.builds(
        P.ack, st.integers(0, 255), st.integers(0, 7), st.integers(0, 7), st.integers(-255, 255)
    ),
)


@st.composite
def _mutated(draw):
    """A valid frame with flipped bits, cut short, or with bytes left out."""
    frame = bytearray(draw(_valid))
    how = draw(st.sampled_from(["flip", "cut", "drop"]))
    if how == "flip":
        i = draw(st.integers(0, len(frame) - 1))
        frame[i] ^= 1 << draw(st.integers(0, 7))
    elif how == "cut":
        frame = frame[: draw(st.integers(0, len(frame) - 1))] + b"\x00"
    else:
        del frame[draw(st.integers(0, len(frame) - 2))]
    return bytes(frame)


_pieces = st.one_of(
    _valid,
    _mutated(),
    st.binary(min_size=1, max_size=40),
    st.just(b"\x00"),
    st.binary(min_size=34, max_size=80).map(lambda b: b.replace(b"\x00", b"\x01") + b"\x00"),
)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(_pieces, min_size=1, max_size=40))
def test_one_write_of_mixed_frames_is_handled_as_frame_by_frame(pieces):
    _agree(b"".join(pieces))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.binary(max_size=300))
def test_random_bytes_in_one_write_agree_with_frame_by_frame(stream):
    _agree(stream)


def test_a_storm_is_reported_once_however_long_it_lasts():
    events = []
    mcu = Mcu(PARAMS, EmulatorSetup(INIT), on_event=lambda t, text: events.append(text))
    mcu.update(0.0)
    mcu.receive(P.arm(1), 0.0)
    mcu.receive(b"\x05\x05\x05\x00" * 500, 0.1)
    assert events.count("fault FRAMING_STORM") == 1
    assert events.count("disarmed by fault") == 1


@pytest.mark.xdist_group("realtime")
def test_a_tcp_client_that_stops_reading_does_not_freeze_the_mcu():
    """The PC floods requests and never reads: the MCU must keep its watchdog running (a real
    UART never waits for the PC), so the motor stops about WATCHDOG_S after the last command."""
    with EmulatorProcess("--tcp", "0", "--init", "0,0,3.14159,0", "--trace") as emu:
        host, port = emu.port.removeprefix("socket://").split(":")
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect((host, int(port)))
        s.sendall(P.arm(1) + P.motor_command(2, 50))
        flood = b"".join(P.state_request(k % 256) for k in range(3000))
        deadline = time.monotonic() + 1.0
        s.setblocking(False)
        while time.monotonic() < deadline:  # the replies pile up unread
            try:
                s.send(flood)
            except BlockingIOError:
                time.sleep(0.01)
        line = emu.wait_for("fault WATCHDOG", timeout=20)
        s.close()
    assert line, "the emulator froze: its watchdog never fired"
    assert emu.events("tx overflow")
    ((t_cmd, _),) = emu.events(r"^command seq=2 ")
    ((t_off, _),) = emu.events("fault WATCHDOG")
    assert t_off - t_cmd < 1.0, "the watchdog fired, but only after a stall"


@pytest.mark.parametrize("loop", ["pc", "mcu"])
def test_a_frame_that_arrives_after_the_deadline_does_not_feed_the_watchdog(loop):
    """The server's turn: update to just before WATCHDOG_S, then bytes whose 0x00 arrived just
    after it (F6: a frame's time is its 0x00's). The ticks up to the arrival run first, so the
    watchdog has spoken (PC's loop: WATCHDOG; the MCU's: PC_LOST). Found by an outside
    review: the late frame used to feed it."""
    from controller.mcu_law import deployment

    mcu = Mcu(PARAMS)
    mcu.update(0.0)
    mcu.receive(P.arm(1), 0.0)
    if loop == "mcu":
        mcu.receive(P.loop_select(2, P.Loop.MCU, deployment(PARAMS).ident()), 0.0)
    else:
        mcu.receive(P.motor_command(2, 30), 0.0)
    mcu.update(WATCHDOG_S - 0.0005)
    late = WATCHDOG_S + 0.0004
    mcu.receive(P.motor_command(3, 30) if loop == "pc" else P.state_request(3), late)
    mcu.update(WATCHDOG_S + 0.002)
    if loop == "pc":
        assert mcu.firmware.faults == P.Fault.WATCHDOG and mcu.firmware.duty == 0
    else:
        assert mcu.firmware.status & P.Status.PC_LOST


def test_the_setup_defaults_to_a_quiet_rig_hanging_at_rest_and_refuses_a_bad_one():
    """EmulatorSetup(): hanging at rest, seed 0, no faults, no trace; its init is 4 floats, and
    a state that is not 4 finite numbers, or faults that are not a FaultPlan, are refused."""
    import math

    import numpy as np

    from hardware.emulator import FaultPlan
    from twin.simrig import HANGING_AT_REST

    assert EmulatorSetup() == EmulatorSetup(HANGING_AT_REST, 0, FaultPlan(), False)
    init = EmulatorSetup(np.array([0, 0, 1, 0])).init
    assert init == (0.0, 0.0, 1.0, 0.0) and all(type(v) is float for v in init)
    for bad in [(0.0, 0.0, 1.0), (0.0, 0.0, math.nan, 0.0), ("x", 0, 0, 0), None]:
        with pytest.raises(ValueError, match="must be 4 finite numbers: x, x_dot, theta"):
            EmulatorSetup(bad)
    with pytest.raises(TypeError, match="faults must be a FaultPlan"):
        EmulatorSetup(faults="drop=0.1")


def test_the_emulator_gives_its_setup_to_its_mcu_and_prints_the_trace():
    import io

    from hardware.emulator import Emulator

    out = io.StringIO()
    setup = EmulatorSetup(INIT, seed=3, faults=parse_faults("hang=0.5"), trace=True)
    emulator = Emulator(PARAMS, setup, out=out)
    assert emulator.mcu.setup is setup and emulator.hang_at == 0.5
    assert emulator.mcu.rig.state() == INIT
    emulator.mcu.receive(P.arm(1) + P.motor_command(2, 40), 0.0)
    assert "command seq=2 duty=40 applied=40" in out.getvalue()
