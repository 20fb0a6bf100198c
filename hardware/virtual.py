"""An in-process serial port to an :class:`~hardware.emulator.Mcu`, on a virtual clock.

:class:`VirtualLink` is both the port that SerialRig talks through and the clock that SerialRig
and the loop's pacer read and sleep on. Time moves only when the PC side waits (a read that
finds nothing, a pacer sleeping to its deadline), and while it moves the MCU runs its safety tick
and the bytes cross the wire at the line rate. The protocol, the firmware duties and every fault
path run exactly as over a pty, but deterministically and as fast as the CPU allows: the same
seed gives the same run, however loaded the machine is.

The PC side's own work takes no virtual time, so these runs check logic and timing rules, not
the machine's real-time performance (scripts/bench_loop.py measures that).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import serial

from hardware.protocol import BAUD

if TYPE_CHECKING:  # only for the annotations: no twin import at run time
    from hardware.emulator import Mcu

#: The MCU's periodic tick in virtual time, s (the real-time emulator polls at 0.5 ms too).
TICK_S = 0.0005


class VirtualLink:
    """A pyserial-like port wired to ``mcu``, with the virtual clock both ends share.

    Args:
        mcu: the MCU and the rig behind the line.
        baud: the line rate, bit/s (the protocol's by default); each byte takes 10 bits (8N1)
            on the wire.
        read_timeout: how long a read with nothing to return waits, s (pyserial's timeout).
    """

    def __init__(self, mcu: Mcu, baud: int = BAUD, read_timeout: float = 0.001) -> None:
        self.mcu = mcu
        self.name = "virtual://mcu"
        # An MCU that runs its own UART (the firmware under simulation) takes the bytes at the
        # line rate itself: the line adds no time of its own then.
        self.byte_time = 0.0 if getattr(mcu, "paces_its_uart", False) else 10.0 / baud
        self.timeout = read_timeout
        self.is_open = True
        self._now = 0.0
        self._next_tick = 0.0
        self._to_mcu: list[tuple[float, bytes]] = []  # (arrival time, bytes)
        self._to_pc: list[tuple[float, bytes]] = []
        self._line_free_pc = 0.0  # when each direction's line is idle
        self._line_free_mcu = 0.0

    # --- the clock (for SerialRig and the pacer) -------------------------------------------
    def now(self) -> float:
        """The virtual time, s."""
        return self._now

    def sleep_until(self, t: float) -> None:
        """Let virtual time run to ``t`` s (the MCU works meanwhile)."""
        self._run_until(t)

    # --- the port (pyserial's API, the part SerialRig uses) ---------------------------------
    def write(self, data: bytes) -> int:
        """Send bytes to the MCU; they arrive after their time on the wire."""
        self._check_plugged()
        start = max(self._now, self._line_free_mcu)
        self._line_free_mcu = start + len(data) * self.byte_time
        self._to_mcu.append((self._line_free_mcu, bytes(data)))
        return len(data)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes that have arrived; if none has, wait for the first to arrive,
        at most the timeout."""
        self._check_plugged()
        if not self._arrived():
            self._run_until(self._now + self.timeout, wake_on_rx=True)
        out = bytearray()
        while self._to_pc and self._to_pc[0][0] <= self._now and len(out) < size:
            t, chunk = self._to_pc.pop(0)
            take = size - len(out)
            out += chunk[:take]
            if len(chunk) > take:
                self._to_pc.insert(0, (t, chunk[take:]))
        return bytes(out)

    @property
    def in_waiting(self) -> int:
        """Bytes that have arrived and wait to be read."""
        self._check_plugged()
        return sum(len(c) for t, c in self._to_pc if t <= self._now)

    def reset_input_buffer(self) -> None:
        """Drop every byte that has arrived."""
        self._to_pc = [(t, c) for t, c in self._to_pc if t > self._now]

    def flush(self) -> None:
        """Wait until every written byte is on the wire (as pyserial's flush does)."""
        self._check_plugged()
        self._run_until(max(self._now, self._line_free_mcu))

    def close(self) -> None:
        """Close the port (the MCU runs on)."""
        self.is_open = False

    def open(self) -> None:
        """Open the port again (a new session of the PC, as pyserial's ``open``)."""
        self.is_open = True

    # --- the wire and the MCU -----------------------------------------------------------------
    def _arrived(self) -> bool:
        return bool(self._to_pc) and self._to_pc[0][0] <= self._now

    def _check_plugged(self) -> None:
        if not self.is_open:
            raise serial.PortNotOpenError()
        if self.mcu.unplugged:
            raise serial.SerialException("device disconnected (virtual unplug)")

    def _run_until(self, t: float, wake_on_rx: bool = False) -> None:
        """Advance to ``t``: deliver bytes to the MCU as they arrive, tick it, and put its
        replies on the wire, in time order. ``wake_on_rx``: stop early when a byte reaches
        the PC."""
        while True:
            events = [self._next_tick]
            if self._to_mcu:
                events.append(self._to_mcu[0][0])
            due = self.mcu.next_due()
            if due is not None:
                events.append(due)
            if wake_on_rx and self._to_pc:
                events.append(self._to_pc[0][0])
            step = min(events)
            if step > t:
                break
            self._now = max(self._now, step)
            while self._to_mcu and self._to_mcu[0][0] <= self._now:
                _, data = self._to_mcu.pop(0)
                self.mcu.update(self._now)
                self.mcu.receive(data, self._now)
            if self._now >= self._next_tick:
                self._next_tick += TICK_S
            self.mcu.update(self._now)
            self._send_replies()
            if wake_on_rx and self._arrived():
                return
        self._now = max(self._now, t)
        self.mcu.update(self._now)
        self._send_replies()

    def _send_replies(self) -> None:
        due = self.mcu.next_due()
        if due is None or due > self._now:
            return
        data = self.mcu.transmit(self._now)
        if data and not self.mcu.unplugged:
            start = max(due, self._line_free_pc)
            self._line_free_pc = start + len(data) * self.byte_time
            self._to_pc.append((self._line_free_pc, data))
