"""The latency of identification's fit, on the physics-step grid: a fit at the linear start's
latency, a scan of the whole grid with its values held, a walk from the best toward less
residual, and the profile of the cost that gives the latency's interval and how far the
parameters move over it."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controller.params import Params
from twin.fitting.fit_report import MISFIT_FLOORS, QUANTISATION_FLOOR
from twin.fitting.logs import RigLog
from twin.fitting.problem import Problem, value_of
from twin.fitting.residual import residual_of, simulate_many

#: The profile's bar: latencies whose cost is within chi2(1, 95 %) = 3.84 variances of the
#: least are inside the interval.
CHI2_95 = 3.84


class LatencyScan:
    """The fits of ``names`` on ``train`` at latencies of the physics-step grid (``tried``:
    grid step -> (least_squares result, Problem)), started from ``starts`` (identification's:
    the robust start's values, the linear start's, and the linear one's without Stribeck
    friction; see ``at``) or from a neighbouring latency's fit."""

    def __init__(
        self,
        train: Sequence[RigLog],
        params: Params,
        names: Sequence[str],
        starts: Sequence[dict],
    ) -> None:
        self.train, self.params, self.names = list(train), params, tuple(names)
        self.starts = [s for k, s in enumerate(starts) if s not in starts[:k]]  # distinct
        self.step, self.grid = params.physics_timestep, params.steps_per_period
        self.tried: dict[int, tuple] = {}

    def at(self, steps: int, near: int | None = None) -> tuple:
        """The fit at ``steps`` of latency, from the starts or from the fit at grid step
        ``near`` (it converges in a few iterations); kept in ``tried``. From the starts: the
        first, and while the fit leaves more than the misfit floors (MISFIT_FLOORS times the
        quantisation floor) the next, keeping the least cost. (A Stribeck fit of six 10 s
        emulator logs from the robust start alone, whose coarse F_s and v_s had replayed best,
        ended at 25 times the floor, 600 times the linear start's cost, C1 14 % and v_s 73 %
        off.)"""
        base = self.params.replace(latency=steps * self.step)
        if near is None:
            fits = []
            for start in self.starts:
                x0 = np.array([start.get(n, value_of(base, n)) for n in self.names], float)
                problem = Problem(self.train, base, self.names, x0)
                result = problem.solve()
                fits.append((result, problem))
                rms = np.sqrt(np.mean(problem.data_rows(result.fun) ** 2))
                if rms <= MISFIT_FLOORS * QUANTISATION_FLOOR:
                    break
            self.tried[steps] = min(fits, key=lambda fit: fit[0].cost)
            return self.tried[steps]
        else:
            result, other = self.tried[near]
            x0 = other.values(result.x)
            problem = Problem(self.train, base, self.names, x0, other.offsets(result.x))
        self.tried[steps] = (problem.solve(), problem)
        return self.tried[steps]

    def cost(self, steps: int) -> float:
        return self.tried[steps][0].cost

    def held_scan(self, k: int) -> int:
        """The grid step whose replay of the training logs, with the fit at ``k``'s values
        and starts held, costs least (one replay a latency, all at once)."""
        result, problem = self.tried[k]
        held, offsets = problem.params(result.x), problem.offsets(result.x)
        jobs = [
            (log, held.replace(latency=j * self.step), o)
            for j in range(self.grid + 1)
            for log, o in zip(self.train, offsets)
        ]
        costs = [
            float(np.sum(residual_of(job[0], r) ** 2)) for job, r in zip(jobs, simulate_many(jobs))
        ]
        return int(np.argmin(np.sum(np.reshape(costs, (self.grid + 1, len(self.train))), axis=1)))

    def walk(self, k: int) -> int:
        """Fit the neighbours of ``k`` each way while the cost falls; the least cost's step."""
        for direction in (-1, 1):
            j = k + direction
            while 0 <= j <= self.grid:
                if j not in self.tried:
                    self.at(j, near=j - direction)
                if self.cost(j) >= self.cost(j - direction):
                    break
                j += direction
        return min(self.tried, key=self.cost)

    def best(self, latency0: float) -> int:
        """The best grid step: the fit at the linear start's ``latency0`` (s; biased by a step
        or more: finite differences smear the timing, and static friction shifts it), the
        held scan of the grid, a fit at its best, and the walk from there."""
        k = round(latency0 / self.step)
        self.at(k)
        scanned = self.held_scan(k)
        if scanned != k:
            self.at(scanned, near=k)
        return self.walk(scanned)

    def interval(self, best: int) -> tuple[float, list[int]]:
        """The latency's 95 % half-width (s) and the grid steps inside it, from the profile
        of the cost (each latency fitted anew): the walk goes on while a neighbour is inside,
        so both ends are seen. The rig's delay lies between grid steps (and varies by a tick
        from command to command), and such a delay may fit best at either neighbouring step:
        the interval reaches a whole step past the last latency inside. (Half a step left out
        a slow MCU's 10.3 ms when its logs fit best at 11 ms: tests/test_commissioning.py.) A
        misfit's profile says nothing: its interval is the whole grid."""
        result, problem = self.tried[best]
        data = problem.data_rows(result.fun)
        variance = float(np.sum(data**2)) / max(len(data) - len(result.x), 1)

        def inside(j: int) -> bool:
            return 2 * (self.cost(j) - result.cost) <= CHI2_95 * variance

        if np.sqrt(np.mean(data**2)) > MISFIT_FLOORS * QUANTISATION_FLOOR:
            steps_in = [j for j in self.tried if inside(j)]
            return (max(best, self.grid - best) + 0.5) * self.step, steps_in
        for direction in (-1, 1):
            j = best + direction
            while 0 <= j <= self.grid and (j not in self.tried or inside(j)):
                if j not in self.tried:
                    self.at(j, near=j - direction)
                    if not inside(j):
                        break
                j += direction
        steps_in = [j for j in self.tried if inside(j)]
        return (max(best - min(steps_in), max(steps_in) - best) + 1) * self.step, steps_in


def latency_spread(tried: dict, best: int, inside: Sequence[int]) -> np.ndarray:
    """How far the model parameters move over the latency's own uncertainty: the largest
    change from the best fit to a fit at a latency inside its interval, and at least the change
    to a neighbouring step (the rig's delay lies between grid steps, and varies from command to
    command by as much: the MCU acts on a command at its next tick). Each entry is added in
    quadrature to the interval at the best latency, which holds the latency fixed. On a slow
    MCU's logs (10.25 ms, between grid steps; chirp, pulses, chirp; Stribeck) that interval
    alone held the truth in 4-8 of 14 seeded repeats; with this, C1, C2 and F_c in 20 of 20,
    F_s in 16 and v_s in 19."""

    def values(j: int) -> np.ndarray:
        result, problem = tried[j]
        return problem.values(result.x)

    at_best = values(best)
    spread = np.zeros_like(at_best)
    for j in {*inside, best - 1, best + 1} & tried.keys():
        spread = np.maximum(spread, np.abs(values(j) - at_best))
    return spread
