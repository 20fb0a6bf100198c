"""The emulator's fault plan and its injection, apart from the MCU and the transport.

A :class:`FaultPlan` says what to inject; a :class:`FaultInjector` carries it out on a caller's
clock: which bytes are dropped or flipped, how late and how often a reply goes, when the TX line
goes dead, and when the one-off faults (unplug, latch, reboot) fall due. Times are s after the
first ARM, which the MCU reports with :meth:`FaultInjector.start`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from hardware.firmware import PAST_WATCHDOG_S


@dataclass(frozen=True)
class FaultPlan:
    """Faults to inject. Rates are per byte, in both directions; times are s after the first ARM.

    drop: rate of dropped bytes; flip: rate of bytes with one bit flipped; delay: every reply
    is sent this late (s); dup: every reply is sent twice; mute: from this time on no reply is
    sent (the MCU's TX line is dead); close: at this time the port is closed (an unplug);
    latch: at this time the firmware latches an END_OF_TRAVEL fault (the MCU reports a fault);
    reboot: at this time the MCU resets (it boots disarmed, its clock restarts at 0 and the
    encoder counts re-zero where the cart and the rod are); start: drop, flip, delay and dup
    act only from this time on. push, tilt: a person's hand, as a commissioning run asks for
    (s after the PC's first frame, so a PC that starts late still sees the hand; while the
    twin is held disarmed): the cart is pushed
    HAND_PUSH_M toward +X, or the rod's tip tilted HAND_TILT_RAD toward +X, over HAND_S.
    hang: at this time the real-time emulator's own loop blocks for HANG_S, once: a slow
    emulator (the system under test), not a busy machine, for the tests' freeze witness.
    """

    drop: float = 0.0
    flip: float = 0.0
    delay: float = 0.0
    dup: bool = False
    mute: float | None = None
    close: float | None = None
    latch: float | None = None
    reboot: float | None = None
    start: float = 0.0
    push: float | None = None
    tilt: float | None = None
    hang: float | None = None


def parse_faults(text: str | None) -> FaultPlan:
    """Parse ``drop=0.01,flip=0.01,delay=0.03,dup,mute=5,close=5,latch=3,reboot=4,start=2``
    (and ``push``, ``tilt``, ``hang``: see :class:`FaultPlan`)."""
    if not text:
        return FaultPlan()
    names = [f.name for f in fields(FaultPlan)]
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
            raise ValueError(f"--faults {key}={value!r} needs a number, e.g. {key}=0.01") from None
        if number < 0 or (key in ("drop", "flip") and number > 1) or not math.isfinite(number):
            raise ValueError(
                f"--faults {key}={value!r} is out of range (rates 0..1, times and delays >= 0 s)"
            )
        values[key] = number
    return FaultPlan(**values)


#: How long the emulator's loop blocks at the plan's ``hang``, s: past the MCU's watchdog.
HANG_S = PAST_WATCHDOG_S
#: A person's hand (push, tilt): how far, and over how long (m, rad, s).
HAND_PUSH_M, HAND_TILT_RAD, HAND_S = 0.05, 0.2, 0.5


class FaultInjector:
    """A :class:`FaultPlan` at work; ``seed`` seeds the byte faults."""

    #: The one-off faults, in the order they are reported when due at the same time.
    ONE_OFF = ("close", "latch", "reboot")

    def __init__(self, plan: FaultPlan, seed: int = 0) -> None:
        self.plan = plan
        self.rng = np.random.default_rng([seed, 7])
        self.armed_at: float | None = None
        self.heard_at: float | None = None
        self._done: set[str] = set()

    def heard(self, now: float) -> None:
        """A frame from the PC at ``now`` (s): the hand's clock starts at the first."""
        if self.heard_at is None:
            self.heard_at = now

    def start(self, now: float) -> None:
        """The first ARM, at ``now`` (s): the plan's clock starts."""
        if self.armed_at is None:
            self.armed_at = now

    def after(self, t: float | None, now: float) -> bool:
        """True once ``t`` s have passed since the first ARM."""
        return t is not None and self.armed_at is not None and now - self.armed_at >= t

    def active(self, now: float) -> bool:
        """The byte faults (drop, flip, delay, dup) act from the plan's ``start`` on."""
        return self.after(self.plan.start, now)

    def due(self, now: float) -> list[str]:
        """The one-off faults that fall due by ``now``, each reported once."""
        out = [
            name
            for name in self.ONE_OFF
            if name not in self._done and self.after(getattr(self.plan, name), now)
        ]
        self._done.update(out)
        return out

    def delay(self, now: float) -> float:
        """How late a reply sent at ``now`` goes, s."""
        return self.plan.delay if self.active(now) else 0.0

    def copies(self, now: float) -> int:
        """How many times a reply goes (2 with ``dup``)."""
        return 2 if self.plan.dup and self.active(now) else 1

    def hand(self, now: float) -> tuple[float, float]:
        """How far a person's hand has moved the held twin by ``now`` (s): (cart toward +X
        m, rod tip toward +X rad). The plan's times count from the PC's first frame."""
        p = self.plan
        if self.heard_at is None:
            return 0.0, 0.0
        since = now - self.heard_at

        def share(t: float | None) -> float:
            return 0.0 if t is None else min(max((since - t) / HAND_S, 0.0), 1.0)

        # The cart stays where it was pushed; the rod is tilted, held a while, and let back
        # down to hanging (so that it does not swing on: the twin's hinge has no friction).
        tilt = 0.0 if p.tilt is None else share(p.tilt) - share(p.tilt + 2 * HAND_S)
        return HAND_PUSH_M * share(p.push), HAND_TILT_RAD * tilt

    def muted(self, now: float) -> bool:
        """True once the TX line is dead (``mute``)."""
        return self.after(self.plan.mute, now)

    def corrupt(self, data: bytes, now: float) -> bytes:
        """``data`` with bytes dropped and bits flipped at the plan's rates."""
        p = self.plan
        if not (p.drop or p.flip) or not self.active(now):
            return data
        out = bytearray()
        for byte in data:
            if p.drop and self.rng.random() < p.drop:
                continue
            if p.flip and self.rng.random() < p.flip:
                byte ^= 1 << int(self.rng.integers(8))
            out.append(byte)
        return bytes(out)
