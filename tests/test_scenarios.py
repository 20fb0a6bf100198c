"""The paper's experiments in the calibrated twin (issue #3's bars), and the paper's own
swing-up law for comparison."""

from __future__ import annotations

import pytest

from controller.params import Params
from tests.common import PAPER_K
from twin.scenarios import run_scenario

P = Params()


@pytest.fixture(scope="module")
def default_runs():
    return {
        name: run_scenario(name, P, seed=0)[0] for name in ("swingup", "hold", "release", "kick")
    }


def test_swingup_is_caught_within_20_s_without_touching_the_stops(default_runs):
    m = default_runs["swingup"]
    assert m["caught_at"] is not None and m["caught_at"] <= 20.0
    assert not m["fell"] and m["endstop_hits"] == 0
    assert m["theta_late_max"] < 0.05


def test_release_settles_into_the_steady_regime(default_runs):
    m = default_runs["release"]
    assert m["theta_late_max"] < 0.035 and not m["fell"] and m["endstop_hits"] == 0


def test_kick_hands_over_to_swingup_and_back(
    default_runs,
):
    m = default_runs["kick"]
    assert m["mode_switches"] >= 2
    assert not m["fell"] and m["theta_late_max"] < 0.05 and m["endstop_hits"] == 0


def test_kick_log_goes_lqr_swingup_lqr():
    _, log = run_scenario("kick", P, seed=0)
    modes = [
        m for i, m in enumerate(log.column("mode")) if i == 0 or m != log.column("mode")[i - 1]
    ]
    assert modes[0] == "lqr" and "swingup" in modes and modes[-1] == "lqr"


def test_calibration_hold_hunts_like_the_papers_rig(default_runs):
    """Paper Fig. 7: with eq. (13) the cart still hunts about 10 cm around 0, upright.
    If this fails, the friction model or its calibration changed and the twin no longer
    matches the paper: recalibrate with scripts/calibrate_friction.py."""
    m = default_runs["hold"]
    assert 0.07 <= m["hunting_amplitude"] <= 0.13, (
        f"hold hunts {m['hunting_amplitude']:.3f} m; the paper's rig hunts ~0.1 m. The twin "
        "no longer matches the paper - recalibrate cart_friction"
    )
    assert not m["fell"] and m["theta_late_max"] < 0.05


@pytest.mark.parametrize("change", [{"cart_friction": 1.5}, {"cart_friction": 0.9}])
def test_calibration_breaks_when_the_friction_model_changes(change):
    """Another friction level takes hold out of the paper's band, so the calibration test
    above does catch a change of the friction model."""
    m, _ = run_scenario("hold", P.replace(**change), seed=0)
    assert not 0.07 <= m["hunting_amplitude"] <= 0.13


def test_gains_in_use_are_eq12(default_runs):
    for m in default_runs.values():
        assert m["lqr_gains"] == pytest.approx(list(PAPER_K), rel=2e-4)


def test_supervisor_never_hits_an_end_stop_over_seeds():
    for name in ("swingup", "kick"):
        for seed in (3, 4):
            m, _ = run_scenario(name, P, seed=seed)
            assert m["endstop_hits"] == 0, (name, seed)
            assert not m["fell"], (name, seed)


def test_the_papers_unmodified_swingup_stays_selectable():
    """Eq. (14) as published (K' = 9, 24 V) is selectable; in the calibrated twin it cannot
    beat the rack's dry friction near the top and does not swing up (docs/swingup.md)."""
    m, log = run_scenario("swingup", P.replace(swingup_law="paper"), seed=0)
    assert "swingup" in set(log.column("mode"))
    assert m["caught_at"] is None
    m0, _ = run_scenario("swingup", P.replace(swingup_law="paper", cart_friction=0.0), seed=0)
    assert m0["caught_at"] is not None and m0["caught_at"] <= 20.0  # friction-free, it does


@pytest.mark.parametrize("design", ["mujoco", "discrete"])
def test_other_lqr_designs_hold_the_pendulum(design):
    m, _ = run_scenario("release", P.replace(lqr_design=design), seed=0)
    assert not m["fell"] and m["theta_late_max"] < 0.05
