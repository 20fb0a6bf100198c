"""The fit's Jacobian (twin.fitting.problem.Problem.jac) replays only what a column can move: a
rack map's knot that a log's replay never read is not replayed for that log, and the Jacobian
is the one that replays every column, to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from controller.params import Params
from twin.fitting import problem
from twin.fitting.identify import RigLog
from twin.fitting.problem import Problem
from twin.model import build_model, knots_read, shifts_alike
from twin.replay import Replay, replay_many
from twin.scenarios import run_scenario

MAP = (0.1, -0.15, 0.05, 0.25, -0.1, 0.2, 0.0)


@pytest.fixture
def replayed(monkeypatch) -> list[int]:
    """How many replays each of the Jacobian's simulate_many calls made, in order."""
    counts: list[int] = []
    simulate = problem.simulate_many

    def counted(jobs, *args, **kwargs):
        counts.append(len(jobs))
        return simulate(jobs, *args, **kwargs)

    monkeypatch.setattr(problem, "simulate_many", counted)
    return counts


def test_a_knot_no_replay_read_has_a_zero_column_and_is_not_replayed(monkeypatch, replayed):
    """Two 4 s ramps of a twin with a friction map (the cart keeps to a part of the rail):
    the Jacobian from the replays that can move, and from a replay of every column of every
    log, are equal to the bit; the first replays fewer, and the knots it left out have columns
    of 0."""
    truth = Params().replace(motor_gain=0.58, motor_damping=3.1, rack_friction_map=MAP)
    logs = []
    for seed in (0, 1):
        _, log = run_scenario("ramp", truth, seed, duration=4.0)
        logs.append(RigLog.from_arrays(f"ramp{seed}", log.arrays()))
    base = Params().replace(cart_friction=0.0, rack_friction_map=(0.3,) * len(MAP))
    names = ("motor_gain", "motor_damping", *(f"rack_friction_map[{k}]" for k in range(len(MAP))))
    x0 = np.array([0.6, 3.0, *(0.3,) * len(MAP)])
    fit = Problem(logs, base, names, x0)
    skipping = fit.jac(fit.z0)
    fewer = replayed[-1]
    monkeypatch.setattr(problem, "knots_read", lambda p, lo, hi: range(len(p.rack_friction_map)))
    fit = Problem(logs, base, names, x0)
    every = fit.jac(fit.z0)
    assert replayed[-1] == len(names) * len(logs) + 2 * len(logs)  # every column, every log
    assert fewer < replayed[-1]
    assert np.array_equal(skipping, every)
    data = every[: len(every) - (len(MAP) - 1)]  # the map's smoothing rows aside
    zero = [k for k in range(len(MAP)) if not data[:, 2 + k].any()]
    assert zero and replayed[-1] - fewer == len(zero) * len(logs)


@pytest.mark.parametrize("x", [-0.486, -0.3, -0.1621, 0.0, 0.081, 0.2, 0.486])
def test_only_the_knots_read_move_the_friction_at_a_cart_position(x):
    """At a cart position, each knot of a 7-knot map is moved by 0.1 N in turn, in the
    model itself (the native plugin's level on the friction row after mj_forward): the level
    moves only for knots of knots_read(x, x)."""
    p = Params().replace(rack_friction_map=MAP)

    def level(params: Params) -> float:
        import mujoco

        model = build_model(params)
        data = mujoco.MjData(model)
        data.qpos[0] = x
        mujoco.mj_forward(model, data)
        (row,) = np.flatnonzero(data.efc_type == mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)
        return float(data.efc_frictionloss[row])

    at = level(p)
    moved = set()
    for k in range(len(MAP)):
        knots = list(MAP)
        knots[k] += 0.1
        if level(p.replace(rack_friction_map=tuple(knots))) != at:
            moved.add(k)
    assert moved and moved <= set(knots_read(p, x, x)) and len(knots_read(p, x, x)) <= 3


@pytest.mark.parametrize(
    "truth",
    [
        Params().replace(motor_gain=0.58),
        Params().replace(stribeck_friction=0.4, stribeck_velocity=0.02, rod_damping=0.002),
    ],
    ids=["coulomb", "stribeck-hinge"],
)
def test_a_cart_starts_column_is_its_replays_but_for_rounding_and_is_not_replayed(
    truth, monkeypatch, replayed
):
    """Two 4 s chirps, each start moved off its first reading: each log's cart-start column
    is within 1e-8 of the replayed one (1 on the cart rows, 0 on the rod's), every other
    column is the replayed one to the bit, and a Jacobian replays 2 logs fewer."""
    logs = []
    for seed in (0, 1):
        _, log = run_scenario("chirp", truth, seed, duration=4.0)
        logs.append(RigLog.from_arrays(f"chirp{seed}", log.arrays()))
    names = ("motor_gain", "motor_damping", "cart_friction")
    x0 = np.array([getattr(truth, n) for n in names])
    z = Problem(logs, truth, names, x0).z0
    z[len(names) :] = [0.3, -0.2, 0.1, 0.4]  # counts: each log's cart and rod start
    shifted = Problem(logs, truth, names, x0).jac(z)
    fewer = replayed[-1]
    monkeypatch.setattr(problem, "shifts_alike", lambda *args: False)
    every = Problem(logs, truth, names, x0).jac(z)
    assert fewer == replayed[-1] - len(logs)
    cart = [len(names) + 2 * j for j in range(len(logs))]
    np.testing.assert_allclose(shifted[:, cart], every[:, cart], rtol=0, atol=1e-8)
    assert sorted(set(np.round(every[:, cart].ravel(), 6))) == [0.0, 1.0]
    rest = [c for c in range(len(z)) if c not in cart]
    assert np.array_equal(shifted[:, rest], every[:, rest])


def test_a_replay_that_reaches_a_stop_does_not_move_alike_and_says_so():
    """A cart started 2 mm from the +X stop and pushed at 6 V: started 1 mm further out it
    stops at the same place, not 1 mm on, so its start's column must be replayed; shifts_alike
    says so of that travel (and not of the travel in the middle of the rail)."""
    p = Params()
    times = np.arange(26) * p.control_period
    volts = np.full(len(times), 6.0)
    start = p.x_limit - 0.002
    (near,), travels = replay_many(
        [Replay(p, times, volts, (start, 0.0, np.pi, 0.0))], nthread=1, travel=True
    )
    (further,) = replay_many([Replay(p, times, volts, (start + 0.001, 0.0, np.pi, 0.0))])
    assert abs((further[-1, 0] - near[-1, 0]) - 0.001) > 5e-4  # the stop holds both
    assert not shifts_alike(p, *travels[0], 0.001)
    assert shifts_alike(p, -0.1, 0.1, 0.001) and not shifts_alike(
        p.replace(rack_friction_map=MAP), -0.1, 0.1, 0.001
    )
