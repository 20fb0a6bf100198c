"""Open-loop voltage programmes for checking the model: zero volts and a seeded chirp."""

from __future__ import annotations

import math

import numpy as np

from controller.estimator import Observation
from controller.modes import CHIRP, OFF


class ZeroVolts:
    """Always 0 V (the ``free`` scenario)."""

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, obs: Observation) -> tuple[float, str]:
        """0 V, mode ``off``."""
        return 0.0, OFF


class Chirp:
    """A linear chirp of ``amplitude`` V from ``f0`` to ``f1`` Hz over ``duration`` s.

    The seed draws the starting phase and a small amplitude scatter, so different seeds give
    different but reproducible excitations.
    """

    def __init__(
        self,
        amplitude: float = 3.0,
        f0: float = 0.3,
        f1: float = 3.0,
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
        """The chirp's voltage at ``obs.t``."""
        t = obs.t
        rate = (self.f1 - self.f0) / self.duration
        phase = 2.0 * math.pi * (self.f0 * t + 0.5 * rate * t * t) + self.phase
        return self.amplitude * math.sin(phase), CHIRP
