"""A least-squares solve past hope stops where it is (twin.fitting.problem.Problem.past_hope):
a misfit's solve ends early and would have gained little more; a fit that reaches the gate is
the same to the bit with or without the rule."""

from __future__ import annotations

import numpy as np
import pytest

from controller.params import Params
from twin.fitting import problem
from twin.fitting.fit_report import MISFIT_FLOORS, QUANTISATION_FLOOR
from twin.fitting.identify import RigLog, fit, split
from twin.fitting.problem import Problem
from twin.scenarios import run_scenario

GATE = MISFIT_FLOORS * QUANTISATION_FLOOR


def _chirps(truth: Params, seeds=(0, 1, 2), seconds: float = 4.0) -> list[RigLog]:
    out = []
    for seed in seeds:
        _, log = run_scenario("chirp", truth, seed, duration=seconds)
        out.append(RigLog.from_arrays(f"chirp{seed}", log.arrays()))
    return out


def _rms(p: Problem, result) -> float:
    return float(np.sqrt(np.mean(p.data_rows(result.fun) ** 2)))


def test_a_misfit_stops_where_it_crawls_and_the_rest_of_its_solve_gains_little(monkeypatch):
    """A rod whose bearing damps it (0.002 N m s, the emulator's), fitted without that term:
    Coulomb friction on the cart cannot fit it. The solve stops (status -2) with its RMS above
    3 gates, in fewer replays than the whole solve, and the whole solve ends within 0.5 % of
    that RMS."""
    truth = Params().replace(rod_damping=0.002)
    logs = _chirps(truth, seeds=(0, 1))
    names = ("motor_gain", "motor_damping", "cart_friction")
    base = Params().replace(latency=truth.latency)
    x0 = np.array([getattr(base, n) for n in names])
    stopped_problem = Problem(logs, base, names, x0)
    stopped = stopped_problem.solve()
    monkeypatch.setattr(problem, "HOPELESS", float("inf"))  # the rule off
    whole_problem = Problem(logs, base, names, x0)
    whole = whole_problem.solve()
    assert stopped.status == -2 and whole.status > 0, (stopped.status, whole.status)
    assert _rms(stopped_problem, stopped) > 3.0 * GATE
    assert stopped.nfev < whole.nfev and stopped.njev < whole.njev
    assert _rms(stopped_problem, stopped) <= 1.005 * _rms(whole_problem, whole)


def test_a_fit_that_reaches_the_gate_is_the_same_to_the_bit_without_the_rule(monkeypatch):
    """Coulomb logs fitted by the Coulomb structure: the rule never stops its solves, so the
    values, intervals and residuals are those of the solves run to the end."""
    truth = Params().replace(motor_gain=0.58, motor_damping=3.1, cart_friction=0.95)
    train, validation = split(_chirps(truth))
    statuses = []
    solve = Problem.solve

    def seen(self):
        result = solve(self)
        statuses.append(result.status)
        return result

    monkeypatch.setattr(Problem, "solve", seen)
    with_rule = fit(train, validation, Params(), "coulomb")
    monkeypatch.setattr(problem, "HOPELESS", float("inf"))
    without = fit(train, validation, Params(), "coulomb")
    assert with_rule.train_rms <= GATE
    assert statuses and -2 not in statuses
    assert with_rule.values == without.values and with_rule.intervals == without.intervals
    assert (with_rule.train_rms, with_rule.validation_rms) == (
        without.train_rms,
        without.validation_rms,
    )
    assert np.array_equal(with_rule.correlation, without.correlation)
    assert with_rule.values["motor_gain"] == pytest.approx(0.58, rel=0.03)
