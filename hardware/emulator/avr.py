"""The rig's own firmware in the loop: hardware/firmware/'s ELF on simavr's ATmega16, wired to
the MuJoCo twin (hardware/firmware/sim/fwsim.c does the wiring).

:class:`AvrMcu` has the interface of :class:`hardware.emulator.Mcu` (bytes and a time in,
bytes out), so the real-time emulator (``emulate_rig.py --firmware PATH.elf``) and the virtual
line of the tests serve it unchanged. In lock-step with AVR time it
- feeds the bytes from the PC to the AVR's RX pin at the line rate;
- turns the twin's cart and rod motion into quadrature edges on the encoder pins;
- reads the bridge's inputs (OCR2 and the PWM pin, INA/INB) back into the twin's volts;
- reports the same events as the Python emulator (armed, disarmed, faults, and with ``trace``
  every motor command), read from the firmware's state in SRAM.

Build the pieces with ``make -C hardware/firmware all sim``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import struct
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from controller import encoder
from controller.mcu_law import TICK_S
from controller.params import Params
from hardware import protocol as P
from hardware.firmware import (
    F_CPU,
    HOLD,
    LINKED,
    MCU_LOOP_ON,
    PC_LOOP_ON,
    PC_LOST,
    REST,
    RESTED,
    RESTING,
)
from hardware.emulator.mcu import EmulatorSetup, Mcu
from hardware.protocol import Fault

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
DEFAULT_ELF = FIRMWARE_DIR / "build" / "rig.elf"
SIM_LIBRARY = FIRMWARE_DIR / "build" / "libfwsim.so"
#: AVR time between looks at the firmware's state and pins, s.
CHUNK_S = 0.0005
#: The firmware's safety tick (main.c: Timer1 compare B, every controller.mcu_law.TICK_S), s:
#: the watchdog, the end of travel and the driver's fault lines are checked this often whatever
#: the traffic.
SAFETY_TICK_S = TICK_S
#: The ATmega16's Timer2 is 8 bits: a fast-PWM period is 256 counts. The volts are read from
#: the pins (the pulse's width in counts over this), not from the duty the PC asked for, so a
#: firmware whose full scale parts from controller.rig.pwm_period shows it
#: (tests/test_pwm_scale.py).
TIMER2_COUNTS = 256
#: The firmware's boot (the C start-up, its set-up and the law's identity), s: a rig's MCU has
#: been up long before a PC opens the port, so bytes that come sooner wait for it here (the
#: UART is off until the set-up enables it, and would lose them).
BOOT_S = 0.005


def build(targets: Sequence[str] = ("all", "sim")) -> None:
    """``make -C hardware/firmware`` the given targets; raises RuntimeError with make's
    output if the toolchain (gcc-avr, avr-libc, libsimavr-dev, libelf-dev) is missing."""
    r = subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE_DIR), *targets], capture_output=True, text=True
    )
    if r.returncode:
        raise RuntimeError(
            f"make -C {FIRMWARE_DIR} {' '.join(targets)} failed: "
            f"{r.stderr.strip() or r.stdout.strip()}; install gcc-avr avr-libc "
            "simavr libsimavr-dev libelf-dev"
        )


def _library() -> ctypes.CDLL:
    lib = ctypes.CDLL(str(SIM_LIBRARY))
    vp, u8p, u64p = ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint8), ctypes.POINTER(ctypes.c_uint64)
    for name, res, args in [
        ("fwsim_new", vp, [ctypes.c_char_p, ctypes.c_uint32, ctypes.c_uint32]),
        ("fwsim_free", None, [vp]),
        ("fwsim_cycles", ctypes.c_uint64, [vp]),
        ("fwsim_byte_cycles", ctypes.c_uint64, [vp]),
        ("fwsim_paint_stack", None, [vp, ctypes.c_uint16]),
        ("fwsim_reset", None, [vp]),
        ("fwsim_run_to", ctypes.c_int, [vp, ctypes.c_uint64]),
        ("fwsim_uart_write", None, [vp, ctypes.c_char_p, ctypes.c_int]),
        ("fwsim_uart_read", ctypes.c_int, [vp, u8p, u64p, ctypes.c_int]),
        ("fwsim_set_encoder", None, [vp, ctypes.c_int, ctypes.c_int64]),
        ("fwsim_motor", ctypes.c_int, [vp]),
        ("fwsim_encoder", ctypes.c_int64, [vp, ctypes.c_int]),
        ("fwsim_peek", ctypes.c_uint8, [vp, ctypes.c_uint16]),
        ("fwsim_write", None, [vp, ctypes.c_uint16, ctypes.c_char_p, ctypes.c_int]),
        ("fwsim_read", None, [vp, ctypes.c_uint16, ctypes.c_void_p, ctypes.c_int]),
        ("fwsim_uart_write_line", None, [vp, ctypes.c_char_p, ctypes.c_int, ctypes.c_int]),
        ("fwsim_trace_bridge", None, [vp, ctypes.c_int]),
        ("fwsim_bridge_trace", ctypes.c_int, [vp, u64p, u8p, ctypes.c_int]),
        ("fwsim_set_diag", None, [vp, ctypes.c_int, ctypes.c_int]),
        ("fwsim_set_edge_gap", None, [vp, ctypes.c_uint64]),
        ("fwsim_glitch", None, [vp, ctypes.c_int, ctypes.c_int, ctypes.c_uint64]),
        ("fwsim_edge_latency", ctypes.c_uint64, [vp, u64p]),
        ("fwsim_delimiter_at", ctypes.c_uint64, [vp]),
        ("fwsim_interrupts_off", ctypes.c_uint64, [vp, ctypes.POINTER(ctypes.c_uint32)]),
    ]:
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


@contextlib.contextmanager
def _quiet_stdout():
    """Send this process's stdout (the file descriptor, for C code) to /dev/null."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _nm(elf: Path, *flags: str) -> list[str]:
    """avr-nm's lines for ``elf``; a RuntimeError that says what to give where it fails."""
    try:
        out = subprocess.run(["avr-nm", *flags, str(elf)], capture_output=True, text=True)
    except FileNotFoundError:
        raise RuntimeError("avr-nm is not installed: apt-get install gcc-avr (README)") from None
    if out.returncode != 0:
        raise RuntimeError(
            f"avr-nm cannot read {elf} ({out.stderr.strip()}); give the rig's firmware build "
            "(make -C hardware/firmware all sim)"
        )
    return out.stdout.splitlines()


def _symbol(elf: Path, name: str) -> int:
    """The data-space address of a variable of the ELF (avr-nm)."""
    for line in _nm(elf):
        parts = line.split()
        if len(parts) == 3 and parts[2] == name:
            return int(parts[0], 16) & 0xFFFF  # 0x800000 marks the data space
    raise RuntimeError(f"{elf} has no symbol {name!r}; is it the rig's firmware?")


def _symbol_size(elf: Path, name: str) -> int:
    """The size in bytes of a variable of the ELF (avr-nm -S)."""
    for line in _nm(elf, "-S"):
        parts = line.split()
        if len(parts) == 4 and parts[3] == name:
            return int(parts[1], 16)
    raise RuntimeError(f"{elf} has no symbol {name!r}; is it the rig's firmware?")


def _initial_bytes(elf: Path, name: str, size: int) -> bytes:
    """The first ``size`` bytes a constant of the ELF's data holds at start-up: read from the
    file's ``.data`` section (ELF32, little-endian, as avr-gcc writes it)."""
    blob = elf.read_bytes()
    if blob[:4] != b"\x7fELF" or blob[4] != 1:
        raise RuntimeError(f"{elf} is not a 32-bit ELF; is it the rig's firmware?")
    (shoff,) = struct.unpack_from("<I", blob, 0x20)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", blob, 0x2E)

    def section(i: int) -> tuple[int, int, int, int]:  # name, address, file offset, size
        name_at, _, _, addr, offset, length = struct.unpack_from("<6I", blob, shoff + i * shentsize)
        return name_at, addr, offset, length

    names_at = section(shstrndx)[2]
    address = _symbol(elf, name) | 0x800000  # the data space, as the ELF addresses it
    for i in range(shnum):
        name_at, addr, offset, length = section(i)
        title = blob[names_at + name_at : blob.index(b"\0", names_at + name_at)]
        if title == b".data" and addr <= address < addr + length:
            start = offset + address - addr
            return blob[start : start + size]
    raise RuntimeError(f"{elf}: {name!r} is not in its .data section")


class _FirmwareView:
    """The firmware's state as it sits in SRAM: members of fw_state (fw_core.h), at the offsets
    the firmware's own build put them (its ``fw_state_layout``: armed, faults, duty, loop,
    phase)."""

    def __init__(self, lib, sim, address: int, layout: bytes) -> None:
        self._lib, self._sim, self._at = lib, sim, address
        self._armed, self._faults, self._duty = layout[:3]
        # A v1.1 build's layout has no loop and phase: it has only the PC's loop.
        self._loop, self._phase = layout[3:5] if len(layout) >= 5 else (None, None)

    def _byte(self, offset: int) -> int:
        return self._lib.fwsim_peek(self._sim, self._at + offset)

    @property
    def armed(self) -> bool:
        return bool(self._byte(self._armed))

    @property
    def faults(self) -> Fault:
        return Fault(self._byte(self._faults))

    @property
    def duty(self) -> int:
        raw = self._byte(self._duty) | self._byte(self._duty + 1) << 8
        return raw - 0x10000 if raw & 0x8000 else raw

    @property
    def loop(self) -> P.Loop:
        return P.Loop.PC if self._loop is None else P.Loop(self._byte(self._loop))

    @property
    def phase(self) -> int:
        """hardware.firmware's LINKED, HOLD or REST."""
        return LINKED if self._phase is None else self._byte(self._phase)


class AvrMcu(Mcu):
    """The firmware ELF on simavr in front of the twin; see the module's docstring.

    Args: as for :class:`hardware.emulator.Mcu`, plus ``elf`` (the firmware). Of the setup's
    faults, ``latch`` cannot be injected into real firmware (drive the cart past the rail
    instead).
    """

    #: This MCU's UART runs at the line rate itself: a virtual line adds no wire time.
    paces_its_uart = True

    def __init__(
        self,
        params: Params,
        setup: EmulatorSetup = EmulatorSetup(),
        *,
        on_event: Callable[[float, str], None] = lambda t, text: None,
        elf: str | Path = DEFAULT_ELF,
    ) -> None:
        if setup.faults.latch is not None:
            raise ValueError(
                "--faults latch= needs the Python emulator: real firmware latches "
                "END_OF_TRAVEL only when the cart passes the rail"
            )
        self.elf = Path(elf)
        if not self.elf.exists():
            raise FileNotFoundError(
                f"firmware {self.elf} does not exist; build it with make -C hardware/firmware"
            )
        with self.elf.open("rb") as fh:
            magic = fh.read(20)
        if magic[:4] != b"\x7fELF" or magic[18:20] != b"\x53\x00":  # e_machine 83: AVR
            raise RuntimeError(
                f"{self.elf} is not an AVR firmware ELF; give the rig's build, "
                f"{DEFAULT_ELF} (make -C hardware/firmware all sim)"
            )
        if not SIM_LIBRARY.exists():
            build(["sim"])
        self.lib = _library()
        super().__init__(params, setup, on_event=on_event)  # _make_firmware()
        self._seen = (False, Fault(0))
        self._loop_seen = (P.Loop.PC, LINKED)
        self._pc_frames = P.StreamDecoder()
        self._mcu_frames = P.StreamDecoder()
        self._asked: dict[int, int] = {}
        self._tx = bytearray()  # bytes of a reply not yet complete
        self._buf = (ctypes.c_uint8 * 4096)()
        self._cycles = (ctypes.c_uint64 * 4096)()

    def _make_firmware(self) -> _FirmwareView:
        """The ELF loaded on simavr; the firmware's state read from its SRAM."""
        with _quiet_stdout():  # simavr prints "Loaded ..." on stdout
            self.sim = self.lib.fwsim_new(str(self.elf).encode(), F_CPU, P.BAUD)
        if not self.sim:
            raise RuntimeError(f"simavr could not load {self.elf} as an ATmega16 ELF")
        size = _symbol_size(self.elf, "fw_state_layout")
        layout = _initial_bytes(self.elf, "fw_state_layout", size)
        return _FirmwareView(self.lib, self.sim, _symbol(self.elf, "state"), layout)

    def __del__(self) -> None:
        if getattr(self, "sim", None):
            self.lib.fwsim_free(self.sim)
            self.sim = None

    # --- the Mcu interface -------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> None:
        """Bytes from the PC at ``now``: onto the AVR's RX line, at the line rate (not before
        the firmware has booted: BOOT_S)."""
        self.update(max(now, BOOT_S))
        data = self.faults.corrupt(data, now)
        if data:
            self.faults.heard(now)  # the hand's clock (push, tilt) starts at the PC's first bytes
        if self.setup.trace:
            for frame in self._pc_frames.feed(data):
                if frame.type == P.MsgType.MOTOR_COMMAND:
                    self._asked[frame.seq] = frame.fields()[0]
        self.lib.fwsim_uart_write(self.sim, data, len(data))

    def update(self, now: float) -> None:
        """Run the AVR and the twin in lock-step to ``now`` (s)."""
        self._scheduled_faults(now)
        target = round(now * F_CPU)
        cycles = self.lib.fwsim_cycles(self.sim)
        while cycles < target:
            cycles = min(target, cycles + round(CHUNK_S * F_CPU))
            self.rig.set_volts(self.volts())
            state = self.lib.fwsim_run_to(self.sim, cycles)
            if state:
                raise RuntimeError(f"the firmware stopped under simavr (state {state})")
            t = cycles / F_CPU
            self._collect(t)
            self._watch(t)
            self._step_to(t)
            x_q, th_q = self._quarter_steps()
            self.lib.fwsim_set_encoder(self.sim, 0, x_q)
            self.lib.fwsim_set_encoder(self.sim, 1, th_q)

    def t_us(self, now: float) -> int:
        """Not kept here: the firmware has its own clock."""
        raise NotImplementedError("the firmware keeps its own clock")

    def volts(self) -> float:
        """The motor voltage the PWM and direction pins give, V."""
        p = self.params
        return self.lib.fwsim_motor(self.sim) * p.voltage_limit / TIMER2_COUNTS

    # --- wiring --------------------------------------------------------------------------------
    def _reboot(self, now: float) -> None:
        """A reset of the AVR: the firmware boots again (its counts re-zero where the
        encoders stand, its clock restarts)."""
        self.lib.fwsim_reset(self.sim)
        self.on_event(now, "reboot")

    def _quarter_steps(self) -> tuple[int, int]:
        """Where the encoders are, in quarter steps of their quadrature cycles (x2 decoding:
        two quarter steps a count), from the cart at the middle and the rod hanging at rest.
        The MCU powered up there (count 0, as the PC assumes), and the encoders walk from there
        to the initial state, as if the rod had been lifted by hand before the run."""
        x, _, theta, _ = self.rig.state()
        return encoder.quarter_steps(x, theta, self.params)

    def _collect(self, t: float) -> None:
        n = self.lib.fwsim_uart_read(self.sim, self._buf, self._cycles, len(self._buf))
        if not n:
            return
        data = bytes(self._buf[:n])
        for i in range(n):  # whole frames into the outbox, as the Mcu's replies
            self._tx.append(data[i])
            if data[i] == 0:
                sent = self._cycles[i] / F_CPU
                self._outbox.append((sent + self.faults.delay(sent), bytes(self._tx)))
                self._tx.clear()
        if self.setup.trace:
            for frame in self._mcu_frames.feed(data):
                if frame.type == P.MsgType.ACK and frame.seq in self._asked:
                    asked = self._asked.pop(frame.seq)
                    self.on_event(
                        t, f"command seq={frame.seq} duty={asked} applied={frame.fields()[2]}"
                    )

    def _watch(self, t: float) -> None:
        """Events from changes of the firmware's state, as the Python emulator reports them."""
        armed, faults = self.firmware.armed, self.firmware.faults
        was_armed, had = self._seen
        if self._loop_seen[1] == REST and faults & Fault.WATCHDOG and not had & Fault.WATCHDOG:
            self._event(t, RESTED)  # the rest's end: before the fault it latches
        for fault in Fault:
            if faults & fault and not had & fault:
                self.on_event(t, f"fault {fault.name}")
        if armed and not was_armed:
            self.on_event(t, f"armed (cleared {had.name})" if had and not faults else "armed")
        elif was_armed and not armed:
            self.on_event(t, "disarmed by fault" if faults & ~had else "disarmed")
        self._seen = (armed, faults)
        loop = (self.firmware.loop, self.firmware.phase)
        if loop != self._loop_seen:
            was, phase_was = self._loop_seen
            if loop[0] == P.Loop.MCU and was == P.Loop.PC:
                self._event(t, MCU_LOOP_ON)
            elif loop[0] == P.Loop.PC and was == P.Loop.MCU and armed:
                self._event(t, PC_LOOP_ON)
            if loop[0] == P.Loop.MCU and loop[1] >= HOLD > phase_was:
                self._event(t, PC_LOST)
            if loop[0] == P.Loop.MCU and loop[1] == REST > phase_was:
                self._event(t, RESTING)
            self._loop_seen = loop
