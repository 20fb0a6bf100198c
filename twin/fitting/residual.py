"""The replay residual identification minimises: the twin fed each log's volts (the one replay
of a log, twin.replay) against the logged counts, and each log's start offset."""

from __future__ import annotations

import inspect
from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from controller import encoder
from controller.params import Params
from twin.fitting.logs import RigLog
from twin.replay import Replay, replay_many


def simulate_many(jobs, nthread: int = 2, travel: bool = False):
    """:func:`simulate` of every ``(log, params, offset)`` of ``jobs``, at once: the one replay
    of a log (twin.replay.replay_many: one ``mujoco.rollout`` call, each on its own model, on
    ``nthread`` threads), from rest at the first reading moved by ``offset``. With
    ``travel``, (counts, travels): each replay's least and most cart position (m) over its
    physics steps (twin.replay.replay_many)."""
    replays = []
    for log, params, offset in jobs:
        x0, th0 = encoder.from_counts(  # unwrapped: a log may start turns from power-up's 0
            log.x_counts[0] + offset[0], log.theta_counts[0] + offset[1], params
        )
        replays.append(Replay(params, log.t, log.u, (x0, 0.0, th0, 0.0)))
    states, travels = replay_many(replays, nthread, travel=True)
    counts = [
        encoder.exact_counts(s[:, 0], s[:, 2], params) for s, (_, params, _) in zip(states, jobs)
    ]
    return (counts, travels) if travel else counts


def simulate(
    log: RigLog, params: Params, offset: Sequence[float] = (0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """The twin fed ``log``'s volts from its first sample, at rest (an excitation run starts
    with the rod hanging still), on the log's time base: the cart and rod angle, in counts
    (continuous), at each logged sample. ``offset`` (counts, cart and rod) moves the start
    from the first reading, which is the true start only to within its quantisation."""
    return simulate_many([(log, params, offset)], nthread=1)[0]


def log_residual(log: RigLog, params: Params, offset: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Simulated minus logged counts of one log, cart then rod, from its ``score_from``."""
    return residual_of(log, simulate(log, params, offset))


def residual_of(log: RigLog, replay: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    xs, ths = replay
    k = log.score_from
    return np.concatenate([xs[k:] - log.x_counts[k:], ths[k:] - log.theta_counts[k:]])


def residual(logs: Sequence[RigLog], params: Params, offsets=None) -> np.ndarray:
    """Simulated minus logged counts, cart then rod, of every log (``offsets``: each log's
    start offset in counts, as :func:`simulate`; none by default), replayed at once."""
    offsets = offsets if offsets is not None else [(0.0, 0.0)] * len(logs)
    replays = simulate_many([(log, params, o) for log, o in zip(logs, offsets)])
    return np.concatenate([residual_of(log, r) for log, r in zip(logs, replays)])


#: How far (counts) a log's true start may lie from its first reading, cart and rod: half a
#: count of quantisation, and sensor noise of up to 0.6 counts at 4 standard deviations. (At
#: 1 count, a log with 0.5 counts of noise, one in about six, pinned its start on the bound,
#: and the fit settled 2 ms off in latency, C1 3 % off, at twice the floor.)
START_OFFSET = 3.0


def fit_offsets(logs: Sequence[RigLog], params: Params) -> list[tuple[float, float]]:
    """Each log's start offset (counts) that best fits it with ``params`` held: how a
    validation log is scored (its start is as unknown as a training log's)."""
    out = []
    for log in logs:
        replays = _OffsetReplays(log, params)
        result = least_squares(
            replays.residual,
            np.zeros(2),
            bounds=(-START_OFFSET, START_OFFSET),
            diff_step=1e-3,
            max_nfev=30,
            **({"workers": replays.map} if _WORKERS else {}),
        )
        out.append(tuple(result.x.tolist()))
    return out


#: Whether least_squares takes a ``workers`` map for its finite differences (scipy 1.16 on);
#: without it, :func:`fit_offsets` replays them one by one, to the same bits.
_WORKERS = "workers" in inspect.signature(least_squares).parameters


class _OffsetReplays:
    """:func:`log_residual` of one log at start offsets, for least_squares: the offsets of a
    finite-difference Jacobian (its ``workers`` map) are replayed in one :func:`simulate_many`
    on two threads, and the residual of each is then the one kept for it, the same bits."""

    def __init__(self, log: RigLog, params: Params) -> None:
        self.log, self.params = log, params
        self.ready: dict[bytes, np.ndarray] = {}

    def residual(self, offset: np.ndarray) -> np.ndarray:
        done = self.ready.pop(np.asarray(offset, float).tobytes(), None)
        return done if done is not None else log_residual(self.log, self.params, offset)

    def map(self, fun, offsets) -> list[np.ndarray]:
        offsets = [np.asarray(o, float) for o in offsets]
        replays = simulate_many([(self.log, self.params, o) for o in offsets])
        for o, replay in zip(offsets, replays):
            self.ready[o.tobytes()] = residual_of(self.log, replay)
        return [fun(o) for o in offsets]
