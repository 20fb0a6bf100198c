"""The MCU implementations the conformance suite holds to protocol v1.2, behind one small
interface: send bytes now, let time pass, collect the replies, read the motor duty, place the
encoders.

- ``model``: hardware/firmware.py, the Python reference of the duties;
- ``emulator``: hardware/emulator/mcu.py's Mcu (the model in front of the twin);
- ``c-host``: hardware/firmware/fw_core.c built for this PC (ctypes);
- ``avr``: the firmware ELF on simavr's ATmega16 (hardware/firmware/sim/fwsim.c), its encoder
  pins driven with quadrature edges and its UART at the line rate.
"""

from __future__ import annotations

import ctypes
import fcntl
import math
import os
import shutil
import subprocess

import pytest

from controller.mcu_law import TICK_S as FW_TICK_S
from controller.mcu_law import deployment
from controller.params import Params
from hardware import protocol as P
from hardware.emulator import Mcu
from hardware.firmware import Firmware, travel_limit_counts

PARAMS = Params()
X_LIMIT = travel_limit_counts(PARAMS)  # 4475 counts
TICK_S = 0.0005  # the tests' step of time; the firmware ticks every FW_TICK_S (625 us)
#: The law the firmware's build holds (generated from the same parameters).
DEPLOYMENT = deployment(PARAMS)
#: Line errors a received byte can carry (fwsim.c's LINE_*).
FRAMING, OVERRUN = 1, 2
FIRMWARE = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "hardware", "firmware"
)
BUILD = os.path.join(FIRMWARE, "build")


class Target:
    """Bytes in at ``now``, time passing in ticks, reply frames out."""

    name = "?"
    decodes_encoders = False  # True where counts come from quadrature edges
    reply_s = 0.0  # the longest time a reply takes to come out, s

    def __init__(self) -> None:
        self.now = 0.0
        self._decoder = P.StreamDecoder()
        self._frames: list[P.Frame] = []

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def send_line_error(self, data: bytes, kind: int) -> None:
        """Send ``data`` with a line error (FRAMING or OVERRUN) on its first byte."""
        self.line_error()
        self.send(data)

    def line_error(self) -> None:
        raise NotImplementedError

    def set_driver(self, ok: bool) -> None:
        """The driver's fault lines: high (ok) or pulled low (a driver fault)."""
        self.driver_ok = ok

    driver_ok = True

    def counts_now(self) -> int:
        """The cart encoder's count now."""
        return self.counts[0]

    def wait(self, dt: float) -> None:
        raise NotImplementedError

    def _run(self, dt: float, tick) -> None:
        """Let ``dt`` s pass in steps of TICK_S, calling ``tick()`` at each of the firmware's
        ticks (every FW_TICK_S from 0) on the way, with ``self.now`` at the tick."""
        end = self.now + dt
        # A test that moves the clock itself (71.6 min ahead, for the wrap) skips those ticks.
        self._next_tick = max(self._next_tick, math.ceil(self.now / FW_TICK_S - 1e-9))
        while self.now < end - 1e-12:
            step_end = min(end, self.now + TICK_S)
            while self._next_tick * FW_TICK_S <= step_end + 1e-12:
                self.now = self._next_tick * FW_TICK_S
                self._next_tick += 1
                tick()
            self.now = step_end

    _next_tick = 0

    def replies(self) -> list[P.Frame]:
        """The valid frames the MCU sent since the last call."""
        out, self._frames = self._frames, []
        return out

    def _heard(self, data: bytes) -> None:
        self._frames += self._decoder.feed(data)

    def request(self, data: bytes) -> P.Frame | None:
        """Send a request and wait for its reply (None if none came): until it arrives, or
        for as long as a reply may take after the bytes still queued for the MCU."""
        self.replies()
        self.send(data)
        deadline = self.now + self.queued_s() + self.reply_s + 0.001
        while self.now < deadline - 1e-12 and not self._frames:
            self.wait(min(TICK_S, deadline - self.now))
        frames = self.replies()
        return frames[-1] if frames else None

    def queued_s(self) -> float:
        """How long the bytes sent but not yet taken by the MCU still need, s."""
        return 0.0

    def wire_s(self, n: int) -> float:
        """How long ``n`` bytes take to reach the MCU (0 where no line is modelled), s."""
        return 0.0

    def set_cart(self, counts: int) -> None:
        """Put the cart encoder at ``counts``."""
        raise NotImplementedError

    def set_rod(self, counts: int) -> None:
        """Put the rod encoder at ``counts`` (0 hanging, as at power-up)."""
        self.counts[1] = counts

    @property
    def duty(self) -> int:
        raise NotImplementedError


class ModelTarget(Target):
    """hardware/firmware.py fed frame by frame."""

    name = "model"

    def __init__(self) -> None:
        super().__init__()
        self.counts = [0, 0]
        self.fw = Firmware(
            PARAMS.pwm_levels, X_LIMIT, lambda: tuple(self.counts), deployment=DEPLOYMENT
        )
        self._rx = P.StreamDecoder()

    def send(self, data: bytes) -> None:
        for frame in self._rx.events(data):
            if frame is P.BAD_FRAME:
                self.fw.bad_frame(self.now)
            else:
                self._heard(self.fw.handle(frame, self.now, round(self.now * 1e6)) or b"")

    def line_error(self) -> None:
        self._rx.line_error()

    def wait(self, dt: float) -> None:
        self._run(dt, lambda: self.fw.tick(self.now, *self.counts, self.driver_ok))

    def set_cart(self, counts: int) -> None:
        self.counts[0] = counts

    @property
    def duty(self) -> int:
        return self.fw.duty


class EmulatorTarget(Target):
    """hardware/emulator/mcu.py's Mcu, its twin hanging at rest; the cart encoder is placed by
    shifting the count origin (the twin stays where it is)."""

    name = "emulator"

    def __init__(self) -> None:
        super().__init__()
        self.mcu = Mcu(PARAMS)
        self.mcu.update(0.0)

    def send(self, data: bytes) -> None:
        self.mcu.receive(data, self.now)

    def line_error(self) -> None:
        self.mcu.decoder.line_error()

    def counts_now(self) -> int:
        return self.mcu._sample()[0]

    def set_driver(self, ok: bool) -> None:
        self.mcu.driver_ok = ok

    def wait(self, dt: float) -> None:
        end = self.now + dt
        while self.now < end - 1e-12:
            self.now = min(end, self.now + TICK_S)
            self.mcu.update(self.now)
            self._heard(self.mcu.transmit(self.now))

    def set_cart(self, counts: int) -> None:
        raw = self.mcu.rig.read()
        self.mcu._origin = (raw.x_counts - counts, self.mcu._origin[1])

    @property
    def duty(self) -> int:
        return self.mcu.firmware.duty


#: The plain targets (no make variables) built by this process: they stay built for the run.
_BUILT: set[tuple[str, ...]] = set()


def make(args: list[str]) -> None:
    """Build hardware/firmware targets, or skip (fail under CI) without the toolchain.
    ``args`` may set make's variables too (``BUILD=DIR``, ``PARAMS=FILE.toml``).

    The default build's targets are made once a process: the Makefile always reruns
    hardware/fw_header.py (it designs the MCU's law, 0.4 s), and the conformance suite makes
    a target for each of its ~200 MCUs, from the same sources and parameters all run long.
    A build with variables is made every time (its parameter file may be new)."""
    if tuple(args) in _BUILT:
        return
    need = ["make", "gcc"] + (["avr-gcc"] if "all" in args or "sim" in args else [])
    missing = [tool for tool in need if shutil.which(tool) is None]
    if missing:
        text = (
            f"needs {', '.join(missing)}: apt-get install gcc-avr avr-libc simavr "
            "libsimavr-dev libelf-dev (.ci/run does)"
        )
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the firmware tests: {text}")
        pytest.skip(text)
    os.makedirs(BUILD, exist_ok=True)
    with open(os.path.join(BUILD, ".make.lock"), "w") as lock:  # one make at a time across
        fcntl.flock(lock, fcntl.LOCK_EX)  # the test workers
        r = subprocess.run(["make", "-s", "-C", FIRMWARE, *args], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr + r.stdout
    if not any("=" in arg for arg in args):
        _BUILT.add(tuple(args))


_SAMPLE = ctypes.CFUNCTYPE(
    None,
    ctypes.POINTER(ctypes.c_int32),
    ctypes.POINTER(ctypes.c_int32),
    ctypes.POINTER(ctypes.c_uint32),
)


def core_library() -> ctypes.CDLL:
    """hardware/firmware/fw_core.c built for the host."""
    make(["host"])
    lib = ctypes.CDLL(os.path.join(BUILD, "libfwcore.so"))
    lib.fw_state_size.restype = ctypes.c_uint16
    lib.fw_init.argtypes = [ctypes.c_void_p, ctypes.c_int32, ctypes.c_int16, _SAMPLE]
    lib.fw_rx_byte.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint32, ctypes.c_void_p]
    lib.fw_rx_byte.restype = ctypes.c_uint8
    lib.fw_tick.argtypes = [
        ctypes.c_void_p,
        ctypes.c_uint32,
        ctypes.c_uint32,
        ctypes.c_int32,
        ctypes.c_int32,
        ctypes.c_uint8,
    ]
    lib.fw_status.argtypes = [ctypes.c_void_p]
    lib.fw_status.restype = ctypes.c_uint8
    lib.fw_law_ident.argtypes = [ctypes.c_void_p]
    lib.fw_law_ident.restype = ctypes.c_uint16
    lib.fw_law_identify.argtypes = [ctypes.c_void_p]
    lib.fw_rx_line_error.argtypes = [ctypes.c_void_p]
    lib.fw_duty.argtypes = [ctypes.c_void_p]
    lib.fw_duty.restype = ctypes.c_int16
    lib.fw_crc16.argtypes = [ctypes.c_char_p, ctypes.c_uint8]
    lib.fw_crc16.restype = ctypes.c_uint16
    lib.fw_cobs_encode.argtypes = [ctypes.c_char_p, ctypes.c_uint8, ctypes.c_void_p]
    lib.fw_cobs_encode.restype = ctypes.c_uint8
    lib.fw_cobs_decode.argtypes = [ctypes.c_char_p, ctypes.c_uint8, ctypes.c_void_p]
    lib.fw_cobs_decode.restype = ctypes.c_int16
    lib.fw_quad_step_exported.argtypes = [ctypes.c_uint8, ctypes.c_uint8]
    lib.fw_quad_step_exported.restype = ctypes.c_int8
    vp = ctypes.c_void_p  # the balance law (fw_law.c): config, table, counts in, duties out
    lib.fw_law_run.argtypes = [vp, ctypes.c_char_p, vp, vp, ctypes.c_int32, vp, vp]
    lib.fw_law_run.restype = None
    return lib


class CoreTarget(Target):
    """fw_core.c on this PC: bytes one at a time with the time in us, a tick every 0.5 ms."""

    name = "c-host"

    def __init__(self) -> None:
        super().__init__()
        self.lib = core_library()
        self.counts = [0, 0]
        self.state = ctypes.create_string_buffer(self.lib.fw_state_size())

        def sample(x, theta, t_us):
            x[0], theta[0], t_us[0] = self.counts[0], self.counts[1], self._us()

        self._sample = _SAMPLE(sample)  # kept alive as long as the state
        self.lib.fw_init(self.state, X_LIMIT, PARAMS.pwm_levels, self._sample)
        self.lib.fw_law_identify(self.state)
        self._out = ctypes.create_string_buffer(32)

    def _us(self) -> int:
        return round(self.now * 1e6) & 0xFFFFFFFF

    def send(self, data: bytes) -> None:
        for byte in data:
            n = self.lib.fw_rx_byte(self.state, byte, self._us(), self._out)
            if n:
                self._heard(self._out.raw[:n])

    def line_error(self) -> None:
        self.lib.fw_rx_line_error(self.state)

    def wait(self, dt: float) -> None:
        self._run(
            dt,
            lambda: self.lib.fw_tick(
                self.state, self._us(), self._us(), *self.counts, self.driver_ok
            ),
        )

    def set_cart(self, counts: int) -> None:
        self.counts[0] = counts

    @property
    def duty(self) -> int:
        return self.lib.fw_duty(self.state)


class AvrTarget(Target):
    """The firmware ELF on simavr: the encoders are driven edge by edge, the UART runs at the
    line rate, the duty is read from the bridge inputs (OCR2, the PWM pin, INA/INB)."""

    name = "avr"
    decodes_encoders = True
    reply_s = 0.0045  # 7-byte request in, 21-byte reply out, at simavr's 11 bits a byte

    def __init__(self, elf: str | None = None) -> None:
        """``elf``: a firmware built elsewhere (default: hardware/firmware/build's, built)."""
        super().__init__()
        make(["all", "sim"])
        from hardware.emulator import avr

        self.avr = avr
        self.lib = avr._library()
        with avr._quiet_stdout():
            self.sim = self.lib.fwsim_new(
                (elf or os.path.join(BUILD, "rig.elf")).encode(), avr.F_CPU, P.BAUD
            )
        assert self.sim
        self.lib.fwsim_paint_stack(self.sim, avr._symbol(avr.DEFAULT_ELF, "__bss_end"))
        self._buf = (ctypes.c_uint8 * 4096)()
        self._cycles = (ctypes.c_uint64 * 4096)()
        self.sent_at: list[float] = []  # when each byte came out, s
        self._rx_free = 0.0  # when the RX queue will be empty, s
        self.wait(0.005)  # the firmware's set-up

    def __del__(self) -> None:
        if getattr(self, "sim", None):
            self.lib.fwsim_free(self.sim)

    def send(self, data: bytes, line: int = 0) -> None:
        self._rx_free = max(self.now, self._rx_free) + self.wire_s(len(data))
        self.lib.fwsim_uart_write_line(self.sim, data, len(data), line)

    def send_line_error(self, data: bytes, kind: int) -> None:
        self.send(data, kind)

    def set_driver(self, ok: bool) -> None:
        self.lib.fwsim_set_diag(self.sim, int(ok), int(ok))

    def queued_s(self) -> float:
        return max(0.0, self._rx_free - self.now)

    def wire_s(self, n: int) -> float:
        return n * self.lib.fwsim_byte_cycles(self.sim) / self.avr.F_CPU

    def wait(self, dt: float) -> None:
        end = self.now + dt
        while self.now < end - 1e-12:
            self.now = min(end, self.now + TICK_S)
            assert self.lib.fwsim_run_to(self.sim, round(self.now * self.avr.F_CPU)) == 0
            n = self.lib.fwsim_uart_read(self.sim, self._buf, self._cycles, 4096)
            if n:
                self.sent_at += [self._cycles[i] / self.avr.F_CPU for i in range(n)]
                self._heard(bytes(self._buf[:n]))

    def set_cart(self, counts: int) -> None:
        self.move(0, 2 * counts)

    def set_rod(self, counts: int) -> None:
        self.move(1, 2 * counts)

    def move(self, which: int, quarter_steps: int, gap: int = 200) -> None:
        """Drive encoder ``which`` (0 cart, 1 rod) to ``quarter_steps``, one edge every
        ``gap`` cycles (200: 73.7 k quarter steps a second), and wait for the edges."""
        start = self.lib.fwsim_encoder(self.sim, which)
        self.lib.fwsim_set_edge_gap(self.sim, gap)
        self.lib.fwsim_set_encoder(self.sim, which, quarter_steps)
        self.wait(abs(quarter_steps - start) * gap / self.avr.F_CPU + 0.001)

    def encoder(self, which: int) -> int:
        """Where encoder ``which`` stands, in quarter steps."""
        return self.lib.fwsim_encoder(self.sim, which)

    @property
    def duty(self) -> int:
        return self.lib.fwsim_motor(self.sim)


TARGETS = {t.name: t for t in (ModelTarget, EmulatorTarget, CoreTarget, AvrTarget)}
