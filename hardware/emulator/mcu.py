"""The MCU and the rig behind it, on any clock: bytes and a time in, bytes out.

:class:`Mcu` runs the firmware duties of hardware/firmware.py in front of the MuJoCo twin (held
still at its initial state until the first ARM, as a person holds the rod until the controller
starts), with the faults of a fault plan (hardware.emulator.faults). It knows nothing of ports
or of the wall clock, so it runs in real time behind a pty (hardware.emulator.server) and in
virtual time behind an in-process port (hardware/virtual.py), with the same code. It drives the
twin only through SimRig's own methods (hold_still, step_to, set_volts, read, state).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from controller import encoder
from controller.estimator import CLOCK_WRAP_US
from controller.mcu_law import TICK_S, deployment
from controller.params import Params
from controller.rig import duty_volts
from hardware import protocol as P
from hardware.firmware import LOOP_EVENTS, Firmware, travel_limit_counts
from hardware.emulator.faults import FaultInjector, FaultPlan, parse_faults
from hardware.protocol import Fault
from twin.simrig import HANGING_AT_REST, SimRig

__all__ = ["HANDLING_S", "EmulatorSetup", "Mcu", "FaultPlan", "parse_faults"]

#: The emulated rod's hinge has a real bearing's damping (N m s/rad) unless the user says
#: otherwise: the twin's, the paper's model, has none, and an undamped rod never comes to rest
#: after an excitation, so commissioning, which waits for that, could never finish.
BEARING_DAMPING = 0.002


def emulated_params() -> Params:
    """The emulator's default parameters: the twin's, with the bearing's damping."""
    return Params().replace(rod_damping=BEARING_DAMPING)


#: The MCU's time from the last byte of a request to the first byte of its reply, s.
HANDLING_S = 50e-6


@dataclass(frozen=True)
class EmulatorSetup:
    """How an emulated rig starts and what it injects and reports: what :class:`Mcu`,
    :class:`~hardware.emulator.avr.AvrMcu` and :class:`~hardware.emulator.server.Emulator`
    take besides the twin's parameters. The defaults are a quiet rig hanging at rest.

    Attributes:
        init: the twin's true initial state (x m, x_dot m/s, theta rad, theta_dot rad/s),
            held still until the first ARM; hanging at rest by default (theta = pi). Stored as
            4 floats; whether x is within the end stops is checked against the parameters
            when the twin is built.
        seed: seeds the sensor noise and the fault injection.
        faults: what to inject (:class:`~hardware.emulator.faults.FaultPlan`, as
            :func:`~hardware.emulator.faults.parse_faults` reads it from ``--faults``); none
            by default.
        trace: report an event for every motor command (what was asked, what was applied).
    """

    init: tuple[float, float, float, float] = HANGING_AT_REST
    seed: int = 0
    faults: FaultPlan = FaultPlan()
    trace: bool = False

    def __post_init__(self) -> None:
        try:
            init = tuple(float(v) for v in self.init)
        except (TypeError, ValueError):
            init = ()
        if len(init) != 4 or not all(math.isfinite(v) for v in init):
            raise ValueError(
                f"init {self.init!r} must be 4 finite numbers: x, x_dot, theta, theta_dot "
                "(m, m/s, rad, rad/s)"
            )
        object.__setattr__(self, "init", init)
        if not isinstance(self.faults, FaultPlan):
            raise TypeError(
                f"faults must be a FaultPlan (parse_faults gives one), not {self.faults!r}"
            )


class Mcu:
    """The MCU and the rig behind the serial line, driven by a caller's clock.

    The caller gives every byte that arrives with :meth:`receive`, lets time pass with
    :meth:`update`, and sends what :meth:`transmit` returns. Times are s on the caller's clock,
    which is also the MCU's.

    Args:
        params: the twin's parameters (the same --set/--params as sim.py).
        setup: where the twin starts, the seed, the faults to inject and whether to trace
            (:class:`EmulatorSetup`; by default hanging at rest, seed 0, no faults, no trace).
        on_event: called with (time s, text) for every event.
    """

    def __init__(
        self,
        params: Params,
        setup: EmulatorSetup = EmulatorSetup(),
        *,
        on_event: Callable[[float, str], None] = lambda t, text: None,
    ) -> None:
        self.params = params
        self.setup = setup
        self.rig = SimRig(params, init=setup.init, seed=setup.seed)
        self.rig.connect()
        self.faults = FaultInjector(setup.faults, setup.seed)
        self.on_event = on_event
        self.firmware = self._make_firmware()
        self.decoder = P.StreamDecoder()
        self.unplugged = False
        self.driver_ok = True  # the driver's fault lines (DIAGA/ENA, DIAGB/ENB) high
        self._held = True  # the twin is held at its start (by hand) until first ARM
        self._boot_time = 0.0  # time (s) of the last (re)boot: t_us counts from it
        self._origin = (0, 0)  # encoder counts at the last reboot
        self._outbox: list[tuple[float, bytes]] = []
        self._next_tick = 0  # the firmware's next tick in the MCU's loop, in TICK_S from 0

    # --- what the caller drives ---------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> None:
        """Bytes that arrived at ``now``: each complete frame is handled in wire order, after
        the firmware's ticks up to ``now`` (a frame that arrives after a deadline finds the
        watchdog's verdict already given, F6)."""
        self.update(now)
        data = self.faults.corrupt(data, now)
        for frame in self.decoder.events(data):
            if frame is P.BAD_FRAME:
                self.firmware.bad_frame(now)
                continue
            self.faults.heard(now)
            reply = self.firmware.handle(frame, now, self.t_us(now))
            if reply is not None:
                self._outbox.append((now + HANDLING_S + self.faults.delay(now), reply))
            if self.setup.trace and frame.type == P.MsgType.MOTOR_COMMAND:
                self.on_event(
                    now,
                    f"command seq={frame.seq} duty={frame.fields()[0]} "
                    f"applied={self.firmware.duty}",
                )
        self.rig.set_volts(self.volts())  # as the firmware drives the bridge after a frame

    def update(self, now: float) -> None:
        """Let time run to ``now``: scheduled faults, the physics, and at each of the
        firmware's safety ticks (every TICK_S since 0, as the firmware's Timer1) its periodic
        duties (watchdog, end of travel, the MCU's law) and the motor voltage they leave; the
        physics in its own steps between them."""
        self._scheduled_faults(now)
        while self._next_tick * TICK_S <= now + 1e-12:
            self._tick(self._next_tick * TICK_S)
            self._next_tick += 1
        self._step_to(now)

    def _tick(self, now: float) -> None:
        self._step_to(now)
        x_counts, theta_counts = self._sample()
        self.firmware.tick(now, x_counts, theta_counts, self.driver_ok)
        self.rig.set_volts(self.volts())

    def transmit(self, now: float) -> bytes:
        """The reply bytes due by ``now`` (empty if none, or if the TX line is dead)."""
        due = [b for t, b in self._outbox if t <= now]
        if not due:
            return b""
        self._outbox = [(t, b) for t, b in self._outbox if t > now]
        if self.faults.muted(now):
            return b""
        copies = self.faults.copies(now)
        return b"".join(self.faults.corrupt(reply, now) for reply in due for _ in range(copies))

    def next_due(self) -> float | None:
        """When the next reply is due (s), or None."""
        return min((t for t, _ in self._outbox), default=None)

    def stop(self) -> None:
        """Motor off (the emulator is closing)."""
        self.rig.set_volts(0.0)

    # --- the MCU's view --------------------------------------------------------------------
    def t_us(self, now: float) -> int:
        """The MCU's microsecond clock at ``now`` (s): 1 us resolution, counted from its
        last boot, wrapping at 2^32."""
        return round((now - self._boot_time) * 1e6) % CLOCK_WRAP_US

    def volts(self) -> float:
        """The motor voltage the applied duty gives, V."""
        p = self.params
        return duty_volts(self.firmware.duty, p.voltage_limit, p.pwm_levels)

    def _sample(self) -> tuple[int, int]:
        reading = self.rig.read()
        return reading.x_counts - self._origin[0], reading.theta_counts - self._origin[1]

    def _make_firmware(self):
        """The firmware duties: the Python model (hardware/firmware.py), with the MCU's law
        designed from the emulator's parameters (the firmware's build does the same)."""
        p = self.params
        return Firmware(
            p.pwm_levels, travel_limit_counts(p), self._sample, self._event, deployment(p)
        )

    def _event(self, now: float, text: str) -> None:
        """An event of the firmware; those of the MCU's loop carry where the twin is, so the
        trace shows the rod up (or not) and the cart's place at each step."""
        if text in LOOP_EVENTS:
            x, x_dot, theta, _ = self.rig.state()
            lean = encoder.wrap_angle(theta)  # from upright, wrapped
            text += f" (x {x:+.3f} m, x_dot {x_dot:+.3f} m/s, theta {lean:+.3f} rad)"
        self.on_event(now, text)

    def _scheduled_faults(self, now: float) -> None:
        """The unplug, latch and reboot of the fault plan, each once, when its time comes."""
        for fault in self.faults.due(now):
            if fault == "close":
                self.unplugged = True
                self.on_event(now, "port closed (unplug)")
            elif fault == "latch":
                self.firmware.latch(Fault.END_OF_TRAVEL, now)
            else:
                self._reboot(now)

    def _hand(self, now: float) -> None:
        """A person's hand on the held twin (the plan's push and tilt)."""
        dx, dtilt = self.faults.hand(now)
        if dx or dtilt:
            x, _, theta, _ = self.rig.init
            # The tip toward +X: x_tip = x + l sin(theta), so from hanging theta decreases.
            self.rig.set_state((x + dx, 0.0, theta - dtilt if theta > 0 else theta + dtilt, 0.0))

    def _reboot(self, now: float) -> None:
        reading = self.rig.read()
        self._origin = (reading.x_counts, reading.theta_counts)
        self._boot_time = now
        self.firmware.reboot(now)

    def _step_to(self, now: float) -> None:
        if self._held:
            if not self.firmware.armed:
                self.rig.hold_still(now)  # the clock runs; the rod is held still
                self._hand(now)
                return
            self._held = False
            self.faults.start(now)
        self.rig.step_to(now)
