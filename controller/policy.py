"""A user's policy in place of the stack's laws: observation vector in, volts out.

The vector is :data:`OBSERVATION`, the PC's estimate from the encoder counts at the control
rate, the same on the twin's environments (twin/envs/env.py) and on the rig. A policy is any
callable ``policy(obs: numpy.ndarray) -> float`` (V); it may have a ``reset()``. On a rig it
runs inside the supervisor's shield (:func:`shielded`): the voltage cap and the rail braking
override it, and the MCU's watchdog stops the motor if the PC stops talking.

    python scripts/sim.py --policy mypkg.policies:balance
    python scripts/hardware.py --port /dev/ttyUSB0 --policy runs/learnt_policy.py:policy
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller import laws
from controller.estimator import Observation
from controller.modes import POLICY
from controller.params import Params
from controller.supervisor import Shielded

#: The observation vector's entries, in order: m, m/s, rad (0 upright, + toward +X, wrapped to
#: (-pi, pi]), rad/s.
OBSERVATION = ("x", "x_dot", "theta", "theta_dot")


def observation_vector(obs: Observation) -> np.ndarray:
    """The policy's view of ``obs``: shape (4,) for one rig, (N, 4) for a batch, float64."""
    return np.stack([np.asarray(getattr(obs, name), float) for name in OBSERVATION], axis=-1)


class LinearPolicy:
    """u = -K . obs (V): linear state feedback over :data:`OBSERVATION` (K in V/m, V s/m,
    V/rad, V s/rad). Works on one vector or a batch of them."""

    def __init__(self, K: Sequence[float]) -> None:
        self.K = np.asarray(K, float)
        if self.K.shape != (len(OBSERVATION),) or not np.all(np.isfinite(self.K)):
            raise ValueError(
                f"K = {K!r} must be {len(OBSERVATION)} finite gains, one per entry of {OBSERVATION}"
            )

    def __call__(self, obs: np.ndarray) -> Any:
        """-K . obs (V): controller.laws.lqr, the supervisor's own law, element by element
        over a batch (obs of shape (N, 4))."""
        u = laws.lqr(self.K, *np.moveaxis(np.asarray(obs, float), -1, 0))
        return float(u) if np.ndim(u) == 0 else u


class PolicyController:
    """A policy as a controller of the one loop: (its volts, mode ``policy``)."""

    def __init__(self, policy: Callable[[np.ndarray], Any]) -> None:
        self.policy = policy
        self.K = getattr(policy, "K", None)

    def reset(self) -> None:
        """Call the policy's own ``reset()``, if it has one."""
        getattr(self.policy, "reset", lambda: None)()

    def __call__(self, obs: Observation) -> tuple[Any, str]:
        u = self.policy(observation_vector(obs))
        return (float(u) if np.ndim(u) == 0 else np.asarray(u, float)), POLICY


def shielded(policy: Callable[[np.ndarray], Any], params: Params) -> Shielded:
    """``policy`` inside the shield: capped at +/-voltage_limit (V), braked near the rail ends."""
    return Shielded(PolicyController(policy), params, cap=params.voltage_limit)


def load_policy(spec: str) -> Callable[[np.ndarray], Any]:
    """The callable ``spec`` names: ``package.module:name`` or ``path/to/file.py:name``.

    Raises:
        ValueError: with what was wrong and the expected form.
    """
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise ValueError(
            f"--policy {spec!r}: give module:callable, e.g. mypkg.policies:balance or "
            "runs/learnt_policy.py:policy"
        )
    try:
        if module_name.endswith(".py"):
            path = Path(module_name)
            if not path.is_file():
                raise ValueError(f"--policy {spec!r}: no file {path}")
            where = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(where)
            where.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"--policy {spec!r}: cannot import {module_name}: {exc}") from exc
    policy = getattr(module, attr, None)
    if not callable(policy):
        raise ValueError(f"--policy {spec!r}: {module_name} has no callable {attr!r}")
    return policy
