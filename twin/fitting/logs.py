"""What identification reads of a rig's log (:class:`RigLog`), and the training/validation
split."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twin.replay import sample_times


@dataclass(frozen=True)
class RigLog:
    """What identification reads of one log: counts, MCU time and applied volts."""

    name: str
    x_counts: np.ndarray
    theta_counts: np.ndarray
    t: np.ndarray  # s, from the MCU's timestamps, starting at 0
    u: np.ndarray  # V applied
    score_from: int = 0  # the residual counts from this sample on (the run starts at 0)

    @classmethod
    def from_arrays(cls, name: str, log: dict[str, np.ndarray]) -> RigLog:
        """Take the rig's columns of a run log (controller.runlog.read_log)."""
        for column in ("x_counts", "theta_counts", "mcu_time_us", "u"):
            if column not in log:
                raise ValueError(f"log {name!r} has no column {column!r}; is it a run log?")
        t = sample_times(log)
        steps = np.diff(t)
        u = np.nan_to_num(log["u"])
        # A rig's first period is irregular (the first command arms the MCU): start at the
        # first sample from which the periods are regular.
        regular = np.abs(steps - np.median(steps)) <= 0.25 * np.median(steps) if len(steps) else []
        first = int(np.argmax(regular)) if len(steps) and regular.any() else 0
        return cls(
            name,
            log["x_counts"][first:].astype(float),
            log["theta_counts"][first:].astype(float),
            t[first:] - t[first],
            u[first:],
        )


#: A log whose cart count spans no more than this (counts) never moved the cart: its volts
#: stayed below the breakaway throughout.
STILL_COUNTS = 2


def moved(log: RigLog) -> bool:
    """Whether ``log``'s cart moved: its count spanned more than STILL_COUNTS."""
    x = np.asarray(log.x_counts, float)
    return bool(len(x)) and float(np.max(x) - np.min(x)) > STILL_COUNTS


def split(logs: Sequence[RigLog], share: float = 0.7) -> tuple[list[RigLog], list[RigLog]]:
    """Training and validation logs: every third log validates; a single log is cut in time:
    its first ``share`` trains, and the rest validates (simulated from the log's start).

    A log in which the cart never moved (``moved``) is in neither. It says only that the
    breakaway was not reached, a bound and not a trajectory: in training, the cliff of its
    residual where a model first breaks the cart away threw a Stribeck fit 5-32 % off with its
    latency at half the truth; in validation, it would score any model that does not move the
    cart as perfect. A ValueError says so when no log moved the cart."""
    logs = [log for log in logs if moved(log)]
    if not logs:
        raise ValueError(
            f"the cart moved no more than {STILL_COUNTS} counts in any log: they tell a fit "
            "nothing of the drive; record logs that move the cart (a chirp of more volts, "
            "--set chirp_amplitude=4.5, or --scenario pulses)"
        )
    if len(logs) >= 2:
        val = [log for k, log in enumerate(logs) if k % 3 == 2] or [logs[-1]]
        return [log for log in logs if log not in val], val
    log = logs[0]
    cut = int(len(log.u) * share)
    head = RigLog(
        f"{log.name}[:{cut}]", log.x_counts[:cut], log.theta_counts[:cut], log.t[:cut], log.u[:cut]
    )
    tail = RigLog(f"{log.name}[{cut}:]", log.x_counts, log.theta_counts, log.t, log.u, cut)
    return [head], [tail]
