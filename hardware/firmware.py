"""The microcontroller's duties (hardware/PROTOCOL.md, "Firmware duties") as a pure state
machine: frames and time in, reply bytes and the PWM duty out. The emulator runs it in front of
the twin; a firmware author can read it as the reference behaviour.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from hardware import protocol as P
from hardware.protocol import Fault, Frame, MsgType, Status

#: Silence (s) after which the watchdog stops the motor and latches a fault.
WATCHDOG_S = 0.100
#: More than this many bad frames within STORM_WINDOW_S latch FRAMING_STORM.
STORM_FRAMES = 10
STORM_WINDOW_S = 1.0


class Firmware:
    """State: armed or not, latched faults, the applied duty, the watchdog timer.

    Args:
        pwm_levels: the largest |duty|.
        x_limit_counts: |cart count| beyond this latches END_OF_TRAVEL.
        sample: returns (x_counts, theta_counts) of the encoders now.
        on_event: called with a short text on every change (arm, disarm, fault, ...).
    """

    def __init__(self, pwm_levels: int, x_limit_counts: int,
                 sample: Callable[[], tuple[int, int]],
                 on_event: Callable[[float, str], None] = lambda t, text: None) -> None:
        self.pwm_levels = pwm_levels
        self.x_limit_counts = x_limit_counts
        self.sample = sample
        self.on_event = on_event
        self.armed = False        # boots disarmed
        self.duty = 0             # with the motor off
        self.faults = Fault(0)
        self.last_command_t = 0.0
        self._bad_times: deque[float] = deque()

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
        return s

    def handle(self, frame: Frame, now: float, now_us: int) -> bytes:
        """Act on one valid frame at time ``now`` (s); return the reply's bytes."""
        if frame.type == MsgType.STATE_REQUEST:
            x, theta = self.sample()
            return P.state_reply(frame.seq, x, theta, now_us, self.status, self.faults)
        if frame.type == MsgType.MOTOR_COMMAND:
            (duty,) = frame.fields()
            self.last_command_t = now
            self.duty = max(-self.pwm_levels, min(self.pwm_levels, duty)) if self.armed else 0
        elif frame.type == MsgType.ARM:
            self._arm(now)
        elif frame.type == MsgType.DISARM:
            self._disarm(now, "disarmed")
        else:                       # a reply type sent to the MCU: ignore, but answer
            pass
        return P.ack(frame.seq, self.status, self.faults, self.duty)

    def bad_frame(self, now: float) -> None:
        """Count a frame that failed to decode; a storm of them latches a fault."""
        self._bad_times.append(now)
        while self._bad_times and self._bad_times[0] < now - STORM_WINDOW_S:
            self._bad_times.popleft()
        if len(self._bad_times) > STORM_FRAMES:
            self.latch(Fault.FRAMING_STORM, now)

    def tick(self, now: float, x_counts: int) -> None:
        """Periodic duties: the watchdog and the end-of-travel check."""
        if self.armed and now - self.last_command_t > WATCHDOG_S:
            self.latch(Fault.WATCHDOG, now)
        if abs(x_counts) > self.x_limit_counts and not self.faults & Fault.END_OF_TRAVEL:
            self.latch(Fault.END_OF_TRAVEL, now)

    def latch(self, fault: Fault, now: float) -> None:
        """Latch ``fault``: motor off and disarmed until the next ARM. A fault that is already
        latched changes nothing and reports nothing (a storm goes on frame after frame)."""
        if self.faults & fault:
            return
        self.faults |= fault
        self.on_event(now, f"fault {fault.name}")
        self._disarm(now, "disarmed by fault")

    def reboot(self, now: float) -> None:
        """A reset of the MCU (brown-out, a watchdog reset, a pressed button): every state is
        lost and it boots as at power-on, disarmed with no fault latched."""
        self.armed = False
        self.duty = 0
        self.faults = Fault(0)
        self.last_command_t = now
        self._bad_times.clear()
        self.on_event(now, "reboot")

    def _arm(self, now: float) -> None:
        x, _ = self.sample()
        cleared = self.faults
        self.faults = Fault(0)
        if abs(x) > self.x_limit_counts:
            self.faults = Fault.END_OF_TRAVEL          # the condition persists: stay disarmed
            self.on_event(now, "arm refused: cart beyond the rail")
            return
        self.armed = True
        self.last_command_t = now
        self.on_event(now, f"armed (cleared {cleared.name})" if cleared else "armed")

    def _disarm(self, now: float, why: str) -> None:
        was = self.armed
        self.armed = False
        self.duty = 0
        if was:
            self.on_event(now, why)
