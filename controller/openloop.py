"""Open-loop voltage programmes for checking and identifying the model: zero volts, a seeded
chirp, a slow breakaway ramp and seeded pulses with coasts. On the rig they run inside the
supervisor's shield (controller.supervisor.Shielded): rail braking and a voltage cap."""

from __future__ import annotations

import math

import numpy as np

from controller.arrays import sin, where
from controller.estimator import Observation
from controller.modes import CHIRP, OFF, PULSES, RAMP
from controller.params import Params


class ZeroVolts:
    """Always 0 V (the ``free`` scenario)."""

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, obs: Observation) -> tuple[float, str]:
        """0 V, mode ``off``."""
        return 0.0, OFF


#: The chirp's default sweep, Hz.
CHIRP_F0, CHIRP_F1 = 0.3, 3.0


class Chirp:
    """A linear chirp of ``amplitude`` V (default: Params' chirp_amplitude) from ``f0`` to
    ``f1`` Hz over ``duration`` s.

    The seed draws the starting phase and a small amplitude scatter, so different seeds give
    different but reproducible excitations.
    """

    def __init__(
        self,
        amplitude: float = Params.chirp_amplitude,
        f0: float = CHIRP_F0,
        f1: float = CHIRP_F1,
        duration: float = 10.0,
        seed: int = 0,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.amplitude = amplitude * float(rng.uniform(0.8, 1.2))
        self.phase = float(rng.uniform(0.0, 2.0 * math.pi))
        self.f0, self.f1, self.duration = f0, f1, duration

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, obs: Observation) -> tuple[float, str]:
        """The chirp's voltage at ``obs.t`` (s; an array of times for a batch)."""
        t = obs.t
        rate = (self.f1 - self.f0) / self.duration
        phase = 2.0 * math.pi * (self.f0 * t + 0.5 * rate * t * t) + self.phase
        return self.amplitude * sin(phase), CHIRP


class Ramp:
    """A slow triangle of volts for the breakaway: 0 -> +peak -> 0 -> -peak -> 0 over
    ``duration`` s (peak in V; default: Params' ramp_peak). The cart starts to slide where the
    drive beats the static friction, in each direction."""

    def __init__(self, peak: float = Params.ramp_peak, duration: float = 20.0) -> None:
        self.peak, self.duration = peak, duration

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, obs: Observation) -> tuple[float, str]:
        """The ramp's voltage at ``obs.t`` (s; an array for a batch)."""
        phase = (obs.t / self.duration) % 1.0 * 4.0  # quarter periods
        level = where(phase < 1, phase, where(phase < 3, 2 - phase, phase - 4))
        return self.peak * level, RAMP


class Pulses:
    """Seeded voltage pulses of alternating sign, each followed by a coast at 0 V.

    A pulse of ``lo``..``hi`` V (default: Params' pulse_low..pulse_high) lasts ``on`` s (drawn
    from the range), then the drive is off for ``off`` s while the cart coasts to a stop. The
    coasts tell a drive's dead band from the rack's friction: both stop a cart under low
    volts, but only the rack's friction brakes a cart that coasts at 0 V. Pulses near the
    breakaway level tell static friction from sliding friction. The signs alternate, so the cart
    stays near the middle.
    """

    def __init__(
        self,
        lo: float = Params.pulse_low,
        hi: float = Params.pulse_high,
        on: tuple[float, float] = (0.15, 0.4),
        off: tuple[float, float] = (0.3, 0.8),
        duration: float = 10.0,
        seed: int = 0,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.edges: list[tuple[float, float]] = []  # (start s, volts), the last runs to the end
        t, sign = 0.0, float(rng.choice((-1.0, 1.0)))
        while t < duration:
            self.edges.append((t, sign * float(rng.uniform(lo, hi))))
            t += float(rng.uniform(*on))
            self.edges.append((t, 0.0))
            t += float(rng.uniform(*off))
            sign = -sign
        self._starts = np.array([start for start, _ in self.edges])
        self._volts = np.array([0.0] + [volts for _, volts in self.edges])  # [0]: before any

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, obs: Observation) -> tuple[float, str]:
        """The volts of the pulse or coast in force at ``obs.t`` (s; an array for a batch)."""
        volts = self._volts[np.searchsorted(self._starts, obs.t, side="right")]
        return (volts if isinstance(obs.t, np.ndarray) else float(volts)), PULSES


class FromRest:
    """An excitation ``inner`` that commands 0 V in its first period (its mode unchanged).

    On a rig, the first command of a run goes out with the ARM, so it acts sooner after its
    sample than every later one (a slow MCU's 7.6 ms reply delay had not begun: 4.3 ms against
    10.3 ms), and dry friction keeps the push it gave. A replay, which holds every command for
    the same latency, then starts off by counts, which biased a fit by 4-8 %. From 0 V the
    early command moves nothing. ``period`` (s) is the control period: the first period is
    the one with ``obs.t`` under half of it."""

    def __init__(self, inner, period: float) -> None:
        self.inner, self.half = inner, 0.5 * period

    def reset(self) -> None:
        """Reset the inner excitation."""
        self.inner.reset()

    def __call__(self, obs: Observation) -> tuple:
        """0 V in the first period, then the inner excitation's volts."""
        u, mode = self.inner(obs)
        return where(obs.t < self.half, 0.0, u), mode
