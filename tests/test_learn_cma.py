"""The worked example that learns (scripts/learn_cma.py): CMA-ES finds a balancing linear
policy from K = 0 on the vector environment; the policy then holds the rod for the whole
60 s hold on the twin (sim.py --policy) and on the emulator over a pty (hardware.py
--policy), unchanged."""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

import pytest

from tests.common import run_script
from tests.emulator_process import EmulatorProcess, excuse_miss, excuse_stop


@pytest.fixture(scope="session")
def learnt(tmp_path_factory):
    """The policy learn_cma.py learns, once a session: the first test that asks learns it
    and the other waits for it, on a file lock in the session's temporary directory. Session
    scope sets it up before the test's own fixtures: a real-time test that asks first learns
    it before the other worker yields the CPUs to it (tests/conftest.py::runs_alone), not
    while the other worker runs under SCHED_IDLE."""
    shared = Path(tmp_path_factory.getbasetemp())
    if os.environ.get("PYTEST_XDIST_WORKER"):  # each worker's is a folder of the session's
        shared = shared.parent
    out = shared / "learnt_policy.py"
    with open(shared / "learnt_policy.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not out.is_file():
            part = shared / "learnt_policy.part.py"
            r = run_script("scripts/learn_cma.py", "--out", str(part), "--seed", "0", timeout=600)
            assert r.returncode == 0, r.stdout + r.stderr  # it reached the target in budget
            assert "generation" in r.stdout and part.is_file()
            part.rename(out)
    return out


def test_the_learnt_policy_holds_the_rod_for_60_s_on_the_twin(learnt):
    r = run_script(
        "scripts/sim.py",
        "--scenario",
        "hold",
        "--policy",
        f"{learnt}:policy",
        "--no-plot",
        "--json",
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert m["duration"] == pytest.approx(60.0)
    assert abs(m["theta_final"]) < 0.05 and m["true_theta_late_max"] < 0.05
    assert m["true_endstop_hits"] == 0


@pytest.mark.xdist_group("realtime")
def test_the_learnt_policy_runs_unchanged_on_the_emulator(learnt, tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess("--init", "0,0,0.02,0") as emu:
        r = run_script(
            "scripts/hardware.py",
            "--port",
            emu.port,
            "--policy",
            f"{learnt}:policy",
            "--duration",
            "6",
            "--log",
            str(log),
            "--json",
            timeout=120,
        )
        emu.settle()
    if r.returncode != 0:
        excuse_stop(r, emu)
    m = json.loads(r.stdout.strip().splitlines()[-1])
    held = m["theta_late_max"] < 0.05 and m["endstop_hits"] == 0  # the last 5 s
    if not held:  # a freeze holds the last command for tens of ms
        excuse_miss(emu, f"theta_late_max {m['theta_late_max']:.3f}")
    assert held, m
