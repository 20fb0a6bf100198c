"""The batched pipeline is the single one: a batch of twins gives, rig for rig, the same bits
as each rig's own run, in every period's volts and mode and in every metric (``==``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.estimator import Estimator
from controller.modes import CODE
from controller.params import Params
from controller.rig import Reading
from controller.runlog import RunLog
from controller.scenarios import get_scenario
from controller.supervisor import Supervisor
from twin.studies import tuning
from twin.studies.batch import Case, run_batch
from twin.scenarios import run_scenario


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"compensation": "feedforward"},
        {"swingup_law": "paper"},
        {"brake_decel": 1e6, "dither_amplitude": 0.0},
        {"fallback": "off"},
    ],
)
def test_supervisor_over_arrays_gives_each_elements_scalar_volts(overrides):
    p = Params(**overrides)
    rng = np.random.default_rng(1)
    n = 3000
    x = rng.uniform(-0.48, 0.48, n)
    x_dot = rng.choice([0.0, 1.0], n) * rng.normal(0, 1.0, n)  # many exact zeros
    theta = rng.uniform(-math.pi, math.pi, n) * rng.choice([0.1, 1.0], n)
    theta_dot = rng.normal(0, 3.0, n) * rng.choice([0.0, 1.0], n, p=[0.1, 0.9])
    amp, width = rng.uniform(0, 5, n), rng.uniform(0, 100, n)
    u_batch, codes = Supervisor(p, amplitude=amp, width=width).decide(x, x_dot, theta, theta_dot)
    scalar = [
        Supervisor(p, amplitude=float(amp[i]), width=float(width[i])).decide(
            float(x[i]), float(x_dot[i]), float(theta[i]), float(theta_dot[i])
        )
        for i in range(n)
    ]
    assert u_batch.tolist() == [u for u, _ in scalar]
    assert codes.tolist() == [c for _, c in scalar]
    fallback = CODE["off"] if p.fallback == "off" else CODE["swingup"]
    assert set(codes.tolist()) == {CODE["lqr"], CODE["brake"], fallback}


def test_estimator_over_arrays_gives_each_elements_scalar_estimate():
    p = Params()
    rng = np.random.default_rng(2)
    counts = rng.integers(-4000, 4000, size=(6, 2, 30))
    # late, early, repeated and wrapping MCU timestamps
    t_us = (
        np.arange(6)[:, None] * 20_000 + rng.integers(-900, 900, size=(6, 30)) + (1 << 32) - 50_000
    ) % (1 << 32)
    t_us[3, :5] = t_us[2, :5]
    batch = Estimator(p)
    scalars = [Estimator(p) for _ in range(30)]
    for k in range(6):
        got = batch.update(
            Reading(counts[k, 0].astype(float), counts[k, 1].astype(float), t_us[k].astype(float))
        )
        want = [
            est.update(Reading(int(counts[k, 0, i]), int(counts[k, 1, i]), int(t_us[k, i])))
            for i, est in enumerate(scalars)
        ]
        for name in ("t", "x", "x_dot", "theta", "theta_dot"):
            assert getattr(got, name).tolist() == [getattr(o, name) for o in want], name


#: The rack's laws beyond one level: Stribeck friction, a friction map along the rail, and a
#: drive that pushes toward -X with 0.85 of its +X gain.
LAWS = {
    "one level": {},
    "stribeck": {"stribeck_friction": 0.5},
    "map and reverse gain": {
        "rack_friction_map": (0.4, -0.3, 0.2, 0.5),
        "reverse_gain_ratio": 0.85,
    },
}


@pytest.mark.parametrize(
    "scenario, law",
    [("hold", "one level"), ("kick", "one level"), ("hold", "stribeck"), ("kick", "stribeck")]
    + [("hold", "map and reverse gain"), ("kick", "map and reverse gain")],
)
def test_batched_run_is_bit_identical_to_each_rigs_own_run(scenario, law):
    """Every period's u and mode, and every metric, with noise and latency on; also with
    Stribeck friction and a map along the rail (the native plugin sets each rig's level from
    its own state every physics step) and a reverse gain."""
    p = tuning.scoring_params(get_scenario(scenario).base_params())
    p = p.replace(**LAWS[law])
    amps, widths = [1.5, 0.7], [20.0, 5.0]
    cases = [Case(scenario, p.cart_friction, 0), Case(scenario, 1.0, 1)]
    log = RunLog()
    metrics = run_batch(p, amps, widths, cases, log=log)
    u, mode = log.column("u"), log.column("mode")
    assert u.shape == (round(get_scenario(scenario).duration * p.control_rate), 4)
    for i, (a, w) in enumerate(zip(amps, widths)):
        for j, case in enumerate(cases):
            q = p.replace(dither_amplitude=a, dither_width=w, cart_friction=case.friction)
            m, own = run_scenario(scenario, q, case.seed)
            k = i * len(cases) + j
            assert u[:, k].tolist() == own.column("u").tolist()
            assert mode[:, k].tolist() == own.column("mode").tolist()
            for name, values in metrics.items():
                assert values[i, j] == m[name], name
    assert len({m for m in mode.ravel()}) >= 2 or scenario == "hold"


def test_batch_with_the_mujoco_lqr_design():
    p = Params(lqr_design="mujoco")
    r = run_batch(p, [1.5], [20.0], [Case("hold", p.cart_friction, 0)], duration=2.0)
    m, _ = run_scenario("hold", get_scenario("hold").base_params(p), 0, duration=2.0)
    assert r["u_rms"][0, 0] == m["u_rms"] and r["theta_pp"][0, 0] == m["theta_pp"]


def test_threads_and_seeds_give_the_same_result():
    p = Params(x_noise=1e-4, theta_noise=1e-3)
    cases = [Case("hold", 1.0, 4), Case("hold", 1.4, 5)]
    a = run_batch(p, [1.0, 3.0], [5.0, 50.0], cases, duration=6.0, nthread=1)
    b = run_batch(p, [1.0, 3.0], [5.0, 50.0], cases, duration=6.0, nthread=2)
    for name in a:
        assert a[name].tolist() == b[name].tolist(), name
    c = run_batch(p, [1.0, 3.0], [5.0, 50.0], [Case("hold", 1.0, 6), cases[1]], duration=6.0)
    assert c["hunting_amplitude"][0, 0] != a["hunting_amplitude"][0, 0]
    assert c["hunting_amplitude"][0, 1] == a["hunting_amplitude"][0, 1]


def test_one_scenario_a_batch():
    with pytest.raises(ValueError, match="one scenario"):
        run_batch(Params(), [1.0], [1.0], [Case("hold", 1.0, 0), Case("kick", 1.0, 0)])
