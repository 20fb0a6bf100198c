"""The intervals of a real fit (twin.fitting.problem.uncertainty) on logs that each move the fit
their own way: the README's six 10 s logs of the issue's slow MCU, in virtual time."""

from __future__ import annotations

import numpy as np

from hardware import commissioning as steps
from tests.test_fit_logs import PC, SLOW_MCU, _record, slow_mcu_link
from twin.fitting import identify, problem
from twin.fitting.identify import fit, split


def test_the_stribeck_velocity_of_six_slow_mcu_logs_is_inside_its_interval(monkeypatch):
    """Seed 3 of the coverage run in the README (3 chirps and 3 pulse trains of 10 s, the
    first a pulse train; 4 train, 2 validate): v_s is 2.0 % off. The sandwich with the
    latency's spread gave +-1.1 %, and held it in 16 of 20 seeds; the spread of the four
    delete-one-log fits gives +-5 %. Every value is within 3 % and inside its interval."""
    seen = {}

    def sandwich(*args):
        seen["sandwich"] = problem.sandwich.__wrapped__(*args)
        return seen["sandwich"]

    def spread(*args):
        seen["spread"] = identify.latency_spread.__wrapped__(*args)
        return seen["spread"]

    sandwich.__wrapped__, spread.__wrapped__ = problem.sandwich, identify.latency_spread
    monkeypatch.setattr(problem, "sandwich", sandwich)
    monkeypatch.setattr(identify, "latency_spread", spread)
    link = slow_mcu_link(3)
    plan = steps.session_plan("six", 3)
    assert plan[0] == ("pulses", 10.0, 10)  # the README's six logs, rotated by 3
    logs = [_record(link, PC, name, s, seconds) for name, seconds, s in plan]
    train, validation = split(logs)
    assert len(train) == 4
    result = fit(train, validation, PC, "stribeck")
    p = len(result.names)
    cov, critical = seen["sandwich"]
    sandwich_half = np.hypot(critical[:p] * np.sqrt(np.diag(cov)[:p]), seen["spread"])
    for name in result.names:
        truth = getattr(SLOW_MCU, name)
        assert abs(result.values[name] - truth) <= 0.03 * truth, name
        assert abs(result.values[name] - truth) <= result.intervals[name], name
    k = result.names.index("stribeck_velocity")
    assert abs(result.values["stribeck_velocity"] - 0.02) > sandwich_half[k]
    assert abs(result.values["latency"] - 0.0103) <= result.intervals["latency"]
