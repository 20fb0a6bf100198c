"""The command-line entry points, run as a user would run them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def sh(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_sim_open_loop_json_and_log(tmp_path):
    log = tmp_path / "free.csv"
    r = sh("scripts/sim.py", "--scenario", "free", "--init", "0,0,2.6,0", "--duration", "2",
           "--set", "cart_friction=0", "--log", str(log), "--json")
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout.strip().splitlines()[-1])
    assert {"max_abs_x", "endstop_hits", "theta_final"} <= set(metrics)
    assert metrics["endstop_hits"] == 0 and 0 < metrics["max_abs_x"] < 0.05
    assert len(log.read_text().splitlines()) == 1 + 100


@pytest.mark.parametrize("args, words", [
    (["--set", "cart_mass=-1"], ["cart_mass", "-1", "out of range"]),
    (["--set", "bogus=1"], ["unknown parameter", "bogus"]),
    (["--set", "control_rate=33"], ["whole number of physics steps"]),
    (["--init", "0,0,zz,0"], ["--init", "four finite numbers"]),
    (["--params", "/nonexistent.toml"], ["does not exist"]),
])
def test_sim_bad_input_is_one_clear_line(args, words, tmp_path):
    log = tmp_path / "never.csv"
    r = sh("scripts/sim.py", "--scenario", "free", "--log", str(log), *args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("error:")
    for word in words:
        assert word in r.stderr
    assert not log.exists(), "a run with bad input must not start"
