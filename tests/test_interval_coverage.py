"""scripts/interval_coverage.py: seeded sessions on an emulated rig whose parameters it knows,
fitted as identify.py fits them, and how often each interval held the truth."""

from __future__ import annotations

import re

from tests.common import run_script


def test_a_seed_of_a_hidden_rig_is_fitted_and_scored_against_its_own_truth():
    """One seed of three 6 s logs, on the slow MCU with F_c set to 1.3 N (the fit starts from
    the defaults' 0.95 and is not told): every value within 3 % of the rig's own truth (1.3,
    not the slow MCU's 1.1: 18 % off that), and the summary counts it."""
    r = run_script(
        "scripts/interval_coverage.py",
        "--seeds",
        "1",
        "--logs",
        "three",
        "--set",
        "cart_friction=1.3",
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    line = next(s for s in r.stdout.splitlines() if s.startswith("seed 0 (chirp first): "))
    errors = dict(re.findall(r"(\w+) ([+-]\d+\.\d+)±\d+\.\d+%", line))
    assert set(errors) == {
        "motor_gain",
        "motor_damping",
        "cart_friction",
        "stribeck_friction",
        "stribeck_velocity",
        "latency",
    }
    for name, err in errors.items():
        if name != "latency":  # a grid step of 1 ms is 10 % of it: its interval is checked
            assert abs(float(err)) <= 3.0, line
    assert re.search(r"^latency +1 of 1 ", r.stdout, re.M), r.stdout
    assert "every value within 3 %: 1 of 1 seeds" in r.stdout


def test_a_latency_for_the_emulator_is_refused_with_what_sets_the_delay():
    r = run_script("scripts/interval_coverage.py", "--set", "latency=0.01", timeout=120)
    assert r.returncode == 1 and "give --delay" in r.stderr and "Traceback" not in r.stderr
