"""The regression runs: pytest runs the same checks as scripts/regress.py."""

from __future__ import annotations


from controller.params import Params
from tests.common import run_script
from twin import regress


def test_default_twin_has_no_regressions():
    results = regress.evaluate(Params(), workers=2)
    rows, regressions = regress.compare(results, regress.load_baselines())
    assert rows, "the committed baselines cover the scenarios"
    assert regressions == []


def test_regress_script_catches_sabotaged_friction():
    r = run_script("scripts/regress.py", "--set", "cart_friction=2.0", timeout=300)
    assert r.returncode == 1
    assert "REGRESSIONS" in r.stdout and "hold/0: hunting_amplitude" in r.stdout


def test_compare_metric_directions():
    assert regress.compare_metric("hunting_amplitude", 0.10, 0.07) == "worse"
    assert regress.compare_metric("hunting_amplitude", 0.04, 0.07) == "better"
    assert regress.compare_metric("hunting_amplitude", 0.08, 0.07) == "same"
    assert regress.compare_metric("caught_at", None, 5.0) == "worse"
    assert regress.compare_metric("fell", True, False) == "worse"
    assert regress.compare_metric("endstop_hits", 1, 0) == "worse"
