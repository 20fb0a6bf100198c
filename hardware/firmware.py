"""The microcontroller's duties (hardware/PROTOCOL.md v1.2, "Firmware duties") as a pure state
machine: frames and time in, reply bytes and the PWM duty out. With a
:class:`~controller.mcu_law.Deployment` it also closes the loop itself when the PC selects it
(v1.2's LOOP_SELECT), with the integer law of controller/mcu_law.py at every tick. The
emulator runs it in front of the twin; the C firmware (hardware/firmware/fw_core.c) implements
the same rules, and the conformance suite (tests/test_conformance*.py) holds both to them.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from controller.encoder import rail_counts
from controller.mcu_law import STILL_TICKS, TICK_US, Deployment, McuLoop
from controller.modes import CODE, OFF
from controller.params import Params
from hardware import protocol as P
from hardware.protocol import Fault, Frame, Loop, MsgType, Status

#: The rig's crystal, Hz (hardware/PROTOCOL.md, hardware annex: 0 % baud error at 115200).
#: The firmware's build reads it from here (fw_params.h's FW_F_CPU), as the simulators do.
F_CPU = 14_745_600
#: Timer1's prescaler (main.c: CTC at clk/8), whose period is the MCU's clock and safety tick.
TIMER1_PRESCALE = 8


def timer1_counts() -> int:
    """Timer1's counts a safety tick (its TOP + 1): controller.mcu_law.TICK_US at F_CPU /
    TIMER1_PRESCALE. ValueError if that is not a whole number of counts or does not fit the
    16-bit timer."""
    counts, rest = divmod(F_CPU * TICK_US, TIMER1_PRESCALE * 1_000_000)
    if rest or not 2 <= counts <= 1 << 16:
        raise ValueError(
            f"a tick of {TICK_US} us is {F_CPU * TICK_US / (TIMER1_PRESCALE * 1e6):g} counts of "
            f"Timer1 at {F_CPU} Hz / {TIMER1_PRESCALE}: it must be a whole number, 2..65536"
        )
    return counts


#: Counts past an end stop's count before END_OF_TRAVEL latches (hardware/PROTOCOL.md D9): the
#: count passes the stop's only when an impact compresses the stop or the encoder slipped.
END_MARGIN_COUNTS = 20
#: A command gap of this long (s) or more, while armed, latches WATCHDOG.
WATCHDOG_S = 0.100
#: A stall this long (s) is well past the watchdog: the drills that must trip it (the emulator's
#: ``--faults hang``, hardware.py's ``--drill-stall-at``) block for it, so a raised watchdog
#: raises them too.
PAST_WATCHDOG_S = 1.5 * WATCHDOG_S
#: The 11th rejected frame less than STORM_WINDOW_S after the first of them latches a storm.
STORM_FRAMES = 10
STORM_WINDOW_S = 1.0
#: The phases of the MCU's loop: the PC linked; the PC lost, the rod held; the cart braked.
LINKED, HOLD, REST = 0, 1, 2
#: The events of the MCU's loop, as every implementation reports them.
MCU_LOOP_ON = "mcu loop: the MCU's law closes the loop"
PC_LOOP_ON = "pc loop: the PC closes the loop"
PC_LOST = "pc lost: the MCU holds the rod"
RESTING = "resting: the MCU brakes the cart"
RESTED = "rested: the MCU disarms"
LOOP_EVENTS = (MCU_LOOP_ON, PC_LOOP_ON, PC_LOST, RESTING, RESTED)


def _int32(n: int) -> int:
    """``n`` wrapped to a signed 32-bit integer, as the firmware's sum."""
    return (n + (1 << 31)) % (1 << 32) - (1 << 31)


def travel_limit_counts(params: Params) -> int:
    """|cart count| beyond which the MCU latches END_OF_TRAVEL: the end stop's count
    (controller.encoder.rail_counts) plus END_MARGIN_COUNTS. The C firmware gets it through
    the generated header (hardware/fw_header.py)."""
    return rail_counts(params) + END_MARGIN_COUNTS


class Firmware:
    """State: armed or not, latched faults, the BOOTED flag, the applied duty, the watchdog.

    Args:
        pwm_levels: the largest |duty| accepted (a larger one is a rejected frame).
        x_limit_counts: |cart count| beyond this latches END_OF_TRAVEL.
        sample: returns (x_counts, theta_counts) of the encoders now.
        on_event: called with (time s, a short text) on every change (arm, disarm, fault...).
        deployment: the law the MCU runs when the PC hands it the loop (None: a firmware
            without one, which refuses LOOP_SELECT's MCU loop). Its ticks are :meth:`tick`'s
            calls, which must then come every TICK_S.
    """

    def __init__(
        self,
        pwm_levels: int,
        x_limit_counts: int,
        sample: Callable[[], tuple[int, int]],
        on_event: Callable[[float, str], None] = lambda t, text: None,
        deployment: Deployment | None = None,
    ) -> None:
        self.pwm_levels = pwm_levels
        self.x_limit_counts = x_limit_counts
        self.sample = sample
        self.on_event = on_event
        self.deployment = deployment
        self.ident = None if deployment is None else deployment.ident()
        self.reboot(0.0, quiet=True)

    @property
    def status(self) -> Status:
        """The status flags of the next reply."""
        s = Status(0)
        if self.armed:
            s |= Status.ARMED
        if self.duty:
            s |= Status.MOTOR_ON
        if self.faults:
            s |= Status.FAULT
        if self.booted:
            s |= Status.BOOTED
        if self.loop == Loop.MCU:
            s |= Status.MCU_LOOP
            if self.phase >= HOLD:
                s |= Status.PC_LOST
            if self.phase == REST:
                s |= Status.RESTING
        return s

    def handle(self, frame: Frame, now: float, now_us: int) -> bytes | None:
        """Act on one frame that decoded at time ``now`` (s); return the reply's bytes, or None
        (a reply type, which the MCU ignores, or a duty out of range, which it rejects)."""
        reply = self._answer(frame, now, now_us)
        if reply is not None and self.loop == Loop.MCU and self.phase == LINKED:
            self.last_command_t = now  # in the MCU's loop every request shows the PC is there
        return reply

    def _answer(self, frame: Frame, now: float, now_us: int) -> bytes | None:
        if frame.type in P.REPLY_TYPES:
            return None
        if frame.type == MsgType.STATE_REQUEST:
            x, theta = self.sample()
            return P.state_reply(frame.seq, x, theta, now_us, self.status, self.faults)
        if frame.type == MsgType.VERSION_REQUEST:
            return P.version_reply(frame.seq, P.VERSION, P.MINOR, self.pwm_levels)
        if frame.type == MsgType.LOOP_REPORT_REQUEST:
            report = P.loop_report(frame.seq, *self._report)
            self._report = (0, 0, 0, 0, 0)
            return report
        if frame.type == MsgType.MOTOR_COMMAND:
            (duty,) = frame.fields()
            if abs(duty) > self.pwm_levels:
                self.bad_frame(now)  # rejected, never clipped
                return None
            if self.armed and self.loop == Loop.PC:
                self.duty = duty
                self.last_command_t = now
            elif self.armed and self.phase == LINKED:
                self.pc_duty = duty  # the MCU applies it where its law is off
                if self.law_mode == CODE[OFF]:
                    self.duty = duty
        elif frame.type == MsgType.LOOP_SELECT:
            loop, ident = frame.fields()
            if loop not in (Loop.PC, Loop.MCU):
                self.bad_frame(now)  # rejected, as a duty out of range
                return None
            self._select(Loop(loop), ident, now)
        elif frame.type == MsgType.ARM:
            self._arm(now)
        elif frame.type == MsgType.DISARM:
            self._disarm(now, "disarmed")
        return P.ack(frame.seq, self.status, self.faults, self.duty)

    def bad_frame(self, now: float) -> None:
        """Count a rejected frame; the 11th within 1 s of the first of them latches a storm."""
        self._bad_times.append(now)
        while len(self._bad_times) > STORM_FRAMES + 1:
            self._bad_times.popleft()
        if len(self._bad_times) > STORM_FRAMES and now - self._bad_times[0] < STORM_WINDOW_S:
            self.latch(Fault.FRAMING_STORM, now)

    def tick(
        self, now: float, x_counts: int, theta_counts: int = 0, driver_ok: bool = True
    ) -> None:
        """Periodic duties, at least every 1 ms whatever the traffic (every TICK_S in the
        MCU's loop): the watchdog, the end-of-travel check (whether armed or not), the
        driver's fault lines (``driver_ok`` False: DIAGA/ENA or DIAGB/ENB pulled low), and in
        the MCU's loop its law on the counts (cart ``x_counts``, rod ``theta_counts``)."""
        silent = self.armed and now - self.last_command_t >= WATCHDOG_S - 1e-9
        if silent and self.loop == Loop.PC:
            self.latch(Fault.WATCHDOG, now)
        elif silent and self.phase == LINKED:
            self.phase, self.phase_ticks, self.pc_duty = HOLD, 0, 0
            self.on_event(now, PC_LOST)
        if abs(x_counts) > self.x_limit_counts:
            self.latch(Fault.END_OF_TRAVEL, now)
        if not driver_ok:
            self.latch(Fault.DRIVER, now)
        if self.armed and self.loop == Loop.MCU:
            self._loop_tick(now, x_counts, theta_counts)
        if self.armed:
            self._record()

    def _record(self) -> None:
        """This tick in the report (LOOP_REPORT): the applied duty, and whether the MCU's own
        law drove it."""
        n, low, high, total, law = self._report
        d = self.duty
        if n == 0:
            low = high = d
        drove = self.loop == Loop.MCU and self.phase != REST and self.law_mode != CODE[OFF]
        self._report = (
            min(n + 1, 0xFFFF),
            min(low, d),
            max(high, d),
            _int32(total + d),
            min(law + drove, 0xFFFF),
        )

    def _loop_tick(self, now: float, x: int, c: int) -> None:
        """One tick of the MCU's loop: its law, the PC's duty where the law is off, and after
        the PC is lost the hold, the rest and the disarm."""
        dep = self.deployment
        if self.phase != REST:
            duty, self.law_mode = self._law.step(x, c)
            if self.phase == LINKED:
                self.duty = self.pc_duty if self.law_mode == CODE[OFF] else duty
                return
            self.phase_ticks += 1
            if self.law_mode != CODE[OFF] and self.phase_ticks <= dep.hold:
                self.duty = duty
                return
            self.phase, self.phase_ticks, self.still = REST, 0, 0
            self.on_event(now, RESTING)
        self.duty, dx = self._law.rest(x, c)
        self.phase_ticks += 1
        self.still = self.still + 1 if dx == 0 else 0
        if self.still >= STILL_TICKS or self.phase_ticks >= dep.rest:
            self.on_event(now, RESTED)
            self.latch(Fault.WATCHDOG, now)

    def _select(self, loop: Loop, ident: int, now: float) -> None:
        """LOOP_SELECT: the MCU's loop is taken only armed, linked, and for the law it holds;
        the PC's loop back only while the PC is linked. Anything else changes nothing."""
        if loop == self.loop or not self.armed or self.phase != LINKED:
            return
        if loop == Loop.MCU:
            if self.ident is None or ident != self.ident:
                self.on_event(now, f"loop select refused: law 0x{ident:04x} is not this MCU's")
                return
            self.loop, self.pc_duty, self.law_mode = Loop.MCU, self.duty, CODE[OFF]
            self._law = McuLoop(self.deployment.law)  # its ring starts at the next tick
            self.last_command_t = now
            self.on_event(now, MCU_LOOP_ON)
        else:
            self.loop, self.duty = Loop.PC, self.pc_duty
            self.last_command_t = now
            self.on_event(now, PC_LOOP_ON)

    def latch(self, fault: Fault, now: float) -> None:
        """Latch ``fault``: motor off and disarmed until the next ARM. A fault that is already
        latched changes nothing and reports nothing (a storm goes on frame after frame)."""
        if self.faults & fault:
            return
        self.faults |= fault
        self.on_event(now, f"fault {fault.name}")
        self._disarm(now, "disarmed by fault")

    def reboot(self, now: float, quiet: bool = False) -> None:
        """A reset of the MCU (power-on, brown-out, the hardware WDT, a pressed button): every
        state is lost and it boots disarmed, with no fault latched and BOOTED set."""
        self.armed = False
        self.booted = True
        self.duty = 0
        self.faults = Fault(0)
        self.last_command_t = now
        self._leave_loop()
        self._report = (0, 0, 0, 0, 0)  # ticks, lowest, highest and total duty, law ticks
        self._bad_times: deque[float] = deque()
        if not quiet:
            self.on_event(now, "reboot")

    def _arm(self, now: float) -> None:
        if self.armed:
            return  # ARM while armed changes nothing
        x, _ = self.sample()
        if abs(x) > self.x_limit_counts:
            self.faults |= Fault.END_OF_TRAVEL  # refused: nothing is cleared
            self.on_event(now, "arm refused: cart beyond the rail")
            return
        cleared = self.faults
        self.faults = Fault(0)
        self.booted = False
        self.armed = True
        self.duty = 0  # nothing runs until the next MOTOR_COMMAND
        self.last_command_t = now  # the watchdog starts at ARM
        self._bad_times.clear()  # a fresh storm window
        self._report = (0, 0, 0, 0, 0)  # and a fresh report
        self.on_event(now, f"armed (cleared {cleared.name})" if cleared else "armed")

    def _disarm(self, now: float, why: str) -> None:
        was = self.armed
        self.armed = False
        self.duty = 0
        self._leave_loop()
        if was:
            self.on_event(now, why)

    def _leave_loop(self) -> None:
        """Back to the PC's loop (every disarm, fault and reboot)."""
        self.loop, self.phase, self.phase_ticks, self.still = Loop.PC, LINKED, 0, 0
        self.pc_duty, self.law_mode = 0, CODE[OFF]
