"""Which logs a fit rests on (twin.fitting.logs.split): a log in which the cart never moved is
left out of training and validation, and a fit whose logs all stood still is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.loop import run
from controller.pacing import RealTimePacer
from controller.params import Params
from controller.runlog import RunLog
from controller.scenarios import build_controller, get_scenario
from hardware import commissioning as steps
from hardware.emulator import EmulatorSetup, Mcu, parse_faults
from hardware.serial_rig import SerialRig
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


def _record(link: VirtualLink, params: Params, name: str, seed: int) -> RigLog:
    """A 6 s excitation as the README records them: from rest, on the virtual clock."""
    link.open()
    rig = SerialRig(link, params, reply_timeout=0.03, clock=link)
    rig.connect()
    try:
        steps.wait_still(rig, link)
        law = build_controller(get_scenario(name), params, seed=seed, duration=6.0)
        pacer = RealTimePacer(params.control_period, clock=link)
        log = run(rig, law, 6.0, params, RunLog(None), pacer=pacer)
    finally:
        rig.close()
    return RigLog.from_arrays(f"{name}{seed}", log.arrays())


def test_a_first_chirp_too_weak_to_break_the_cart_away_leaves_the_fit_within_3_percent():
    """The issue's slow MCU (7.6 ms late replies; C1 0.61, C2 2.7, F_c 1.1, F_s 0.4, v_s 0.02:
    a breakaway of 2.46 V) in the README's order, chirp, chirp, pulses, whose first chirp
    (seed 29: 0.8x of 3 V) never breaks the cart away. In training, it threw the Stribeck fit
    off: C1 -5 %, F_c -10 %, F_s +32 %, v_s -32 %, and the latency 5 ms for 10.3."""
    truth = P.replace(
        motor_gain=0.61,
        motor_damping=2.7,
        cart_friction=1.1,
        stribeck_friction=0.4,
        stribeck_velocity=0.02,
        rod_damping=0.002,
    )
    faults = parse_faults("delay=0.0076")
    link = VirtualLink(Mcu(truth, EmulatorSetup((0.0, 0.0, math.pi, 0.0), seed=14, faults=faults)))
    pc = P.replace(rod_damping=0.002)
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
