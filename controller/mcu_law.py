"""The balance law the MCU runs itself, in integer arithmetic: the reference model.

The PC's supervisor (controller/supervisor.py) works in volts and SI units at 50 Hz. The MCU
runs the same design at its safety tick, 1600 times a second, in integers: counts in, PWM duty
out. This module is the one reference of that arithmetic. The firmware's C
(hardware/firmware/fw_law.c) computes the same duty, bit for bit, for the same counts
(tests/test_mcu_law.py, on the host build and under simavr).

One design, two places: :func:`design` turns the PC's design (K from python-control, the dither
term, the rail-end braking, the voltage cap, all from :class:`~controller.params.Params`) into
the integer tables of :class:`McuLaw`, and the twin steps :class:`McuLoop` at the MCU's rate
(twin/mcu_loop.py). The firmware runs the same tables: hardware/fw_header.py generates them
into its build from the same :class:`~controller.params.Params`, and the PC hands it the loop
with protocol v1.2's LOOP_SELECT, naming the :class:`Deployment` it designed by its
:meth:`~Deployment.ident` (hardware/PROTOCOL.md).

The law, each tick, for the counts ``x`` (cart) and ``c`` (rod, 0 hanging):

* velocities as the PC's estimator takes them, by finite differences of the counts, but over
  the last ``window`` ticks (``mcu_velocity_window``, 16 ticks = 10 ms by default, updated every 625
  us): ``dx = x - x[n - window]``, ``dc`` likewise, each clamped to +/-DIFF_LIMIT;
* the rod's angle from upright in counts, ``th = (c mod turn) - turn/2``;
* where ``|th| < switch``: ``u = -((kx x + kv dx + kt th + kw dc + half) >> shift)``, plus the
  dither of eq. (13), ``sgn(dx) dither[min(|dx|, len - 1)]`` (or, with the ``feedforward``
  compensation, signed by the LQR's duty); elsewhere 0 (the MCU balances; the PC swings up);
* the shield: in the brake zone (the last ``brake_zone`` counts, or the stopping distance
  ``(dx^2 stop_a + half) >> stop_shift + (|dx| stop_b + half) >> stop_shift`` when moving
  out), moving out or pushed out, ``u = -((kb dx + half) >> brake_shift)``;
* ``u`` clipped to +/-cap (the voltage limit, in duty).

Every product is of a gain and a bounded input; :func:`design` chooses the shifts so that
every sum stays below 2^31 (int32 on the ATmega16, whose ``int`` is 16 bits: the C casts).
"""

from __future__ import annotations

import binascii
import math
import struct
from collections import deque
from dataclasses import dataclass

from controller.encoder import rail_counts
from controller.laws import dither as dither_volts
from controller.lqr import design_gains
from controller.modes import BRAKE, CODE, LQR, OFF
from controller.params import MCU_MAX_WINDOW, Params
from controller.rig import duty_per_volt

#: The MCU's safety tick, us: a period of Timer1 (main.c; hardware.firmware.timer1_counts
#: makes it a whole number of the crystal's cycles, hardware.firmware.F_CPU, or refuses it).
#: The law runs at every tick. 1 kHz exactly is not a whole number of cycles of that crystal.
TICK_US = 625
#: The same in s.
TICK_S = TICK_US / 1e6

#: A velocity difference (counts over the window) is clamped to this. The rig's top speed,
#: 5.3 m/s, moves the cart 972 counts in 20 ms, the rod at 15 rad/s 172.
DIFF_LIMIT = 2047

#: |x| is clamped to this before the products (the firmware latches END_OF_TRAVEL past
#: hardware.firmware.travel_limit_counts, below it).
X_CLAMP = 8191

#: The longest ring of past counts the firmware keeps (its RAM is 1 KB), ticks (40 ms): its home
#: is controller.params.MCU_MAX_WINDOW, mcu_velocity_window's bound.
MAX_WINDOW = MCU_MAX_WINDOW

#: The longest dither table (uint8 index).
MAX_TABLE = 255

#: Products and their sums stay below this (int32 with room for the rounding half).
SUM_LIMIT = 1 << 30

#: The largest shift (fraction bits) a gain gets.
MAX_SHIFT = 16


@dataclass(frozen=True)
class McuLaw:
    """The integer tables of the MCU's balance law (see the module's docstring). Counts,
    ticks and PWM duty (of ``pwm_levels``); gains are fixed-point with ``shift`` fraction
    bits."""

    window: int
    turn: int
    kx: int
    kv: int
    kt: int
    kw: int
    shift: int
    switch: int
    dither: tuple[int, ...]
    feedforward: bool
    cap: int
    x_limit: int
    brake_zone: int
    stop_a: int
    stop_b: int
    stop_shift: int
    kb: int
    brake_shift: int

    def __post_init__(self) -> None:
        if not 2 <= self.turn <= 16383:
            raise ValueError(f"turn = {self.turn} counts; the firmware keeps 2 .. 16383 (int16)")
        if not 1 <= self.window <= MAX_WINDOW:
            raise ValueError(f"window = {self.window} ticks; allowed 1 .. {MAX_WINDOW}")
        if not 1 <= len(self.dither) <= MAX_TABLE or not all(0 <= d <= 255 for d in self.dither):
            raise ValueError(
                f"the dither table has {len(self.dither)} entries; it needs 1 .. {MAX_TABLE} "
                "entries of 0 .. 255"
            )
        bounds = (X_CLAMP, DIFF_LIMIT, self.switch, DIFF_LIMIT)
        if _worst(self.gains, bounds) >= SUM_LIMIT or _worst([self.kb], [DIFF_LIMIT]) >= SUM_LIMIT:
            raise ValueError(
                f"gains {self.gains} (brake {self.kb}) overflow int32 over the clamped "
                "inputs; use a smaller shift"
            )
        if DIFF_LIMIT * DIFF_LIMIT * self.stop_a >= 1 << 31 or DIFF_LIMIT * self.stop_b >= 1 << 31:
            raise ValueError(f"stop_a = {self.stop_a}, stop_b = {self.stop_b} overflow int32")

    def flat(self) -> tuple[int, ...]:
        """The tables as the C's fw_law_configure takes them (the dither table apart)."""
        return (
            self.window,
            self.turn,
            *self.gains,
            self.shift,
            self.switch,
            int(self.feedforward),
            self.cap,
            self.x_limit,
            self.brake_zone,
            self.stop_a,
            self.stop_b,
            self.stop_shift,
            self.kb,
            self.brake_shift,
            len(self.dither),
        )

    @property
    def gains(self) -> tuple[int, int, int, int]:
        """(kx, kv, kt, kw): duty 2^shift per count of x, of dx, of th and of dc."""
        return (self.kx, self.kv, self.kt, self.kw)


def ticks(seconds: float) -> int:
    """``seconds`` in whole MCU ticks (TICK_S), rounded: how the firmware counts a time."""
    return round(seconds / TICK_S)


#: How long the cart goes without a count over the window before it is "at rest", s.
STILL_S = 0.1
#: The same in ticks (160).
STILL_TICKS = ticks(STILL_S)


@dataclass(frozen=True)
class Deployment:
    """What the firmware runs when it closes the loop: the law's tables and what it does when
    the PC falls silent. For ``hold`` ticks it keeps balancing, then for at most ``rest``
    ticks it brakes the cart (``u = -kb dx``) until it has stood still for STILL_TICKS, then
    it disarms (hardware/PROTOCOL.md, v1.2)."""

    law: McuLaw
    hold: int
    rest: int

    def __post_init__(self) -> None:
        for name in ("hold", "rest"):
            if not 0 <= getattr(self, name) <= 0xFFFF:
                raise ValueError(f"{name} = {getattr(self, name)} ticks; allowed 0 .. 65535")

    def image(self) -> bytes:
        """The bytes the identity covers, as the firmware holds them: the flat tables as
        little-endian int32, the dither table, then hold and rest as little-endian uint16."""
        law = self.law
        return (
            struct.pack(f"<{len(law.flat())}i", *law.flat())
            + bytes(law.dither)
            + struct.pack("<HH", self.hold, self.rest)
        )

    def ident(self) -> int:
        """CRC-16/CCITT-FALSE of :meth:`image`: the LOOP_SELECT's law identity. The firmware
        computes it from its own tables at boot and refuses the loop on any other."""
        return binascii.crc_hqx(self.image(), 0xFFFF)


def deployment(params: Params) -> Deployment:
    """The :class:`Deployment` for ``params``: :func:`design`'s tables, and ``mcu_hold_time``
    and ``mcu_rest_time`` in whole ticks."""
    return Deployment(design(params), ticks(params.mcu_hold_time), ticks(params.mcu_rest_time))


def _worst(gains, bounds) -> int:
    """The largest |sum of gain * input| over inputs within +/-bound."""
    return sum(abs(k) * b for k, b in zip(gains, bounds))


def _fixed(values: list[float], bounds: list[int]) -> tuple[list[int], int]:
    """The values as integers with the most fraction bits (up to MAX_SHIFT) for which the sum
    of |value| * bound stays below SUM_LIMIT, and that shift."""
    for shift in range(MAX_SHIFT, -1, -1):
        ints = [round(v * (1 << shift)) for v in values]
        if _worst(ints, bounds) < SUM_LIMIT:
            return ints, shift
    raise ValueError(f"gains {values} are too large for int32 even as whole numbers")


def design(params: Params, K=None, window: int | None = None) -> McuLaw:
    """The integer tables of the MCU law for ``params``: K (V per m, m/s, rad, rad/s) from
    python-control as the PC's supervisor designs it (controller.lqr.design_gains) unless
    given; the dither term, braking and voltage cap from ``params``. ``window`` (ticks,
    ``params.mcu_velocity_window`` by default) is the finite differences' baseline."""
    p = params
    W = p.mcu_velocity_window if window is None else window
    K = design_gains(p) if K is None else K
    per_volt = duty_per_volt(p.voltage_limit, p.pwm_levels)
    span = W * TICK_S  # s: the baseline of a difference
    turn = 2 * math.pi / p.theta_resolution
    if abs(turn - round(turn)) > 1e-6:
        raise ValueError(
            f"theta_resolution = {p.theta_resolution:g} rad is not a whole number of counts a "
            "turn; the MCU wraps the rod's angle in counts"
        )
    turn = round(turn)
    switch = math.ceil(p.switch_angle / p.theta_resolution)
    scale = [  # duty per count of x, per count of dx, per count of th, per count of dc
        K[0] * p.x_resolution,
        K[1] * p.x_resolution / span,
        K[2] * p.theta_resolution,
        K[3] * p.theta_resolution / span,
    ]
    gains, shift = _fixed([s * per_volt for s in scale], [X_CLAMP, DIFF_LIMIT, switch, DIFF_LIMIT])
    # The dither of eq. (13) at the velocity of each count of dx, until it rounds to 0.
    dither = []
    for n in range(MAX_TABLE):
        v = n * p.x_resolution / span
        duty = round(dither_volts(v, p.dither_amplitude, p.dither_width) * per_volt)
        dither.append(duty)
        if duty == 0 and n > 0:
            break
    else:
        raise ValueError(
            f"dither_width = {p.dither_width:g} s^2/m^2 leaves the dither above half a duty "
            f"step past {MAX_TABLE} counts a window; widen it or shorten the window"
        )
    dither[0] = 0  # sgn(0) = 0: at rest, eq. (13) gives nothing
    # The stopping distance v^2 / (2 brake_decel) + v * tick, in counts of dx.
    stop = [p.x_resolution / (2 * p.brake_decel * span * span), TICK_S / span]
    (stop_a, stop_b), stop_shift = _fixed(stop, [DIFF_LIMIT * DIFF_LIMIT, DIFF_LIMIT])
    (kb,), brake_shift = _fixed([p.brake_gain * p.x_resolution / span * per_volt], [DIFF_LIMIT])
    return McuLaw(
        window=W,
        turn=turn,
        kx=gains[0],
        kv=gains[1],
        kt=gains[2],
        kw=gains[3],
        shift=shift,
        switch=switch,
        dither=tuple(dither),
        feedforward=p.compensation == "feedforward",
        cap=p.pwm_levels,  # the voltage limit is the supply: full duty
        x_limit=rail_counts(p),  # the end stop's count, as the PC's encoder model has it
        brake_zone=round(p.brake_zone / p.x_resolution),
        stop_a=stop_a,
        stop_b=stop_b,
        stop_shift=stop_shift,
        kb=kb,
        brake_shift=brake_shift,
    )


def _sgn(n: int) -> int:
    return (n > 0) - (n < 0)


def _clamp(n: int, limit: int) -> int:
    return -limit if n < -limit else limit if n > limit else n


def _rshift(n: int, shift: int) -> int:
    """``n`` over 2^shift, rounded half up: (n + 2^(shift-1)) >> shift, an arithmetic shift as
    the firmware's (gcc shifts a signed int arithmetically)."""
    return (n + (1 << shift >> 1)) >> shift


def _diff(now: int, then: int) -> int:
    """now - then of two counts kept as their low 16 bits (the firmware's ring), as an int16,
    clamped to +/-DIFF_LIMIT."""
    d = (now - then) & 0xFFFF
    return _clamp(d - 0x10000 if d & 0x8000 else d, DIFF_LIMIT)


class McuLoop:
    """The MCU law running: its ring of the last ``window`` ticks' counts and the step. Counts
    in, duty out, one call a tick; the C is hardware/firmware/fw_law.c."""

    def __init__(self, law: McuLaw) -> None:
        self.law = law
        self._x: deque[int] = deque(maxlen=law.window)
        self._c: deque[int] = deque(maxlen=law.window)

    def reset(self, x: int, c: int) -> None:
        """Start from the counts ``x``, ``c``: the ring holds them, so the first velocities
        are 0."""
        self._x.extend([x & 0xFFFF] * self.law.window)
        self._c.extend([c & 0xFFFF] * self.law.window)

    def _advance(self, x: int, c: int) -> tuple[int, int]:
        """The differences over the window to this tick's counts; the ring moves on."""
        if not self._x:
            self.reset(x, c)
        dx, dc = _diff(x, self._x[0]), _diff(c, self._c[0])
        self._x.append(x & 0xFFFF)
        self._c.append(c & 0xFFFF)
        return dx, dc

    def rest(self, x: int, c: int) -> tuple[int, int]:
        """The braking duty ``-((kb dx + half) >> brake_shift)``, clipped to +/-cap, that brings
        the cart to rest once the hold is over, and ``dx`` (counts over the window); the ring
        moves on by one, as :meth:`step`'s."""
        dx, _ = self._advance(x, c)
        law = self.law
        return _clamp(-_rshift(law.kb * dx, law.brake_shift), law.cap), dx

    def step(self, x: int, c: int) -> tuple[int, int]:
        """The duty (of pwm_levels) and mode code (controller.modes) for the counts of this
        tick (cart ``x``, rod ``c``, 0 hanging); the ring moves on by one."""
        law = self.law
        dx, dc = self._advance(x, c)
        xc = _clamp(x, X_CLAMP)
        th = c % law.turn - law.turn // 2
        u, mode = 0, CODE[OFF]
        if abs(th) < law.switch:
            acc = law.kx * xc + law.kv * dx + law.kt * th + law.kw * dc
            u = -_rshift(acc, law.shift)
            sign = _sgn(u) if law.feedforward else _sgn(dx)
            u += sign * law.dither[min(abs(dx), len(law.dither) - 1)]
            mode = CODE[LQR]
        out = dx if xc > 0 else -dx  # the speed toward the nearer end
        if out > 0:
            stopping = _rshift(out * out * law.stop_a, law.stop_shift)
            stopping += _rshift(out * law.stop_b, law.stop_shift)
            zone = max(law.brake_zone, stopping)
        else:
            zone = law.brake_zone
        if abs(xc) > law.x_limit - zone and (xc * dx > 0 or xc * u > 0):
            u = -_rshift(law.kb * dx, law.brake_shift)
            mode = CODE[BRAKE]
        return _clamp(u, law.cap), mode
