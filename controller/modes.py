"""The names of the controllers' modes: the one home of the strings the log, the metrics, the
plots and the viewer use. A batched controller reports modes as codes, the index into
:data:`MODES`; :func:`mode_name` turns codes into the names."""

from __future__ import annotations

from typing import Any

import numpy as np

LQR, SWINGUP, BRAKE, OFF, CHIRP, RAMP = "lqr", "swingup", "brake", "off", "chirp", "ramp"
#: A user's policy (controller.policy) in command.
POLICY = "policy"
#: The coasting-pulse excitation (controller.openloop.Pulses).
PULSES = "pulses"
#: Every mode, in code order.
MODES = (LQR, SWINGUP, BRAKE, OFF, CHIRP, RAMP, POLICY, PULSES)
#: The mode codes of :data:`MODES`.
CODE = {name: k for k, name in enumerate(MODES)}
_NAMES = np.array(MODES, dtype=object)


def mode_name(code: Any) -> Any:
    """The name of a mode code, or an object array of names for an array of codes."""
    if isinstance(code, np.ndarray):
        return _NAMES[code]
    return MODES[code]
