"""scripts/interval_coverage.py: seeded sessions on an emulated rig whose parameters it knows,
fitted as identify.py fits them, and how often each interval held the truth."""

from __future__ import annotations

import re

from tests.common import run_script
from tests.test_interrupts import _interrupt_when, _one_line


def test_a_seed_of_a_hidden_rig_is_scored_against_its_own_truth_and_kept_at_ctrl_c(tmp_path):
    """Three 6 s logs a seed, on the slow MCU with F_c set to 1.3 N (the fit starts from the
    defaults' 0.95 and is not told), interrupted by Ctrl-C as its second seed runs (once the
    first seed's line is out): every value of the first within 3 % of the rig's own truth
    (1.3, not the slow MCU's 1.1), the summary of the seed that finished, one line of what
    finished, exit 130."""
    code, out, err = _interrupt_when(
        [
            "scripts/interval_coverage.py",
            "--seeds",
            "2",
            "--logs",
            "three",
            "--set",
            "cart_friction=1.3",
        ],
        lambda seen: "seed 0 (chirp first): " in seen,
        tmp_path,
    )
    assert "1 of 2 seeds finished" in _one_line(code, err)
    line = next(s for s in out.splitlines() if s.startswith("seed 0 (chirp first): "))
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
    assert "seed 1 (" not in out
    assert re.search(r"^latency +1 of 1 ", out, re.M), out
    assert "every value within 3 %: 1 of 1 seeds" in out


def test_a_latency_for_the_emulator_is_refused_with_what_sets_the_delay():
    r = run_script("scripts/interval_coverage.py", "--set", "latency=0.01", timeout=120)
    assert r.returncode == 1 and "give --delay" in r.stderr and "Traceback" not in r.stderr
