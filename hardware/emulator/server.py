"""The emulator served in real time on a pseudo-terminal or a TCP socket on 127.0.0.1.

Started by scripts/emulate_rig.py; its first line of output is ``PORT <path-or-url>``, and each
later line is an ``EVENT t=<s> <what>``.
"""

from __future__ import annotations

import gc
import os
import resource
import select
import socket
import sys
import time
import tty
from pathlib import Path
from typing import TextIO

from controller.params import Params
from hardware.emulator.faults import HANG_S
from hardware.emulator.mcu import EmulatorSetup, Mcu

#: How often (s) the real-time emulator wakes up when nothing arrives: the MCU's tick.
POLL_S = 0.0005
#: A turn of the serve loop that waited this long (s) beyond its own CPU time is reported: the
#: MCU did not run that long (the machine ran something else, or the loop slept), and a PC
#: would see its replies late. Only the tests' independent witness can tell which.
STALL_REPORT_S = 0.02
#: Send buffer (bytes) of the emulator's TCP socket: about a second of replies at 50 Hz.
TCP_TX_BUFFER = 4096


class Emulator:
    """An :class:`Mcu` served in real time behind a serial port.

    Args:
        params: as for :class:`Mcu`.
        setup: as for :class:`Mcu` (:class:`EmulatorSetup`); its faults' ``hang`` is this
            loop's own.
        tcp_port: serve a TCP socket on 127.0.0.1 instead of a pty (0 picks a free port).
        out: where the EVENT lines go.
        firmware: an ELF of the rig's firmware to run under simavr (hardware.emulator.avr)
            instead of the Python model of its duties.
    """

    def __init__(
        self,
        params: Params,
        setup: EmulatorSetup = EmulatorSetup(),
        *,
        tcp_port: int | None = None,
        out: TextIO = sys.stdout,
        firmware: str | Path | None = None,
    ) -> None:
        self.out = out
        if firmware is None:
            self.mcu = Mcu(params, setup, on_event=self._event)
        else:
            from hardware.emulator.avr import AvrMcu

            self.mcu = AvrMcu(params, setup, on_event=self._event, elf=firmware)
        self._tcp_port = tcp_port
        self._t0 = 0.0
        self._fd: int | None = None
        self._slave: int | None = None
        self._server: socket.socket | None = None
        self._client: socket.socket | None = None
        self._tx_lost = 0
        self.hang_at = setup.faults.hang

    # --- ports ---------------------------------------------------------------------------
    def open(self) -> str:
        """Open the pty or the TCP socket; return its path or pyserial URL."""
        if self._tcp_port is None:
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._fd, self._slave = master, slave
            return os.ttyname(slave)
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", self._tcp_port))
        server.listen(1)
        self._server = server
        return f"socket://127.0.0.1:{server.getsockname()[1]}"

    def close(self) -> None:
        """Motor off and close every descriptor."""
        self.mcu.stop()
        self._close_ports()

    def _close_ports(self) -> None:
        for fd in (self._fd, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._fd = self._slave = None
        for s in (self._client, self._server):
            if s is not None:
                s.close()
        self._client = self._server = None

    # --- the main loop ---------------------------------------------------------------------
    def serve(self, duration: float | None = None) -> None:
        """Run in real time until ``duration`` s have passed, or Ctrl-C."""
        # A full garbage collection walks every object of the process (MuJoCo, numpy, scipy:
        # hundreds of thousands): tens of ms in which the MCU would not answer. Freeze what
        # exists now, so collections only look at what the loop itself creates.
        gc.collect()
        gc.freeze()
        self._t0 = time.monotonic()
        # The tests' freeze witness (tests/witness.py) reads the events on the machine's clock.
        self._event(0.0, f"clock monotonic={self._t0:.6f}")
        mcu = self.mcu
        hang = self.hang_at
        last, last_cpu = 0.0, time.process_time()
        last_use = resource.getrusage(resource.RUSAGE_SELF)
        try:
            while True:
                now, cpu = self.now(), time.process_time()
                # A stall is the time the loop did not run: the wall time of a turn minus the
                # CPU time it spent (its own work, however slow, is not a stall).
                stalled = (now - last) - (cpu - last_cpu)
                use = resource.getrusage(resource.RUSAGE_SELF)
                if stalled > STALL_REPORT_S:
                    self._event(
                        now,
                        f"stalled {stalled * 1e3:.0f} ms: the emulator's loop waited that "
                        "long beyond its own work (a busy machine, or a sleep); replies were "
                        f"late (in that turn: {use.ru_majflt - last_use.ru_majflt} page faults "
                        f"from disk, {use.ru_nvcsw - last_use.ru_nvcsw} waits, "
                        f"{use.ru_nivcsw - last_use.ru_nivcsw} preemptions)",
                    )
                busy = cpu - last_cpu
                if busy > STALL_REPORT_S:
                    self._event(
                        now,
                        f"slow turn {busy * 1e3:.0f} ms: the emulator's own work took that long "
                        "in one turn; the MCU read the line that late",
                    )
                last, last_cpu, last_use = now, cpu, use
                if hang is not None and mcu.faults.after(hang, now):
                    hang = None
                    self._event(now, f"hang {HANG_S * 1e3:.0f} ms (fault plan)")
                    time.sleep(HANG_S)  # the emulator's own fault: no witness sees a freeze
                    continue  # resume at the top, as a stalled loop does: it reports the stall
                if duration is not None and now >= duration:
                    return
                mcu.update(now)
                if mcu.unplugged and (self._fd is not None or self._server is not None):
                    self._close_ports()  # the MCU runs on: its watchdog stops the motor
                data = self._receive()
                if data:
                    now = self.now()
                    mcu.receive(data, now)
                    mcu.update(now)
                self._write(mcu.transmit(self.now()))
        finally:
            self.close()

    def now(self) -> float:
        """Seconds since serve() started (the MCU's clock)."""
        return time.monotonic() - self._t0

    def _receive(self) -> bytes | None:
        """Wait up to POLL_S for bytes from the PC (or until a reply is due)."""
        fd = self._readable_fd()
        if fd is None:
            time.sleep(POLL_S)
            return None
        due = self.mcu.next_due()
        wait = POLL_S if due is None else max(0.0, min(POLL_S, due - self.now()))
        ready, _, _ = select.select([fd], [], [], wait)
        return self._read(fd) if ready else None

    def _readable_fd(self):
        if self._fd is not None:
            return self._fd
        if self._client is None and self._server is not None:
            ready, _, _ = select.select([self._server], [], [], 0)
            if ready:
                self._client, _ = self._server.accept()
                self._client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                # A UART has next to no TX buffer: replies the PC does not take are lost, and
                # a PC that stops reading must never stop the MCU.
                self._client.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, TCP_TX_BUFFER)
                self._client.setblocking(False)
                self._event(self.now(), "client connected")
        return self._client

    def _read(self, fd) -> bytes | None:
        try:
            data = os.read(fd, 4096) if isinstance(fd, int) else fd.recv(4096)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            data = b""
        if not data and not isinstance(fd, int):  # the TCP client went away
            self._client.close()
            self._client = None
            self._event(self.now(), "client disconnected")
            return None
        return data or None

    def _write(self, data: bytes) -> None:
        """Send without blocking. Like a UART's TX line, the MCU never waits for the PC:
        what the PC's side cannot take now is lost (and reported once)."""
        if not data:
            return
        sent = 0
        try:
            if self._fd is not None:
                sent = os.write(self._fd, data)
            elif self._client is not None:
                sent = self._client.send(data)
        except (BlockingIOError, BrokenPipeError, ConnectionError, OSError):
            sent = 0
        if sent < len(data):
            if not self._tx_lost:
                self._event(self.now(), "tx overflow: the PC is not reading; replies are lost")
            self._tx_lost += len(data) - sent

    def _event(self, now: float, text: str) -> None:
        print(f"EVENT t={now:.4f} {text}", file=self.out, flush=True)
