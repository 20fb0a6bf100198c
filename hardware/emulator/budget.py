"""The firmware's CPU budget under simavr: how long its safety tick takes and how much time its
main loop has left, with the MCU's law closing the loop or not, the cart still or at its top
speed, and the PC's ordinary traffic or a flood of requests.

The numbers are the firmware's own counters (hardware/firmware/main.c: ``fw_tick_*`` from
Timer1, ``fw_idle_passes`` in the main loop), read from its SRAM; the time is AVR time, so a
measurement does not depend on how busy this PC is. ``python scripts/bench_firmware.py``
prints the table.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

from controller.mcu_law import TICK_S, deployment
from controller.params import Params
from hardware import protocol as P
from hardware.emulator import avr

#: The cart's top speed, 5.3 m/s, as the edge gap of its encoder: 48.6 k counts a second, two
#: quarter steps a count (x2 decoding), 152 cycles apart at 14.7456 MHz.
TOP_SPEED_GAP = 152
#: The cart's back-and-forth at that speed, in quarter steps either side of the middle.
SWING = 400

#: The measured situations: (MCU's loop, cart at top speed, flood of requests).
CASES = {
    "idle": (False, False, False),
    "pc loop, 50 Hz": (False, False, False),
    "mcu loop, 50 Hz": (True, False, False),
    "mcu loop, 50 Hz, top speed": (True, True, False),
    "pc loop, flood": (False, False, True),
    "mcu loop, flood": (True, False, True),
    "pc loop, flood, top speed": (False, True, True),
    "mcu loop, flood, top speed": (True, True, True),
}


@dataclass(frozen=True)
class Budget:
    """One situation's figures: the tick's mean and longest time (cycles, of the 9216 a tick
    has), the main loop's idle passes a second relative to the idle firmware's, the replies a
    second, and the faults latched by the end (``Fault``)."""

    tick_mean: float
    tick_longest: int
    idle_share: float
    replies_per_s: float
    faults: P.Fault

    @property
    def tick_cycles(self) -> int:
        """The cycles of one safety tick's period."""
        return round(TICK_S * avr.F_CPU)


class _Avr:
    def __init__(self, elf=avr.DEFAULT_ELF) -> None:
        self.lib = avr._library()
        with avr._quiet_stdout():
            self.sim = self.lib.fwsim_new(str(elf).encode(), avr.F_CPU, P.BAUD)
        if not self.sim:
            raise RuntimeError(f"simavr could not load {elf}")
        self.at = {
            name: avr._symbol(elf, name)
            for name in ("fw_idle_passes", "fw_tick_sum", "fw_tick_longest", "fw_ticks")
        }
        self.decoder = P.StreamDecoder()
        self.frames: list[P.Frame] = []
        self._buf = (ctypes.c_uint8 * 4096)()
        self._cycles = (ctypes.c_uint64 * 4096)()
        self.run(avr.BOOT_S)

    def __del__(self) -> None:
        if getattr(self, "sim", None):
            self.lib.fwsim_free(self.sim)
            self.sim = None

    def now(self) -> float:
        return self.lib.fwsim_cycles(self.sim) / avr.F_CPU

    def run(self, dt: float) -> None:
        assert self.lib.fwsim_run_to(self.sim, round((self.now() + dt) * avr.F_CPU)) == 0
        n = self.lib.fwsim_uart_read(self.sim, self._buf, self._cycles, len(self._buf))
        self.frames += self.decoder.feed(bytes(self._buf[:n]))

    def send(self, data: bytes) -> None:
        self.lib.fwsim_uart_write(self.sim, data, len(data))

    def request(self, data: bytes) -> P.Frame:
        self.frames.clear()
        self.send(data)
        for _ in range(40):
            self.run(0.0005)
            if self.frames:
                return self.frames[-1]
        raise RuntimeError(f"no reply to {data.hex()}")

    def counter(self, name: str, size: int) -> int:
        at = self.at[name]
        return sum(self.lib.fwsim_peek(self.sim, at + i) << (8 * i) for i in range(size))

    def counters(self) -> tuple[int, int, int]:
        return (
            self.counter("fw_idle_passes", 4),
            self.counter("fw_tick_sum", 4),
            self.counter("fw_ticks", 2),
        )


def measure(case: str, seconds: float = 1.0, params: Params = Params(), idle=None) -> Budget:
    """The budget in situation ``case`` (a key of CASES) over ``seconds`` of AVR time, after
    the set-up. ``idle``: the idle firmware's passes a second (measured if not given)."""
    loop, fast, flood = CASES[case]
    mcu = _Avr()
    up = deployment(params)
    if case != "idle":
        mcu.lib.fwsim_set_edge_gap(mcu.sim, 200)
        mcu.lib.fwsim_set_encoder(mcu.sim, 1, 2 * (up.law.turn // 2 + 10))  # the rod upright
        mcu.run(0.06)
        if not mcu.request(P.arm(1)).fields()[0] & P.Status.ARMED:
            raise RuntimeError("the firmware did not arm")
        if loop:
            ack = mcu.request(P.loop_select(2, P.Loop.MCU, up.ident()))
            if not ack.fields()[0] & P.Status.MCU_LOOP:
                raise RuntimeError("the firmware refused its loop: rebuild it (make)")
        mcu.lib.fwsim_set_edge_gap(mcu.sim, TOP_SPEED_GAP)
    passes0, sum0, ticks0 = mcu.counters()
    start, replies, target, seq = mcu.now(), 0, SWING, 3
    if fast:
        mcu.lib.fwsim_set_encoder(mcu.sim, 0, target)
    next_period = start
    while mcu.now() < start + seconds:
        if case != "idle" and mcu.now() >= next_period:  # the PC's period: request, command
            mcu.send(P.state_request(seq & 0xFF) + P.motor_command((seq + 1) & 0xFF, 0))
            seq += 2
            next_period += params.control_period
        if flood:
            mcu.send(P.state_request(seq & 0xFF) * 2)  # 14 bytes a ms: the line is full
            seq += 1
        if fast and mcu.lib.fwsim_encoder(mcu.sim, 0) == target:
            target = -target
            mcu.lib.fwsim_set_encoder(mcu.sim, 0, target)
        mcu.frames.clear()
        mcu.run(0.001)
        replies += len(mcu.frames)
    elapsed = mcu.now() - start
    passes, total, ticks = (b - a for a, b in zip((passes0, sum0, ticks0), mcu.counters()))
    ticks %= 1 << 16  # a 16-bit counter
    longest = mcu.counter("fw_tick_longest", 2)
    mcu.frames.clear()
    mcu.run(0.03)  # the replies still in flight, then one more
    state = mcu.request(P.state_request(0))
    per_s = passes / elapsed
    return Budget(
        tick_mean=8 * total / ticks if ticks else 0.0,
        tick_longest=8 * longest,  # the firmware's running maximum since boot
        idle_share=per_s / (idle if idle else per_s),
        replies_per_s=replies / elapsed,
        faults=P.Fault(state.fields()[4]),
    )


def table(seconds: float = 1.0, params: Params = Params()) -> dict[str, Budget]:
    """Every case of CASES, measured side by side (the idle share relative to ``idle``)."""
    mcu = _Avr()
    p0 = mcu.counter("fw_idle_passes", 4)
    t0 = mcu.now()
    mcu.run(seconds)
    idle = (mcu.counter("fw_idle_passes", 4) - p0) / (mcu.now() - t0)
    return {case: measure(case, seconds, params, idle) for case in CASES}
