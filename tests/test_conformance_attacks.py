"""Protocol v1.1 conformance under attack: the traffic, timing and line faults a busy or hostile
world sends, on every MCU implementation where the attack applies (tests/fw_targets.py). Each
test names the rules it attacks (hardware/PROTOCOL.md).

- requests kept in flight, and a flood, while the watchdog (D4, D7) and the end-of-travel
  check (D9) must still act on time;
- bursts of frames up to the firmware's RX ring and past it (F6, D11);
- reply types of every wrong length (F4, M3);
- line errors (a framing error, an overrun) at the start, middle and end of a frame (F4);
- the driver's fault lines (D12), and the storm window over the clock's wrap (D8);
- on the ELF only: the bridge pins at duty 0 and on a reversal (annex), the encoders at the
  annex's smallest edge gap and with glitches (E3), and T1's sample latency.
"""

from __future__ import annotations

import ctypes
import itertools
import random
from collections import deque

import pytest
from cobs import cobs

from hardware import protocol as P
from hardware.firmware import WATCHDOG_S
from hardware.protocol import Fault, MsgType, Status
from tests.fw_targets import FRAMING, OVERRUN, TARGETS, X_LIMIT, AvrTarget
from tests.test_conformance import armed, bad_frames

ALL = list(TARGETS)
STEP_S = 0.0001  # how finely the tests watch the duty, s
#: The smallest gap between two edges of one encoder at which the annex promises exact counts,
#: in cycles at 14.7456 MHz (E3), both encoders moving at once beside a flood of requests.
MIN_EDGE_GAP = 144


@pytest.fixture(params=ALL)
def mcu(request):
    return TARGETS[request.param]()


def faults_now(mcu) -> int:
    """The faults a STATE_REPLY reports once the replies still in flight are out."""
    mcu.wait(mcu.queued_s() + 0.03)
    mcu.replies()
    return mcu.request(P.state_request(200)).fields()[4]


def watch(mcu, n: int, until: float, flood: bool = False, stop=lambda: False):
    """Keep ``n`` STATE_REQUESTs in flight (a request whose reply is lost counts as answered
    after 20 ms), or with ``flood`` keep the MCU's RX line busy; until ``until`` (s) or
    ``stop()``. Returns the STATE_REPLYs, in order."""
    seqs = itertools.count(1)
    pending: deque[float] = deque()
    replies = []
    while mcu.now < until and not stop():
        if flood:
            while mcu.queued_s() < 0.001:
                mcu.send(P.state_request(next(seqs) % 256))
                if not mcu.queued_s():  # no line modelled: one frame a step
                    break
        else:
            while len(pending) < n:
                mcu.send(P.state_request(next(seqs) % 256))
                pending.append(mcu.now)
        mcu.wait(STEP_S)
        got = [f for f in mcu.replies() if f.type == MsgType.STATE_REPLY]
        for _ in got:
            if pending:
                pending.popleft()
        while pending and mcu.now - pending[0] > 0.02:
            pending.popleft()
        replies += got
    return replies


# --- D4, D7: the watchdog under traffic -----------------------------------------------------
@pytest.mark.parametrize("n", [*range(1, 9), "flood"])
def test_D4_D7_the_watchdog_trips_on_time_with_requests_in_flight(mcu, n):
    armed(mcu)
    command = P.motor_command(2, 200)
    t_cmd = mcu.now + mcu.wire_s(len(command))  # when its last byte is in
    assert mcu.request(command).fields()[2] == 200
    replies = watch(
        mcu,
        0 if n == "flood" else n,
        t_cmd + 2 * WATCHDOG_S,
        flood=n == "flood",
        stop=lambda: not mcu.duty,
    )
    t_off = mcu.now
    assert not mcu.duty, f"the motor still ran {2e3 * WATCHDOG_S:g} ms after the last command"
    assert WATCHDOG_S - 1e-9 <= t_off - t_cmd <= WATCHDOG_S + 0.001 + STEP_S, (
        f"motor off {1e3 * (t_off - t_cmd):.2f} ms after the last command"
    )
    assert len(replies) >= 20, "the traffic was answered meanwhile"
    assert faults_now(mcu) == Fault.WATCHDOG
    assert not mcu.request(P.state_request(201)).fields()[3] & Status.ARMED


def test_D4_D7_under_a_flood_the_watchdog_trips_on_time_whatever_the_phase(mcu):
    """The flood above, from 12 start times spread over the safety tick's period: where the
    tick falls against the frames' hold-offs must not matter. (The ELF met the bar at the one
    phase above, and was up to 4.1 ms late at others: simavr drops an interrupt raised while
    masked, and the tick fell in the hold-offs period after period.)"""
    late = []
    for k in range(12):
        mcu.wait(0.000053 * k)
        armed(mcu)
        # Back and forth: the emulator's twin moves under the duty, and 12 pushes one way
        # would run its cart into the end stop, past the travel limit (END_OF_TRAVEL).
        command = P.motor_command(2, 200 if k % 2 == 0 else -200)
        t_cmd = mcu.now + mcu.wire_s(len(command))
        mcu.request(command)
        watch(mcu, 0, t_cmd + 2 * WATCHDOG_S, flood=True, stop=lambda: not mcu.duty)
        late.append(round(1e3 * (mcu.now - t_cmd - WATCHDOG_S), 2))
        mcu.wait(mcu.queued_s() + 0.03)
        mcu.replies()
    assert max(late) <= 1.0 + 1e3 * STEP_S and min(late) >= 0, (
        f"ms past {WATCHDOG_S * 1e3:g} ms: {late}"
    )


# --- D9: the end of travel under traffic ----------------------------------------------------
def _drive_past_the_end(mcu) -> None:
    if isinstance(mcu, AvrTarget):  # edge by edge, 13.6 us apart
        mcu.lib.fwsim_set_edge_gap(mcu.sim, 200)
        mcu.lib.fwsim_set_encoder(mcu.sim, 0, 2 * (X_LIMIT + 8))
    else:
        mcu.set_cart(X_LIMIT + 1)


def _cart(mcu) -> int:
    return mcu.encoder(0) // 2 if isinstance(mcu, AvrTarget) else mcu.counts_now()


@pytest.mark.parametrize("n", [*range(1, 9), "flood"])
def test_D9_end_of_travel_latches_within_1_ms_with_requests_in_flight(mcu, n):
    mcu.set_cart(X_LIMIT - 3)
    armed(mcu)
    mcu.request(P.motor_command(2, 200))
    crossed: list[float] = []

    def stop() -> bool:
        if not crossed and _cart(mcu) > X_LIMIT:
            crossed.append(mcu.now)
        return not mcu.duty

    _drive_past_the_end(mcu)
    watch(mcu, 0 if n == "flood" else n, mcu.now + 0.05, flood=n == "flood", stop=stop)
    assert crossed and not mcu.duty, "the cart went past the rail and the motor ran on"
    assert mcu.now - crossed[0] <= 0.001 + STEP_S, (
        f"END_OF_TRAVEL {1e3 * (mcu.now - crossed[0]):.2f} ms after the count passed {X_LIMIT}"
    )
    assert faults_now(mcu) & Fault.END_OF_TRAVEL


# --- F6, D11: bursts ------------------------------------------------------------------------
@pytest.mark.parametrize("k", [9, 40], ids=["63-bytes-within-the-ring", "280-bytes-past-it"])
def test_F6_D11_a_burst_of_requests_is_handled_in_order_and_nothing_is_rejected(mcu, k):
    armed(mcu)
    mcu.request(P.motor_command(1, 30))
    mcu.send(b"".join(P.state_request(seq) for seq in range(10, 10 + k)))
    mcu.wait(mcu.queued_s() + 0.05)
    replies = mcu.replies()
    seqs = [f.seq for f in replies]
    assert all(f.type == MsgType.STATE_REPLY for f in replies)
    assert seqs == sorted(set(seqs)) and set(seqs) <= set(range(10, 10 + k))
    assert mcu._decoder.bad_frames == 0, "a reply came out broken: a lost reply is lost whole"
    # The line carries 3 reply bytes for each request byte: a burst within the ring is
    # answered whole, a longer one loses whole replies (D11) but is still handled.
    assert len(replies) == k if k <= 9 else len(replies) >= 9
    assert mcu.request(P.motor_command(2, 40)).fields()[2] == 40
    mcu.send(bad_frames(10))  # nothing in the burst was rejected: 10 more make no storm
    assert faults_now(mcu) == 0
    mcu.send(bad_frames(1))
    assert faults_now(mcu) == Fault.FRAMING_STORM


def test_F6_a_burst_of_40_commands_is_applied_in_order(mcu):
    armed(mcu)
    duties = [(-1) ** k * 5 * k for k in range(1, 41)]
    mcu.send(b"".join(P.motor_command(k, d) for k, d in enumerate(duties, 1)))
    mcu.wait(mcu.queued_s() + 0.02)
    acks = [f for f in mcu.replies() if f.type == MsgType.ACK]
    assert [f.seq for f in acks] == list(range(1, 41))
    assert [f.fields()[2] for f in acks] == duties
    assert mcu.duty == duties[-1]


# --- F4, M3: reply types of every wrong length ----------------------------------------------
def _raw(type_: int, seq: int, payload: bytes) -> bytes:
    body = bytes((1, type_, seq)) + payload
    return cobs.encode(body + P.crc16(body).to_bytes(2, "little")) + b"\x00"


@pytest.mark.parametrize("reply_type", P.REPLY_TYPES, ids=lambda t: t.name)
def test_F4_M3_a_reply_type_of_every_wrong_length_is_rejected(mcu, reply_type):
    right = P.PAYLOAD[reply_type].size
    for length in (n for n in range(15) if n != right):
        mcu.request(P.disarm(1))
        armed(mcu)  # a fresh storm window
        mcu.send(bad_frames(10))
        assert mcu.request(_raw(reply_type, 7, bytes(range(1, length + 1)))) is None
        assert faults_now(mcu) == Fault.FRAMING_STORM, (
            f"{reply_type.name} with {length} payload bytes was not counted as rejected"
        )


# --- F4: line errors ------------------------------------------------------------------------
@pytest.mark.parametrize("at", ["first", "middle", "delimiter"])
@pytest.mark.parametrize("kind", [FRAMING, OVERRUN], ids=["framing-error", "overrun"])
def test_F4_a_line_error_rejects_the_frame_it_hits_and_the_next_one_decodes(mcu, kind, at):
    armed(mcu)
    mcu.request(P.motor_command(2, 50))
    frame = P.motor_command(3, 120)
    i = {"first": 0, "middle": 4, "delimiter": len(frame) - 1}[at]
    mcu.replies()
    mcu.send(frame[:i])
    mcu.send_line_error(frame[i:], kind)
    mcu.wait(mcu.queued_s() + mcu.reply_s + 0.001)
    assert mcu.replies() == [] and mcu.duty == 50, "a frame with a line error was acted on"
    assert mcu.request(P.motor_command(4, 60)).fields()[2] == 60
    mcu.send(bad_frames(9))  # 1 + 9 rejected: no storm yet
    assert faults_now(mcu) == 0
    mcu.send(bad_frames(1))
    assert faults_now(mcu) == Fault.FRAMING_STORM


# --- D12: the driver's fault lines ----------------------------------------------------------
def test_D12_a_driver_fault_stops_the_motor_within_1_ms_and_latches(mcu):
    armed(mcu)
    mcu.request(P.motor_command(2, 150))
    t_fault = mcu.now
    mcu.set_driver(False)
    while mcu.duty and mcu.now < t_fault + 0.01:
        mcu.wait(STEP_S)
    assert not mcu.duty and mcu.now - t_fault <= 0.001 + STEP_S
    assert faults_now(mcu) == Fault.DRIVER
    mcu.request(P.disarm(3))
    assert mcu.request(P.arm(4)).fields()[0] & Status.ARMED  # ARM clears it, but the line
    mcu.wait(0.002)  # is still low: it latches again
    assert faults_now(mcu) == Fault.DRIVER
    mcu.set_driver(True)
    mcu.request(P.disarm(5))
    status, faults, _ = mcu.request(P.arm(6)).fields()
    mcu.wait(0.002)
    assert status == Status.ARMED and faults == 0 and faults_now(mcu) == 0


# --- D8: the storm window over the wrap of the microsecond clock ----------------------------
@pytest.mark.parametrize("name", ["model", "c-host"])
def test_D8_old_rejected_frames_expire_and_do_not_alias_2_32_us_later(name):
    mcu = TARGETS[name]()
    mcu.send(bad_frames(10))
    t0 = mcu.now
    mcu.wait(1.5)  # the duties run: the 10 are over 1 s old
    mcu.now = t0 + 2**32 / 1e6 + 0.0003  # 71.6 min later the wrapped clock reads t0 again
    mcu.send(bad_frames(1))
    assert faults_now(mcu) == 0, "10 rejected frames 71.6 min old made a storm"


# --- the ELF's pins, encoders and sample timing ---------------------------------------------
def _bridge_trace(mcu: AvrTarget):
    import ctypes

    n = 8192
    cycles, bits = (ctypes.c_uint64 * n)(), (ctypes.c_uint8 * n)()
    got = mcu.lib.fwsim_bridge_trace(mcu.sim, cycles, bits, n)
    return [(cycles[i], bits[i] & 1, bits[i] >> 1 & 1, bits[i] >> 2 & 1) for i in range(got)]


def _pulses(trace, end):
    """(start, duration, INA, INB, PWM pin) of each stretch of constant bridge inputs, in
    cycles."""
    out = []
    for k, (c, ina, inb, pwm) in enumerate(trace):
        nxt = trace[k + 1][0] if k + 1 < len(trace) else end
        out.append((c, nxt - c, ina, inb, pwm))
    return out


def test_annex_the_bridge_brakes_at_duty_0_and_a_reversal_never_drives_the_old_magnitude():
    mcu = AvrTarget()
    mcu.lib.fwsim_trace_bridge(mcu.sim, 1)
    mcu.wait(0.001)
    armed(mcu)
    mcu.request(P.motor_command(2, 200))
    mcu.wait(0.002)
    t_rev = mcu.lib.fwsim_cycles(mcu.sim)
    mcu.request(P.motor_command(3, -60))
    mcu.wait(0.002)
    t_zero = mcu.lib.fwsim_cycles(mcu.sim)
    mcu.request(P.motor_command(4, 0))
    mcu.wait(0.002)
    end = mcu.lib.fwsim_cycles(mcu.sim)
    trace = _bridge_trace(mcu)
    states = _pulses(trace, end)
    period = 256 * 8  # Timer2 fast PWM at clk/8, cycles
    assert not any(ina and inb for _, _, ina, inb, _ in states), "INA and INB high together"
    # Both low (duty 0, and the brake between directions) is brake to ground: PWM high.
    coasting = [(c, w) for c, w, ina, inb, pwm in states if not ina and not inb and not pwm]
    assert all(w <= 16 for _, w in coasting), f"coast (INA = INB = PWM = 0): {coasting}"
    # Duty 0 is a true 0 %: after the stop, the pins stay at brake for the last 1.5 ms.
    last = [s for s in states if s[0] + s[1] > end - int(0.0015 * 14_745_600)]
    assert [(ina, inb, pwm) for _, _, ina, inb, pwm in last] == [(0, 0, 1)]
    # Every PWM pulse under a direction has that direction's width: 200 counts forward,
    # 60 back (a pulse cut short by a change of direction may be shorter, never longer).
    for c, w, ina, inb, pwm in states:
        if pwm and (ina or inb):
            width = 200 * 8 if ina else 60 * 8
            assert w <= width + 8, f"a {w}-cycle pulse under {'INA' if ina else 'INB'}"
    forward = [w for c, w, ina, _, pwm in states if ina and pwm and c < t_rev]
    back = [w for c, w, _, inb, pwm in states if inb and pwm and t_rev < c < t_zero]
    assert len(forward) >= 5 and len(back) >= 5
    assert sorted(back)[len(back) // 2] == 60 * 8 and sorted(forward)[len(forward) // 2] == 1600
    # The reversal brakes for at most a PWM period (and a little) before the new direction.
    first_back = min(c for c, _, _, inb, _ in states if inb)
    last_forward = max(c + w for c, w, ina, _, _ in states if ina)
    assert 0 < first_back - last_forward <= period + 200


def _edge_latency(mcu) -> tuple[int, int]:
    """The longest time from an edge of A to the firmware's read of PIND that decodes it, in
    cycles, over the edges since the last call (the harness's witness), and how many."""
    edges = ctypes.c_uint64()
    worst = mcu.lib.fwsim_edge_latency(mcu.sim, ctypes.byref(edges))
    return worst, edges.value


#: Where the rod's edges fall after the cart's, in cycles: from coincident to half a gap.
EDGE_PHASES = [0, 7, 21, 45, 75]


@pytest.mark.parametrize("gap", [MIN_EDGE_GAP, 152], ids=["annex-minimum", "5.3-m-per-s"])
@pytest.mark.parametrize("phase", EDGE_PHASES)
def test_E3_counts_are_exact_at_the_annex_edge_gap_with_both_encoders_and_traffic(gap, phase):
    """Both encoders at the gap, the rod's edges ``phase`` cycles after the cart's, beside a
    flood of requests: every count arrives, and the harness (not the firmware) witnesses that
    each edge of A was read before the next edge of its encoder, with the latency margin."""
    mcu = AvrTarget()
    armed(mcu)
    _edge_latency(mcu)
    mcu.lib.fwsim_set_edge_gap(mcu.sim, gap)
    mcu.lib.fwsim_set_encoder(mcu.sim, 0, 6000)
    mcu.wait(phase / mcu.avr.F_CPU)
    mcu.lib.fwsim_set_encoder(mcu.sim, 1, -6000)
    watch(mcu, 0, mcu.now + 6000 * gap / mcu.avr.F_CPU + 0.001, flood=True)
    worst, edges = _edge_latency(mcu)
    mcu.wait(0.03)  # the flood's replies out, so the next reply is this request's
    mcu.replies()
    x, theta = mcu.request(P.state_request(1)).fields()[:2]
    assert (x, theta) == (3000, -3000)
    assert edges == 6000  # 3000 edges of A each
    # PROTOCOL.md's E3 budget: read within 120 cycles (measured at most 110 in a sweep).
    assert worst <= 120 < gap, f"an edge of A waited {worst} cycles for its read"


def test_E3_no_code_keeps_interrupts_off_longer_than_the_encoder_handler():
    """The longest stretch with interrupts off, seen by the harness under a flood of requests,
    both encoders moving and the motor reversing: the encoder handler's own (both encoders
    decoded), so E3's budget is that handler twice plus its entry."""
    mcu = AvrTarget()
    armed(mcu)
    pc = ctypes.c_uint32()
    mcu.lib.fwsim_interrupts_off(mcu.sim, ctypes.byref(pc))
    mcu.lib.fwsim_set_edge_gap(mcu.sim, 150)
    for k in range(12):
        mcu.request(P.motor_command(k, (-1) ** k * 200))
        mcu.lib.fwsim_set_encoder(mcu.sim, 0, 400 * (-1) ** k)
        mcu.lib.fwsim_set_encoder(mcu.sim, 1, -300 * (-1) ** k)
        watch(mcu, 0, mcu.now + 0.01, flood=True)
        mcu.send(b"\x11" * 30 + b"\x00")
    off = mcu.lib.fwsim_interrupts_off(mcu.sim, ctypes.byref(pc))
    assert 0 < off <= 80, f"interrupts off for {off} cycles from 0x{pc.value:x}"


@pytest.mark.parametrize("width", [3, 20, 60, 400])
@pytest.mark.parametrize("which, channel", [(0, 0), (0, 1), (1, 0), (1, 1)])
def test_E3_a_glitch_on_a_or_b_counts_nothing(which, channel, width):
    mcu = AvrTarget()
    mcu.move(which, 41)  # stop at an odd quarter step: A and B differ
    before = mcu.request(P.state_request(1)).fields()[which]
    for _ in range(3):
        mcu.lib.fwsim_glitch(mcu.sim, which, channel, width)
        mcu.wait(0.0005)
    assert mcu.request(P.state_request(2)).fields()[which] == before == 21


def firmware_clock_offset_us(mcu: AvrTarget) -> float:
    """AVR time minus the firmware's own t_us (us): found by watching, 20 cycles at a time, the
    firmware's base_us (SRAM) step by 625 us at the end of a Timer1 period, which is when
    t_us = base_us; its interrupt's entry makes this up to ~2 us late."""
    from hardware.emulator.avr import _symbol

    base = _symbol(mcu.avr.DEFAULT_ELF, "base_us")

    def base_us() -> int:
        return sum(mcu.lib.fwsim_peek(mcu.sim, base + i) << (8 * i) for i in range(4))

    start = base_us()
    while base_us() == start:
        assert mcu.lib.fwsim_run_to(mcu.sim, mcu.lib.fwsim_cycles(mcu.sim) + 20) == 0
    seen = mcu.lib.fwsim_cycles(mcu.sim)
    # The interrupt stores base_us a byte at a time: the change may be seen between its stores
    # (a torn value, up to 512 us off). Read it once the interrupt is surely done.
    assert mcu.lib.fwsim_run_to(mcu.sim, seen + 60) == 0
    offset = seen / mcu.avr.F_CPU * 1e6 - base_us()
    mcu.wait(0.0005)
    return offset


def sample_latencies(n: int, seed: int = 0, loop: bool = False) -> list[float]:
    """The time from each STATE_REQUEST's 0x00 arriving to its sample, us, over ``n`` requests
    at random moments, with the motor driven and the encoders moving (the ELF under simavr);
    with ``loop``, the MCU's law closing the loop (v1.2), the rod upright."""
    from tests.fw_targets import DEPLOYMENT

    mcu = AvrTarget()
    if loop:
        mcu.set_rod(DEPLOYMENT.law.turn // 2 + 10)
    armed(mcu)
    if loop:
        assert mcu.request(P.loop_select(2, 1, DEPLOYMENT.ident())).fields()[0] & Status.MCU_LOOP
    rng = random.Random(seed)
    offset = firmware_clock_offset_us(mcu)
    out = []
    for k in range(n):
        if k % 40 == 0:
            mcu.request(P.motor_command(1, rng.randint(-255, 255)))
            rod = 2 * (DEPLOYMENT.law.turn // 2) if loop and k % 2 else 0
            mcu.lib.fwsim_set_encoder(mcu.sim, k % 2, rod + rng.randint(-400, 400))
        mcu.wait(rng.uniform(0.0002, 0.002))
        request = P.state_request(k % 256)
        reply = mcu.request(request)
        # when its 0x00 became the firmware's to read, by the harness's clock, not the MCU's
        arrived = mcu.lib.fwsim_delimiter_at(mcu.sim) / mcu.avr.F_CPU * 1e6
        out.append(reply.fields()[2] + offset - arrived)
    return out


@pytest.mark.parametrize("loop", [False, True], ids=["pc-loop", "mcu-loop"])
def test_T1_the_sample_is_taken_within_100_us_of_the_delimiter(loop):
    """In the MCU's loop too, where the safety tick runs the law (up to a third of a tick):
    the tick must not hold the receive interrupt's stamp (an outside review found 205 us), nor
    hold its next byte off (a tick between the handler's end and its re-enable: 78 us)."""
    latencies = sample_latencies(1000, loop=loop)
    # The arrival is the harness's witness (RXC up with the 0x00 in UDR); the MCU clock's offset
    # is found to ~2 us: a sample cannot come before its request.
    assert -2 <= min(latencies) and max(latencies) <= 100, (min(latencies), max(latencies))
    assert max(latencies) < 40, "measured 29 us (the PC's loop) and 25 us (the MCU's)"


def deepest_stack(mcu: AvrTarget) -> int:
    """The stack's deepest use so far, bytes: the harness painted the SRAM with 0xA5, and the
    stack grows down from RAMEND (0x45F) toward the end of .bss."""
    from hardware.emulator.avr import _symbol

    end = _symbol(mcu.avr.DEFAULT_ELF, "__bss_end")
    low = next(a for a in range(end, 0x460) if mcu.lib.fwsim_peek(mcu.sim, a) != 0xA5)
    return 0x45F - low + 1


def test_the_readme_s_flash_and_stack_figures_are_the_measured_ones():
    import re
    import subprocess

    from tests.fw_targets import BUILD, FIRMWARE

    readme = open(f"{FIRMWARE}/README.md").read()
    size = subprocess.run(
        ["avr-size", "--mcu=atmega16", "-C", f"{BUILD}/rig.elf"], capture_output=True, text=True
    ).stdout
    for part in ("Program", "Data"):
        built = re.search(rf"{part}:\s+(\d+) bytes", size).group(1)
        assert re.search(rf"{part}:\s+{built} bytes", readme), f"README's {part} is not {built}"
    mcu = AvrTarget()
    armed(mcu)
    for k in range(30):  # the traffic of the README's measurement
        mcu.request(P.motor_command(k, (-1) ** k * 200))
        mcu.lib.fwsim_set_edge_gap(mcu.sim, 150)
        mcu.lib.fwsim_set_encoder(mcu.sim, 0, 400 * (-1) ** k)
        mcu.lib.fwsim_set_encoder(mcu.sim, 1, -300 * (-1) ** k)
        watch(mcu, 0, mcu.now + 0.02, flood=True)
        mcu.send(b"\x11" * 30 + b"\x00")
    stated, in_loop = (int(n) for n in re.findall(r"\*\*(\d+) bytes\*\*", readme)[:2])
    assert deepest_stack(mcu) <= stated, f"the stack reached {deepest_stack(mcu)} bytes"
    # The same with the MCU's law closing the loop (v1.2), the rod upright.
    from tests.fw_targets import DEPLOYMENT

    mcu = AvrTarget()
    mcu.set_rod(DEPLOYMENT.law.turn // 2 + 10)
    armed(mcu)
    assert mcu.request(P.loop_select(3, 1, DEPLOYMENT.ident())).fields()[0] & Status.MCU_LOOP
    for k in range(30):
        mcu.request(P.motor_command(k, (-1) ** k * 200))
        mcu.lib.fwsim_set_edge_gap(mcu.sim, 150)
        mcu.lib.fwsim_set_encoder(mcu.sim, 0, 400 * (-1) ** k)
        mcu.lib.fwsim_set_encoder(mcu.sim, 1, 2 * (DEPLOYMENT.law.turn // 2 + 10) + 100 * (-1) ** k)
        watch(mcu, 4, mcu.now + 0.02)  # 4 requests in flight: a flood would latch a storm
    final = mcu.request(P.state_request(9)).fields()
    assert final[3] & Status.MCU_LOOP and final[4] == 0, "the law ran throughout"
    assert deepest_stack(mcu) <= in_loop, f"in the MCU's loop: {deepest_stack(mcu)} bytes"
    assert 1024 - in_loop - int(re.search(r"Data:\s+(\d+)", size).group(1)) > 32


@pytest.mark.parametrize("loop", [False, True], ids=["pc-loop", "mcu-loop"])
def test_D4_L5_a_frame_in_just_before_the_deadline_feeds_the_watchdog_at_every_phase(loop):
    """The ELF: a command (the MCU's loop: a request) whose 0x00 arrives 20 us before the
    WATCHDOG_S deadline, by the firmware's own stamps, at phases swept over a tick period. A
    tick that falls between that 0x00 and its handling must wait for it (F6): no WATCHDOG, no
    PC_LOST. An outside review found a trip at about 6 % of the phases."""
    from hardware.emulator import avr
    from tests.fw_targets import DEPLOYMENT

    mcu = AvrTarget()
    lib, sim, f = mcu.lib, mcu.sim, avr.F_CPU
    at = avr._symbol(avr.DEFAULT_ELF, "state")
    _, faults_at, duty_at, _, phase_at = avr._initial_bytes(avr.DEFAULT_ELF, "fw_state_layout", 5)

    def last_command_us() -> int:
        return sum(lib.fwsim_peek(sim, at + duty_at + 2 + i) << (8 * i) for i in range(4))

    def run(cycles: int) -> None:
        assert lib.fwsim_run_to(sim, cycles) == 0
        lib.fwsim_uart_read(sim, mcu._buf, mcu._cycles, 4096)

    def send(data: bytes) -> None:
        lib.fwsim_uart_write_line(sim, data, len(data), 0)

    feed = P.state_request if loop else (lambda seq: P.motor_command(seq, 20))
    trips, tried = [], 0
    for k in range(0, 9216, 97):  # 95 phases of the tick
        start = lib.fwsim_cycles(sim) + f // 1000
        run(start)
        select = P.loop_select(3, 1, DEPLOYMENT.ident()) if loop else b""
        send(P.disarm(1) + P.arm(2) + select)
        run(start + f // 200 + k)
        send(feed(4))
        run(lib.fwsim_cycles(sim) + f // 500)
        first = last_command_us()
        run(start + f // 200 + k + round((WATCHDOG_S - 20e-6) * f))
        send(feed(5))
        run(lib.fwsim_cycles(sim) + f // 500)
        if last_command_us() - first >= round(WATCHDOG_S * 1e6):
            continue  # the line put it past the deadline: not this case
        tried += 1
        if lib.fwsim_peek(sim, at + faults_at) or lib.fwsim_peek(sim, at + phase_at):
            trips.append(k)
    assert tried > 80 and not trips, f"{len(trips)} of {tried} phases tripped: {trips[:8]}"
