"""Which logs a fit rests on (twin.fitting.logs.split): a log in which the cart never moved is
left out of training and validation, and a fit whose logs all stood still is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.params import Params
from hardware import commissioning as steps
from hardware.emulator import EmulatorSetup, Mcu, parse_faults
from hardware.virtual import VirtualLink
from twin.fitting.identify import RigLog, fit, split
from twin.fitting.logs import STILL_COUNTS

P = Params()


def _log(name: str, x: list[float]) -> RigLog:
    n = len(x)
    return RigLog(name, np.array(x, float), np.zeros(n), np.arange(n) * 0.02, np.ones(n))


def test_a_log_whose_cart_never_moved_neither_trains_nor_validates():
    still = _log("still", [0, 1, 0, -1, 1])  # noise on a cart at rest: 2 counts
    a, b, c = (_log(n, [0, 5, 40, 90, 60]) for n in "abc")
    assert split([still, a, b, c]) == ([a, b], [c])
    train, validation = split([still, a])  # one log that moved: cut in time
    assert [log.name for log in train + validation] == ["a[:3]", "a[3:]"]
    moved_3 = _log("three", [0, 0, 3, 3, 3])
    assert split([moved_3, a]) == ([moved_3], [a])
    with pytest.raises(ValueError, match=f"no more than {STILL_COUNTS} counts in any log"):
        split([still, still])


def _record(
    link: VirtualLink, params: Params, name: str, seed: int, seconds: float = 6.0
) -> RigLog:
    """An excitation of ``seconds`` as the README records them: from rest, on the virtual
    clock (hardware.commissioning.excite_virtual)."""
    log = steps.excite_virtual(link, params, seconds, seed, scenario=name)
    return RigLog.from_arrays(f"{name}{seed}", log.arrays())


#: The issue's slow MCU: C1 0.61, C2 2.7, F_c 1.1, F_s 0.4, v_s 0.02 (a breakaway of 2.46 V),
#: its replies 7.6 ms late; the PC's parameters know only its damped hinge.
SLOW_MCU = P.replace(
    motor_gain=0.61,
    motor_damping=2.7,
    cart_friction=1.1,
    stribeck_friction=0.4,
    stribeck_velocity=0.02,
    rod_damping=0.002,
)
PC = P.replace(rod_damping=0.002)


def slow_mcu_link(seed: int) -> VirtualLink:
    """A virtual link to the slow MCU's emulator (its noise seeded ``seed``), rod hanging."""
    faults = parse_faults("delay=0.0076")
    return VirtualLink(
        Mcu(SLOW_MCU, EmulatorSetup((0.0, 0.0, math.pi, 0.0), seed=seed, faults=faults))
    )


def test_a_first_chirp_too_weak_to_break_the_cart_away_leaves_the_fit_within_3_percent():
    """The issue's slow MCU (7.6 ms late replies; C1 0.61, C2 2.7, F_c 1.1, F_s 0.4, v_s 0.02:
    a breakaway of 2.46 V) in the README's order, chirp, chirp, pulses, whose first chirp
    (seed 29: 0.8x of 3 V) never breaks the cart away. In training, it threw the Stribeck fit
    off: C1 -5 %, F_c -10 %, F_s +32 %, v_s -32 %, and the latency 5 ms for 10.3."""
    truth, pc, link = SLOW_MCU, PC, slow_mcu_link(14)
    logs = [_record(link, pc, n, s) for n, s in (("chirp", 29), ("chirp", 28), ("pulses", 28))]
    assert np.ptp(logs[0].x_counts) == 0 and np.ptp(logs[1].x_counts) > 400
    train, validation = split(logs)
    assert [log.name for log in train] == ["chirp28"]
    assert [log.name for log in validation] == ["pulses28"]
    result = fit(train, validation, pc, "stribeck")
    for name in ("motor_gain", "motor_damping", "cart_friction", "stribeck_friction"):
        assert result.values[name] == pytest.approx(getattr(truth, name), rel=0.03), name
    assert result.values["stribeck_velocity"] == pytest.approx(0.02, rel=0.03)
    assert abs(result.values["latency"] - 0.0103) <= result.intervals["latency"]


@pytest.mark.parametrize("turns", [-1, 1, 2])
def test_a_log_that_starts_turns_from_power_ups_zero_replays_where_its_rod_is(turns):
    """The rod's count keeps its turns from power-up (PROTOCOL.md E2): an excitation recorded
    after a swing-up starts at 3600 counts a turn. Its replay starts there, not a turn off (the
    wrapped angle, unwrapped by hand to the hanging side, started it at 0: every rod row of
    the residual was 3600 counts), and swings as the same log one turn down does."""
    from twin.fitting.residual import log_residual, simulate

    n, turn = 50, round(2 * math.pi / P.theta_resolution)
    t, u = np.arange(n) * 0.02, np.where(np.arange(n) < 10, 2.0, 0.0)
    still = RigLog("still", np.zeros(n), np.full(n, turns * turn, float), t, np.zeros(n))
    assert np.max(np.abs(log_residual(still, P))) < 1e-6
    low = RigLog("low", np.zeros(n), np.full(n, 50.0), t, u)  # 5 degrees off, pushed
    high = RigLog("high", np.zeros(n), np.full(n, 50.0 + turns * turn), t, u)
    (x_low, th_low), (x_high, th_high) = simulate(low, P), simulate(high, P)
    assert np.ptp(th_low) > 20  # it swings
    assert np.allclose(th_high - turns * turn, th_low, atol=1e-6) and np.allclose(x_high, x_low)


def test_the_latency_scans_first_fit_tries_the_next_start_only_past_the_misfit_floors(
    monkeypatch,
):
    """LatencyScan fits from its first start (identification's robust one) and, while the fit
    leaves more than the misfit floors, from the next (the linear one), keeping the least
    cost: from the robust start alone, whose coarse F_s and v_s replayed best before the fit,
    a Stribeck fit of six 10 s emulator logs ended at 600x the linear start's cost (C1 +14 %,
    v_s -73 %). Here, a chirp of the twin from two starts, one far off."""
    from twin.fitting import latency
    from twin.fitting.latency import LatencyScan
    from twin.fitting.structures import STRUCTURES
    from twin.scenarios import run_scenario

    truth = P.replace(motor_gain=0.61, cart_friction=1.1, rod_damping=0.002, latency=0.004)
    _, run_log = run_scenario("chirp", truth, 3, duration=3.0)
    logs = [RigLog.from_arrays("chirp3", run_log.arrays())]
    names = STRUCTURES["coulomb"]
    near = {n: getattr(truth, n) for n in names}
    far = {"motor_gain": 1.8, "motor_damping": 0.1, "cart_friction": 0.2}
    base = truth.replace(latency=0.0)
    alone = [LatencyScan(logs, base, names, [s]).at(4)[0] for s in (near, far)]
    assert alone[1].cost > 1e6 * alone[0].cost  # the far start stays far
    solves = []
    real = latency.Problem.solve
    monkeypatch.setattr(latency.Problem, "solve", lambda self: solves.append(1) or real(self))
    other = {**far, "motor_gain": 0.05}
    both = LatencyScan(logs, base, names, [far, near, other]).at(4)[0]
    assert both.cost == alone[0].cost and np.array_equal(both.x, alone[0].x)
    assert len(solves) == 2  # far, then near, which fits: the third is not tried
    solves.clear()
    assert LatencyScan(logs, base, names, [near, far]).at(4)[0].cost == alone[0].cost
    assert len(solves) == 1


def test_a_log_whose_mcu_clock_goes_back_is_refused_and_one_across_the_wrap_is_read():
    """The estimator's rule (controller.estimator.clock_step) reads a log's times too: a step
    back of 10 us read as a 4295 s period across the 32-bit wrap, a replay of 71 minutes."""
    from twin.replay import sample_times

    wrap = 1 << 32
    n = 6
    across = np.array([wrap - 40_000 + 20_000 * k for k in range(n)]) % wrap
    log = {"x_counts": np.zeros(n), "theta_counts": np.zeros(n), "u": np.zeros(n)}
    assert np.allclose(sample_times({**log, "mcu_time_us": across}), np.arange(n) * 0.02)
    back = np.array([0, 20_000, 40_000, 39_990, 60_000, 80_000])
    with pytest.raises(ValueError, match="does not go forward at sample 3"):
        RigLog.from_arrays("back", {**log, "mcu_time_us": back})
    with pytest.raises(ValueError, match="does not go forward at sample 1"):
        RigLog.from_arrays("same", {**log, "mcu_time_us": np.array([5, 5, 20_005])})
