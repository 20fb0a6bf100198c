"""Where identification's fit starts (twin.fitting.identify): the robust start, the linear one,
and the linear one with no Stribeck excess, each tried while the fit before leaves a misfit."""

from __future__ import annotations

import numpy as np
import pytest

from controller.params import Params
from tests.test_fit_logs import PC, SLOW_MCU, _record, slow_mcu_link
from tests.test_identify import HIDDEN
from twin.fitting.fit_report import MISFIT_FLOORS, QUANTISATION_FLOOR
from twin.fitting.identify import RigLog, _start, split
from twin.fitting.linear_start import linear_start
from twin.fitting.problem import fit_bounds
from twin.fitting.latency import LatencyScan
from twin.scenarios import run_scenario

P = Params()


def test_a_stribeck_fit_whose_first_starts_overrate_the_breakaway_finds_the_truth():
    """The issue's slow MCU (7.6 ms late replies; C1 0.61, C2 2.7, F_c 1.1, F_s 0.4, v_s 0.02),
    three 6 s logs in the README's order, chirp, pulses, chirp (seed 18 of a coverage run: its
    first chirp moved the cart 3.4 mm). The robust and the linear start both put F_s at 0.74;
    from both, the fit ended at 14 counts RMS (126 on validation), F_s +87 %, v_s -87 %, and
    was reported as out-of-menu physics. From the linear start without Stribeck friction, the
    fit is within the floors and every value within 1 % (the fit at 10 ms, where the whole
    scan ends, within 0.3 %: C1 0.6105, C2 2.6985, F_c 1.1018, F_s 0.399, v_s 0.0201)."""
    truth, pc, link = SLOW_MCU, PC, slow_mcu_link(18)
    plan = (("chirp", 36), ("pulses", 36), ("chirp", 37))
    logs = [_record(link, pc, name, seed) for name, seed in plan]
    assert np.ptp(logs[0].x_counts) * P.x_resolution < 0.005  # the weak first chirp
    train, _ = split(logs)
    names, params, starts, _ = _start(train, pc, "stribeck", False)
    assert [s["stribeck_friction"] for s in starts[1:]] == [pytest.approx(0.74, abs=0.01), 0.0]
    # from the third start alone (LatencyScan tries it after the other two leave a misfit,
    # tests/test_fit_logs.py; those two fits cost 2-4x this one, and are not repeated here)
    result, problem = LatencyScan(train, params, names, starts[2:]).at(10)  # 10 ms: the best
    rms = np.sqrt(np.mean(problem.data_rows(result.fun) ** 2))
    assert rms <= MISFIT_FLOORS * QUANTISATION_FLOOR
    values = dict(zip(names, problem.values(result.x)))
    for name in ("motor_gain", "motor_damping", "cart_friction", "stribeck_friction"):
        assert values[name] == pytest.approx(getattr(truth, name), rel=0.01), name
    assert values["stribeck_velocity"] == pytest.approx(0.02, rel=0.01)


def test_noisy_counts_give_a_start_inside_the_bounds_that_a_twin_can_be_built_from():
    """Pulse logs with 4 counts of cart noise (2.4 of rod noise): the linear start's C2 comes
    out negative from the twice-differenced counts (-0.29 N s/m for 3.1), and building the
    robust start's twin from it raised ParamError. Each start is now inside the fit's bounds,
    and a twin is built from each."""
    p = Params()
    truth = p.replace(
        **HIDDEN,
        drive_deadband=0.8,
        x_noise=4 * p.x_resolution,
        theta_noise=2.4 * p.theta_resolution,
    )
    logs = []
    for seed in (0, 1, 2):
        _, log = run_scenario("pulses", truth, seed, duration=6.0)
        logs.append(RigLog.from_arrays(f"pulses{seed}", log.arrays()))
    train, _ = split(logs)
    start, _ = linear_start(train, p)
    lower, upper = fit_bounds(list(start), p)
    assert np.all((lower <= list(start.values())) & (list(start.values()) <= upper)), start
    names, base, starts, _ = _start(train, p, "deadband", False)
    for s in starts:
        base.replace(**{n: v for n, v in s.items() if n in names})  # a twin can be built
