"""An emulator of the rig's microcontroller: protocol v1 on a pseudo-terminal (or a TCP socket on
127.0.0.1), the firmware duties of hardware/firmware.py, and the MuJoCo twin as the physics,
stepped in real time (held still at its initial state until the first ARM, as a person holds
the rod until the controller starts). Started by scripts/emulate_rig.py; its first line of output is
``PORT <path-or-url>``, and each later line is an ``EVENT t=<s> <what>``.

This is the one module of hardware/ that imports twin/: it drives a SimRig's physics from the
far side of the serial line.
"""

from __future__ import annotations

import math
import os
import select
import socket
import sys
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass, fields

import mujoco
import numpy as np

from controller.params import Params
from hardware import protocol as P
from hardware.firmware import Firmware
from hardware.protocol import Fault
from twin.simrig import HANGING_AT_REST, SimRig

POLL_S = 0.0005


@dataclass(frozen=True)
class FaultPlan:
    """Faults to inject. Rates are per byte, in both directions; times are s after the first ARM.

    drop: rate of dropped bytes; flip: rate of bytes with one bit flipped; delay: every reply
    is sent this late (s); dup: every reply is sent twice; mute: from this time on no reply is
    sent (the MCU's TX line is dead); close: at this time the port is closed (an unplug);
    latch: at this time the firmware latches an END_OF_TRAVEL fault (the MCU reports a fault);
    start: drop, flip, delay and dup act only from this time on.
    """

    drop: float = 0.0
    flip: float = 0.0
    delay: float = 0.0
    dup: bool = False
    mute: float | None = None
    close: float | None = None
    latch: float | None = None
    start: float = 0.0


def parse_faults(text: str | None) -> FaultPlan:
    """Parse ``drop=0.01,flip=0.01,delay=0.03,dup,mute=5,close=5,latch=3,start=2``."""
    if not text:
        return FaultPlan()
    names = {f.name for f in fields(FaultPlan)}
    values: dict = {}
    for item in text.split(","):
        key, sep, value = item.strip().partition("=")
        if key not in names:
            raise ValueError(f"unknown fault {key!r} in --faults; known: {', '.join(names)}")
        if key == "dup":
            values[key] = True
            continue
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"--faults {key}={value!r} needs a number") from None
        if number < 0 or (key in ("drop", "flip") and number > 1) or not math.isfinite(number):
            raise ValueError(f"--faults {key}={value!r} is out of range")
        values[key] = number
    return FaultPlan(**values)


class Emulator:
    """The MCU and the rig behind a serial port.

    Args:
        params: the twin's parameters (the same --set/--params as sim.py).
        init: the initial true state (x, x_dot, theta, theta_dot); hanging at rest by default.
        seed: seeds the sensor noise and the fault injection.
        trace: print an event for every motor command (what was asked, what was applied).
        faults: what to inject.
        tcp_port: serve a TCP socket on 127.0.0.1 instead of a pty (0 picks a free port).
    """

    def __init__(self, params: Params, init: Sequence[float] = HANGING_AT_REST, seed: int = 0,
                 faults: FaultPlan = FaultPlan(), tcp_port: int | None = None,
                 out=sys.stdout, trace: bool = False) -> None:
        self.params = params
        self.rig = SimRig(params, init=init, seed=seed)
        self.rig.connect()
        self.faults = faults
        self.rng = np.random.default_rng([seed, 7])
        self.out = out
        self.trace = trace
        self._held = True            # the twin is held at its start (by hand) until first ARM
        self._armed_at: float | None = None
        self._latched = False
        self._unplugged = False
        self.firmware = Firmware(params.pwm_levels,
                                 math.ceil(params.x_limit / params.x_resolution) + 20,
                                 self._sample, self._event)
        self.decoder = P.StreamDecoder()
        self._tcp_port = tcp_port
        self._outbox: list[tuple[float, bytes]] = []
        self._t0 = 0.0
        self._fd: int | None = None
        self._slave: int | None = None
        self._server: socket.socket | None = None
        self._client: socket.socket | None = None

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
        self.rig.data.ctrl[0] = 0.0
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
        """Run in real time until ``duration`` s have passed, the port closes, or Ctrl-C."""
        self._t0 = time.monotonic()
        try:
            while True:
                now = self.now()
                if duration is not None and now >= duration:
                    return
                if self._after(self.faults.close, now) and not self._unplugged:
                    self._unplugged = True
                    self._event(now, "port closed (unplug)")
                    self._close_ports()       # the MCU runs on: its watchdog stops the motor
                if self._after(self.faults.latch, now) and not self._latched:
                    self._latched = True
                    self.firmware.latch(Fault.END_OF_TRAVEL, now)
                self._step_to(now)
                self._receive(now)
                x_counts, _ = self._sample()
                self.firmware.tick(now, x_counts)
                self.rig.data.ctrl[0] = self._volts()
                self._send_due(now)
        finally:
            self.close()

    def now(self) -> float:
        """Seconds since serve() started (the MCU's clock)."""
        return time.monotonic() - self._t0

    def _volts(self) -> float:
        p = self.params
        return self.firmware.duty * p.voltage_limit / p.pwm_levels

    def _step_to(self, now: float) -> None:
        m, d = self.rig.model, self.rig.data
        if self._held:
            if not self.firmware.armed:
                d.time = now             # the clock runs; the rod is held still
                return
            self._held = False
            self._armed_at = now
        behind = int((now - d.time) / m.opt.timestep)
        if behind > 0:
            mujoco.mj_step(m, d, behind)

    def _sample(self) -> tuple[int, int]:
        reading = self.rig.read()
        return reading.x_counts, reading.theta_counts

    def _receive(self, now: float) -> None:
        fd = self._readable_fd()
        if fd is None:
            if self._server is None:
                time.sleep(POLL_S)        # unplugged: nothing to wait on
            return
        ready, _, _ = select.select([fd], [], [], POLL_S)
        if not ready:
            return
        data = self._read(fd)
        if data is None:
            return
        data = self._corrupt(data, now)
        bad_before = self.decoder.bad_frames
        frames = self.decoder.feed(data)
        for _ in range(self.decoder.bad_frames - bad_before):
            self.firmware.bad_frame(now)
        us = round(self.rig.data.time * 1e6)
        for frame in frames:
            reply = self.firmware.handle(frame, now, us)
            delay = self.faults.delay if self._faulty(now) else 0.0
            self._outbox.append((now + delay, reply))
            if self.trace and frame.type == P.MsgType.MOTOR_COMMAND:
                self._event(now, f"command seq={frame.seq} duty={frame.fields()[0]} "
                                 f"applied={self.firmware.duty}")

    def _readable_fd(self):
        if self._fd is not None:
            return self._fd
        if self._client is None and self._server is not None:
            ready, _, _ = select.select([self._server], [], [], POLL_S)
            if ready:
                self._client, _ = self._server.accept()
                self._client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._event(self.now(), "client connected")
            return None
        return self._client

    def _read(self, fd) -> bytes | None:
        try:
            data = os.read(fd, 4096) if isinstance(fd, int) else fd.recv(4096)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            data = b""
        if not data and not isinstance(fd, int):         # the TCP client went away
            self._client.close()
            self._client = None
            self._event(self.now(), "client disconnected")
            return None
        return data or None

    def _after(self, t: float | None, now: float) -> bool:
        """True once ``t`` s have passed since the first ARM."""
        return t is not None and self._armed_at is not None and now - self._armed_at >= t

    def _faulty(self, now: float) -> bool:
        return self._after(self.faults.start, now)

    def _corrupt(self, data: bytes, now: float) -> bytes:
        f = self.faults
        if not (f.drop or f.flip) or not self._faulty(now):
            return data
        out = bytearray()
        for byte in data:
            if f.drop and self.rng.random() < f.drop:
                continue
            if f.flip and self.rng.random() < f.flip:
                byte ^= 1 << int(self.rng.integers(8))
            out.append(byte)
        return bytes(out)

    def _send_due(self, now: float) -> None:
        due = [b for t, b in self._outbox if t <= now]
        if not due:
            return
        self._outbox = [(t, b) for t, b in self._outbox if t > now]
        if self._after(self.faults.mute, now):
            return
        copies = 2 if self.faults.dup and self._faulty(now) else 1
        for reply in due:
            for _ in range(copies):
                self._write(self._corrupt(reply, now))

    def _write(self, data: bytes) -> None:
        try:
            if self._fd is not None:
                os.write(self._fd, data)
            elif self._client is not None:
                self._client.sendall(data)
        except (BlockingIOError, BrokenPipeError, ConnectionError, OSError):
            pass

    def _event(self, now: float, text: str) -> None:
        print(f"EVENT t={now:.4f} {text}", file=self.out, flush=True)
