"""SerialRig: the real rig (or its emulator) over RS-232 with protocol v1, behind the Rig
interface. Each control period costs two transactions: STATE_REQUEST -> STATE_REPLY in read(),
MOTOR_COMMAND -> ACK in write(). With ``loop="mcu"`` (protocol v1.2) the MCU's own law closes
the loop where the rod is within the switch angle, and the PC's commands drive elsewhere (the
swing-up); the PC observes, and its log's ``applied_volts`` are the MCU's duty.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path
from typing import Any

import serial

from controller.mcu_law import deployment
from controller.pacing import SYSTEM_CLOCK, Clock
from controller.params import Params
from controller.rig import (  # the two exceptions are the Rig interface's, raised here
    FaultBeforeRunWarning,
    Reading,
    Rig,
    RigFault,
    duty_volts,
    quantise_volts,
)
from controller.estimator import CLOCK_WRAP_US
from hardware import protocol as P
from hardware.firmware import WATCHDOG_S
from hardware.protocol import Fault, Loop, MsgType, Status

#: How long (s) the PC waits for each reply: wire time ~2 ms at P.BAUD, plus margin for the
#: MCU and a USB adapter's 1 ms latency timer.
REPLY_TIMEOUT = 0.010
#: How long (s) connect() asks a silent MCU before it gives up: opening the port resets many
#: boards (an Arduino's DTR line), whose bootloader keeps the firmware from answering for
#: 0.5-2 s, and an emulator process that is still starting answers late too.
CONNECT_TIMEOUT = 3.0
#: How long (s) connect() waits for each answer to its first DISARM.
FIRST_REPLY_WAIT = 0.1
LIST_PORTS_HINT = "list the ports with: python -m serial.tools.list_ports"


class LatencyTimerWarning(UserWarning):
    """A USB-serial adapter buffers replies for more than 1 ms."""


def usb_latency_timer(port: str, sysfs: Path = Path("/sys/bus/usb-serial/devices")) -> int | None:
    """The latency_timer (ms) of a USB-serial adapter behind ``port``, or None if not one."""
    name = os.path.basename(os.path.realpath(port)) if port.startswith("/") else port
    if not re.fullmatch(r"ttyUSB\d+", name):
        return None
    try:
        return int((sysfs / name / "latency_timer").read_text().strip())
    except (OSError, ValueError):
        return None


def latency_warning(port: str, sysfs: Path = Path("/sys/bus/usb-serial/devices")) -> str | None:
    """A warning text if the adapter's latency_timer is above 1 ms, else None."""
    timer = usb_latency_timer(port, sysfs)
    if timer is None or timer <= 1:
        return None
    name = os.path.basename(os.path.realpath(port))
    return (
        f"{port}: USB-serial latency_timer is {timer} ms, which delays every reply; set it "
        f"to 1 ms: echo 1 | sudo tee /sys/bus/usb-serial/devices/{name}/latency_timer"
    )


class SerialRig(Rig):
    """The rig over a serial port.

    Args:
        port: a device path (``/dev/ttyUSB0``), a pyserial URL (``socket://127.0.0.1:5555``),
            or an open pyserial-like port object (a test's in-process port).
        params: the run's parameters (voltage limit, PWM levels).
        baud: the line rate, bit/s (8N1; the protocol's P.BAUD by default).
        reply_timeout: how long (s) to wait for each reply.
        max_misses: consecutive missed or corrupt replies that trigger the safe stop.
        connect_timeout: how long (s) :meth:`connect` keeps asking an MCU that has not yet
            answered (one booting after the port's opening reset it), each ask waiting up to
            0.1 s, before it says the port is silent.
        clock: where time is read (s) for deadlines and timing; the wall clock by default, a
            virtual one with an in-process port.
        loop: ``pc`` (the PC closes the loop, protocol v1.1 and on) or ``mcu`` (the MCU's law
            does, v1.2: LOOP_SELECT right after the ARM, naming the law these ``params``
            design; the MCU refuses another).

    Arming: the first write() of a session arms the MCU, so its watchdog (WATCHDOG_S) starts with
    the first command; :meth:`stop` (the loop's end of a run) disarms it at once. Nothing
    else ever arms: after a fault, a safe stop or a disarm, writes of 0 V are no-ops and any
    other write raises :class:`RigFault`. A new session (connect) is needed to drive the
    motor again. A fault latched before the session's ARM (by an earlier run) is a
    :class:`FaultBeforeRunWarning`, not an error: that ARM clears it.
    """

    def __init__(
        self,
        port: str | Any,
        params: Params,
        baud: int = P.BAUD,
        reply_timeout: float = REPLY_TIMEOUT,
        max_misses: int = 3,
        connect_timeout: float = CONNECT_TIMEOUT,
        clock: Clock = SYSTEM_CLOCK,
        loop: str = "pc",
    ) -> None:
        if loop not in ("pc", "mcu"):
            raise ValueError(f"loop = {loop!r}; give 'pc' or 'mcu'")
        self.loop = loop
        self._ident = deployment(params).ident() if loop == "mcu" else None
        if isinstance(port, str):
            self.port_name, self._port_object = port, None
        else:
            self.port_name, self._port_object = getattr(port, "name", repr(port)), port
        self.params = params
        self.baud = baud
        self.reply_timeout = reply_timeout
        self.max_misses = max_misses
        self.connect_timeout = connect_timeout
        self.clock = clock
        self.ser = None
        self.decoder = P.StreamDecoder()
        self._seq = 0
        self.misses = 0
        self.last_faults = Fault(0)
        #: The faults the MCU had latched from an earlier run, seen before this run's ARM.
        self.faults_before_run = Fault(0)
        self._last_read_t: float | None = None
        self._armed = False
        self._may_arm = False
        self._last_t_us: int | None = None
        self._last_command_sent: float | None = None
        self._last_reply_seen: float | None = None
        self._largest_command_gap = 0.0
        self.version: tuple[int, int] | None = None

    # --- Rig interface ----------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port exclusively, flush it, and check the MCU answers (disarmed)."""
        if self._port_object is not None:
            self.ser = self._port_object
        else:
            try:
                self.ser = serial.serial_for_url(
                    self.port_name,
                    baudrate=self.baud,
                    timeout=0.001,
                    write_timeout=0.05,
                    exclusive=True,
                )
            except (serial.SerialException, ValueError, OSError) as exc:
                raise RigFault(
                    f"cannot open serial port {self.port_name!r}: {exc}; {LIST_PORTS_HINT}"
                ) from None
            text = latency_warning(self.port_name)
            if text:
                warnings.warn(text, LatencyTimerWarning, stacklevel=2)
        self.ser.reset_input_buffer()
        self._first_contact()
        self._check_version()
        self._armed = False
        self._may_arm = True

    def _first_contact(self) -> None:
        """DISARM until the MCU first answers, for up to ``connect_timeout`` (P1). Until it
        has answered once, silence is not a miss: a board that the port's opening reset is
        still in its bootloader, an emulator still loading its model."""
        start = self.clock.now()
        asks = 0
        while True:
            seq = self._next_seq()
            self._send(P.disarm(seq))
            asks += 1
            if self._await(seq, MsgType.ACK, FIRST_REPLY_WAIT) is not None:
                self.misses = 0
                self._last_reply_seen = self.clock.now()
                return
            waited = self.clock.now() - start
            if waited >= self.connect_timeout:
                raise RigFault(
                    f"nothing on {self.port_name!r} answered this PC: {asks} DISARMs in "
                    f"{waited:.1f} s had no valid reply (at {self.baud} baud). Check that this "
                    f"is the rig's port ({LIST_PORTS_HINT}), that the MCU is powered and its "
                    "firmware flashed (README, 'Flashing the firmware'), and that the baud "
                    "rate is the firmware's (hardware/PROTOCOL.md)"
                )

    def _check_version(self) -> None:
        """The MCU must speak protocol v1.1 and agree on the PWM range."""
        try:
            reply = self._transact(P.version_request, MsgType.VERSION_REPLY)
        except RigFault:
            raise RigFault(
                f"the MCU on {self.port_name!r} answers but not VERSION_REQUEST: "
                "its firmware predates protocol v1.1; flash hardware/firmware "
                "(README, 'Flashing the firmware')"
            ) from None
        major, minor, levels = reply.fields()
        if major != P.VERSION or minor < P.OLDEST_MINOR:
            self._safe_stop()
            raise RigFault(
                f"the MCU speaks protocol v{major}.{minor}, this PC v{P.VERSION}."
                f"{P.MINOR} (and v{P.VERSION}.{P.OLDEST_MINOR}); flash the firmware of this version"
            )
        if self.loop == "mcu" and minor < P.LOOP_MINOR:
            self._safe_stop()
            raise RigFault(
                f"the MCU speaks protocol v{major}.{minor}, which has no LOOP_SELECT: its "
                f"firmware cannot close the loop itself; flash v{P.VERSION}.{P.LOOP_MINOR} "
                "firmware (make -C hardware/firmware), or run with --loop pc"
            )
        if levels != self.params.pwm_levels:
            self._safe_stop()
            raise RigFault(
                f"the MCU's PWM range is +/-{levels}, the parameters say "
                f"pwm_levels = {self.params.pwm_levels}; set --set "
                f"pwm_levels={levels} or flash matching firmware"
            )
        self.version = (major, minor)
        self._levels = levels

    def context(self) -> dict:
        """What a log's context holds of this rig, once connected: the port, the line rate,
        the firmware's protocol version ("1.2") and PWM range, and who closes the loop
        (controller.runlog.run_context)."""
        version = f"{self.version[0]}.{self.version[1]}" if self.version else None
        return {
            "port": self.port_name,
            "baud": getattr(self.ser, "baudrate", None),
            "firmware_version": version,
            "pwm_levels": getattr(self, "_levels", None),
            "loop": self.loop,
        }

    def _arm(self) -> None:
        self._may_arm = False  # one ARM a run, whatever its outcome
        # Armed from the moment the ARM may be on the wire: a stop cut short (a Ctrl-C while
        # the ACK is awaited) then sends 0 V and DISARM, not nothing (the MCU was left armed).
        self._armed = True
        for _ in range(self.max_misses):
            ack = self._transact(P.arm, MsgType.ACK, once=True)
            if ack is not None:
                status, faults, _ = ack.fields()
                break
            # The ARM's reply was lost. Ask what the MCU did rather than ARM again: a second
            # ARM would clear a fault latched since the first (D3) without a word (P2).
            *_, status, faults = self._transact(P.state_request, MsgType.STATE_REPLY).fields()
            if status & Status.ARMED or faults:
                break  # it took the ARM, or has a fault to report: never ARM again
        if not status & Status.ARMED:
            self._safe_stop()
            raise RigFault(
                f"the rig refused to arm (faults: {Fault(faults)!r}); "
                "check the cart is within the rail and try again"
            )
        if self.loop == "mcu":
            ack = self._transact(lambda seq: P.loop_select(seq, Loop.MCU, self._ident), MsgType.ACK)
            if not ack.fields()[0] & Status.MCU_LOOP:
                self._safe_stop()
                raise RigFault(
                    f"the MCU refused to close the loop: the law its firmware holds is not "
                    f"the one these parameters design (identity 0x{self._ident:04x}); rebuild "
                    "and flash the firmware with the same parameters (make -C hardware/"
                    "firmware PARAMS=your.toml), or run with --loop pc"
                )

    def read(self) -> Reading:
        """Ask for the counts; returns them with the MCU time and the round-trip time."""
        t0 = self.clock.now()
        reply = self._transact(P.state_request, MsgType.STATE_REPLY)
        rtt = self.clock.now() - t0
        x, theta, t_us, status, faults = reply.fields()
        self._check_faults(status, faults)
        self._check_clock(t_us)
        period = 0.0 if self._last_read_t is None else t0 - self._last_read_t
        self._last_read_t = t0
        extra = {"rtt_ms": rtt * 1e3, "period_ms": period * 1e3}
        if self.loop == "mcu":
            extra.update(self._mcu_report())
        return Reading(x, theta, t_us, flags=status | (faults << 8), extra=extra)

    def _mcu_report(self) -> dict[str, float]:
        """The MCU's own ticks since the last period (LOOP_REPORT, v1.2): how many, how many
        its law drove, and the volts it applied: their mean, lowest and highest."""
        ticks, low, high, total, law = self._transact(
            P.loop_report_request, MsgType.LOOP_REPORT
        ).fields()
        p = self.params

        def volts(duty: float) -> float:
            return duty_volts(duty, p.voltage_limit, p.pwm_levels)

        return {
            "mcu_ticks": ticks,
            "mcu_law_ticks": law,
            "mcu_volts_mean": volts(total / ticks) if ticks else 0.0,
            "mcu_volts_min": volts(low),
            "mcu_volts_max": volts(high),
        }

    def write(self, volts: float) -> float:
        """Send the PWM duty for ``volts``; return the volts the MCU reports it applied."""
        p = self.params
        _, duty = quantise_volts(volts, p.voltage_limit, p.pwm_levels)
        if not self._armed:
            if self._may_arm:
                self._arm()
            elif duty == 0:
                return 0.0  # stopped: 0 V and DISARM were already sent
            else:
                raise RigFault(
                    f"{volts:.3g} V commanded but the rig is disarmed after a "
                    "stop; it is re-armed only by a new run"
                )
        ack = self._transact(lambda seq: P.motor_command(seq, duty), MsgType.ACK)
        now = self.clock.now()
        if self._last_command_sent is not None:
            self._largest_command_gap = max(
                self._largest_command_gap, now - self._last_command_sent
            )
        self._last_command_sent = now
        status, faults, applied = ack.fields()
        self._check_faults(status, faults)
        return duty_volts(applied, p.voltage_limit, p.pwm_levels)

    def stop(self) -> None:
        """The end of a run (the loop calls it after the last period): MOTOR_COMMAND 0, then
        DISARM, each with its ACK, at once. Whatever the PC does next (writing the log, the
        plots) the MCU is disarmed, so its watchdog does not trip on the silence after the
        run and leave a fault latched for the next one. A fault the last ACK reports is
        raised as in a period (RigFault, after the safe stop), the DISARM's too. Nothing
        re-arms afterwards (P2). Does nothing when not armed: the rig counts as armed until
        the DISARM's ACK is in, so a stop cut short (a Ctrl-C) is sent again."""
        if not self._armed:
            return
        ack = self._transact(lambda seq: P.motor_command(seq, 0), MsgType.ACK)
        sent = self.clock.now()
        self._check_faults(*ack.fields()[:2])  # a fault's timing: the commands before this
        self._last_command_sent = sent  # the DISARM's errors count this one too
        ack = self._transact(P.disarm, MsgType.ACK)
        self._armed = False
        self._may_arm = False
        self._check_faults(*ack.fields()[:2])  # disarmed now: any fault is raised

    def begin_run(self) -> None:
        """A new run on this connection, after :meth:`stop`: its first motor command sends
        ARM again (P2: one ARM a run). A fault the last run latched is then seen before the
        ARM (:class:`FaultBeforeRunWarning`), and the ARM clears it (D3) or is refused.

        Raises:
            RuntimeError: a run is still armed; stop() it first.
        """
        if self._armed:
            raise RuntimeError("a run is still armed: call stop() before begin_run()")
        self._may_arm = True
        self.faults_before_run = Fault(0)
        self._last_read_t = None
        self._last_command_sent = None
        self._largest_command_gap = 0.0

    def close(self) -> None:
        """Motor to 0 V and disarm (best effort: the port may be gone), then close the port."""
        if self.ser is None:
            return
        self._safe_stop()
        try:
            self.ser.close()
        except (serial.SerialException, OSError):
            pass
        self.ser = None

    # --- transactions -----------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _transact(self, build, expected: MsgType, once: bool = False) -> P.Frame | None:
        """Send a request; return the reply with its sequence number, retrying up to
        ``max_misses`` consecutive misses, then safe-stop and raise RigFault. With ``once``, a
        miss returns None instead of sending the request again (an ARM: P2)."""
        while True:
            seq = self._next_seq()
            self._send(build(seq))
            reply = self._await(seq, expected)
            if reply is not None:
                self.misses = 0
                self._last_reply_seen = self.clock.now()
                return reply
            self.misses += 1
            if once and self.misses < self.max_misses:
                return None
            if self.misses >= self.max_misses:
                self._safe_stop()
                raise RigFault(
                    f"no valid reply from {self.port_name!r} to {self.misses} consecutive "
                    f"requests (last: {expected.name} seq {seq}, each given "
                    f"{self.reply_timeout * 1e3:g} ms; {self._timing_text()}); safe stop: "
                    "0 V commanded and disarmed. Check the cable, the baud rate and that the "
                    "firmware speaks protocol v1 (hardware/PROTOCOL.md)"
                )

    def _send(self, data: bytes) -> None:
        if self.ser is None:
            raise RigFault(
                f"serial port {self.port_name!r} is closed (the rig was closed, or a safe stop "
                "closed it); connect() it again, or open a new SerialRig"
            )
        started = self.clock.now()
        try:
            self.ser.write(data)
        except serial.SerialTimeoutException:
            # The port is there, but its output did not drain: a full buffer, not a lost port.
            took = (self.clock.now() - started) * 1e3
            timeout = getattr(self.ser, "write_timeout", None)
            limit = f"its write timeout of {timeout * 1e3:g} ms" if timeout else "its timeout"
            raise RigFault(
                f"writing {len(data)} bytes to serial port {self.port_name!r} took {took:.1f} ms, "
                f"past {limit}: the port is open, but the line did not take them (its output "
                "buffer is full: the MCU, or its USB adapter, is not reading, or this PC was "
                f"paused); {self._timing_text()}. Check that the firmware runs and that the "
                "baud rate is the MCU's"
            ) from None
        except (serial.SerialException, OSError) as exc:
            raise RigFault(
                f"serial port {self.port_name!r} vanished while writing ({exc}); "
                "check the USB cable and the rig's power"
            ) from None

    def _await(self, seq: int, expected: MsgType, timeout: float | None = None) -> P.Frame | None:
        """The reply to ``seq``, or None after ``timeout`` s (``reply_timeout`` by default).
        The buffer is read once more after the deadline, so a pause of this process (not of
        the rig) is not a miss."""
        deadline = self.clock.now() + (self.reply_timeout if timeout is None else timeout)
        while True:
            try:
                data = self.ser.read(max(1, self.ser.in_waiting))
            except (serial.SerialException, OSError) as exc:
                raise RigFault(
                    f"serial port {self.port_name!r} vanished while reading "
                    f"({exc}); check the USB cable and the rig's power"
                ) from None
            for frame in self.decoder.feed(data):
                if frame.seq == seq and frame.type == expected:
                    return frame  # anything else (stale, duplicate) is discarded
            if self.clock.now() >= deadline:
                return None

    def _check_faults(self, status: int, faults: int) -> None:
        self.last_faults = Fault(faults)
        if self._armed and status & Status.PC_LOST:
            self._safe_stop()
            step = "braking the cart to rest" if status & Status.RESTING else "holding the rod"
            raise RigFault(
                f"the MCU lost this PC ({WATCHDOG_S * 1e3:g} ms without a frame; "
                f"{self._timing_text()}) and "
                f"was {step} by itself (status {Status(status).name}); the PC stopped the run "
                "(0 V, disarmed). Check the PC's load, the cable and the USB adapter's "
                "latency, then re-run"
            )
        if faults and not self._armed and self._may_arm:
            # Latched before this run's ARM, by an earlier run's stop: the MCU is disarmed and
            # the motor off. The user starting a new run is what clears it (P2): the ARM does.
            fault = Fault(faults)
            if fault != self.faults_before_run:
                self.faults_before_run = fault
                warnings.warn(
                    f"the MCU has {fault.name} latched from before this run (motor off): "
                    f"{_hint(fault)}. This run's ARM clears it",
                    FaultBeforeRunWarning,
                    stacklevel=2,
                )
            return
        if faults:
            self._safe_stop()
            fault = Fault(faults)
            hint = self._timing_text() if fault & Fault.WATCHDOG else ""
            raise RigFault(
                f"the rig reports fault {fault.name} (status {Status(status).name}); "
                f"the motor is at 0 V and the MCU disarmed. {_hint(fault)}"
                f"{'; ' + hint if hint else ''}. Then re-run to re-arm"
            )
        if self._armed and (not status & Status.ARMED or status & Status.BOOTED):
            self._safe_stop()
            raise RigFault(
                f"the MCU reset during the run: it reports disarmed with no fault "
                f"(status {Status(status)!r}), as after power-on; its encoder "
                "counts re-zeroed where the cart and rod stood. Check the rig's "
                "power supply and reset line, re-centre the cart, hang the rod "
                "still, then re-run"
            )

    def _check_clock(self, t_us: int) -> None:
        """The MCU's clock only moves forward (modulo its 2^32 us wrap): a step back is a
        reset that the ARMED check cannot see (e.g. before the first command)."""
        last, self._last_t_us = self._last_t_us, t_us
        if last is not None and (t_us - last) % CLOCK_WRAP_US >= CLOCK_WRAP_US // 2:
            self._safe_stop()
            raise RigFault(
                f"the MCU reset during the run: its clock went back from {last} us "
                f"to {t_us} us. Check the rig's power supply and reset line, "
                "re-centre the cart, then re-run"
            )

    def _timing_text(self) -> str:
        """What the PC measured of its own timing, for fault messages (ms)."""
        now = self.clock.now()

        def ago(t):
            return "never" if t is None else f"{(now - t) * 1e3:.1f} ms ago"

        return (
            f"the PC sent its last motor command {ago(self._last_command_sent)} and saw "
            f"its last reply {ago(self._last_reply_seen)}; the largest gap between its "
            f"commands was {self._largest_command_gap * 1e3:.1f} ms"
        )

    def _safe_stop(self) -> None:
        """0 V and DISARM without waiting for replies (they may never come)."""
        self._armed = False
        self._may_arm = False
        cut = None
        for frame in (P.motor_command(self._next_seq(), 0), P.disarm(self._next_seq())):
            try:
                self.ser.write(frame)
                self.ser.flush()
            except (serial.SerialException, OSError, AttributeError):
                return  # the port is gone: nothing more can be sent
            except BaseException as exc:  # a Ctrl-C mid-stop: the DISARM is sent all the same
                cut = cut or exc
        if cut is not None:
            raise cut


def _hint(fault: Fault) -> str:
    return " ".join(text for f, text in _FAULT_HINTS.items() if fault & f) or "Check the rig"


_FAULT_HINTS = {
    Fault.WATCHDOG: f"The MCU saw no motor command for {WATCHDOG_S * 1e3:g} ms: check the PC's "
    "load, the cable and the USB adapter's latency",
    Fault.END_OF_TRAVEL: "The cart count went beyond the rail: re-centre the cart by hand and "
    "restart the MCU to zero the encoder",
    Fault.FRAMING_STORM: "Many corrupt frames arrived: check the cable, ground and baud rate",
    Fault.DRIVER: "The motor driver signalled a fault (over-temperature, over-current or a "
    "short): let it cool, check the motor's wiring and supply, then re-run",
}
