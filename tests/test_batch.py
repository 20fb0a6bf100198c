"""The batched pipeline: the vectorised controller gives the scalar volts, and a batched run
agrees with the scalar twin run of the same scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.batch import MODE_CODES, BatchEstimator, BatchSupervisor
from controller.estimator import Estimator, Observation
from controller.params import Params
from controller.rig import Reading
from controller.supervisor import Supervisor
from twin.batch import Case, run_batch
from twin.scenarios import run_scenario


@pytest.mark.parametrize("overrides", [
    {}, {"compensation": "feedforward"}, {"swingup_law": "paper"},
    {"brake_decel": 1e6, "dither_amplitude": 0.0}, {"fallback": "off"},
])
def test_batched_controller_gives_the_scalar_volts(overrides):
    p = Params(**overrides)
    rng = np.random.default_rng(1)
    n = 4000
    x = rng.uniform(-0.48, 0.48, n)
    x_dot = rng.choice([0.0, 1.0], n) * rng.normal(0, 1.0, n)        # many exact zeros
    theta = rng.uniform(-math.pi, math.pi, n) * rng.choice([0.1, 1.0], n)
    theta_dot = rng.normal(0, 3.0, n) * rng.choice([0.0, 1.0], n, p=[0.1, 0.9])
    amp = rng.uniform(0, 5, n)
    width = rng.uniform(0, 100, n)
    u_batch, modes = BatchSupervisor(p, amp, width)(x, x_dot, theta, theta_dot)
    for i in range(n):
        sup = Supervisor(p.replace(dither_amplitude=float(amp[i]), dither_width=float(width[i])))
        u, mode = sup(Observation(0.0, x[i], x_dot[i], theta[i], theta_dot[i]))
        assert u_batch[i] == pytest.approx(u, rel=1e-12, abs=1e-12), (i, mode)
        assert modes[i] == MODE_CODES[mode]
    assert set(modes) == ({0, 2, 3} if p.fallback == "off" else {0, 1, 2})


def test_batched_estimator_matches_the_scalar_one():
    p = Params()
    rng = np.random.default_rng(2)
    counts = rng.integers(-4000, 4000, size=(5, 2, 30))
    batch = BatchEstimator(p, 30)
    scalars = [Estimator(p) for _ in range(30)]
    for k in range(5):
        got = batch.update(counts[k, 0].astype(float), counts[k, 1].astype(float))
        for i, est in enumerate(scalars):
            obs = est.update(Reading(int(counts[k, 0, i]), int(counts[k, 1, i]), k * 20_000))
            assert [g[i] for g in got] == pytest.approx(
                [obs.x, obs.x_dot, obs.theta, obs.theta_dot], abs=1e-12)


@pytest.mark.parametrize("scenario", ["hold", "kick"])
def test_batched_run_agrees_with_the_scalar_twin(scenario):
    p = Params()
    m, _ = run_scenario(scenario, p, seed=0)
    r = run_batch(p, [1.5, 1.5], [20.0, 20.0], [Case(scenario, p.cart_friction, 0)])
    assert r.hunting_amplitude[0, 0] == pytest.approx(m["hunting_amplitude"], rel=0.03)
    assert r.theta_pp[0, 0] == pytest.approx(m["theta_pp"], rel=0.1)
    assert r.u_rms[0, 0] == pytest.approx(m["u_rms"], rel=0.02)
    assert r.fell[0, 0] == m["fell"] and r.endstop_hits[0, 0] == m["endstop_hits"]
    assert r.hunting_amplitude[1, 0] == r.hunting_amplitude[0, 0]


def test_threads_and_seeds_give_the_same_result():
    p = Params(x_noise=1e-4, theta_noise=1e-3)
    cases = [Case("hold", 1.0, 4), Case("hold", 1.4, 5)]
    a = run_batch(p, [1.0, 3.0], [5.0, 50.0], cases, duration=6.0, nthread=1)
    b = run_batch(p, [1.0, 3.0], [5.0, 50.0], cases, duration=6.0, nthread=2)
    np.testing.assert_array_equal(a.hunting_amplitude, b.hunting_amplitude)
    c = run_batch(p, [1.0, 3.0], [5.0, 50.0], [Case("hold", 1.0, 6), cases[1]], duration=6.0)
    assert c.hunting_amplitude[0, 0] != a.hunting_amplitude[0, 0]


def test_one_scenario_a_batch():
    with pytest.raises(ValueError, match="one scenario"):
        run_batch(Params(), [1.0], [1.0], [Case("hold", 1.0, 0), Case("kick", 1.0, 0)])
