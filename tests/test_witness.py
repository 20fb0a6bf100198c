"""The real-time tests' excuses, attacked: only a freeze that an independent witness saw, in
the failing window and long enough, excuses a stop (tests/witness.py, tests/excuses.py,
tests/emulator_process.py). A stop that the project's own code causes (a slow emulator, a
slow PC loop) is never excused, whatever the emulator reports."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from hardware.emulator.faults import HANG_S
from tests.common import ROOT, run_script
from tests.emulator_process import EmulatorProcess, Excused, excuse_stop
from tests.witness import Witness

pytestmark = pytest.mark.xdist_group("realtime")


def _stop_and_continue(pids: list[int], seconds: float) -> None:
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    time.sleep(seconds)
    for pid in pids:
        os.kill(pid, signal.SIGCONT)


def test_the_witness_writes_down_a_freeze_of_its_process(tmp_path):
    with Witness(tmp_path / "w.log") as witness:
        assert len(witness.pids) == len(os.sched_getaffinity(0))  # one a CPU
        time.sleep(0.2)
        before = time.monotonic()
        _stop_and_continue(witness.pids[:1], 0.15)  # as if its CPU alone froze
        time.sleep(0.05)
        freezes = witness.freezes()
    long = [f for f in freezes if f.seconds >= 0.14]
    assert len(long) == 1 and long[0].overlaps(before, before + 0.16), freezes
    with pytest.raises(RuntimeError, match="not running"):
        witness.freezes()  # a stopped witness has seen nothing: an error, not an excuse


def test_a_process_of_the_run_that_keeps_a_cpu_busy_is_not_a_freeze(tmp_path):
    """A busy loop at the emulator's priority (SCHED_FIFO 60 where allowed), pinned to the
    first CPU for 0.3 s, beside the witnesses (above it): the witness on that CPU is not held
    up, so a run's own busy process can never be its excuse."""
    from controller.pacing import LOOP_PRIORITY
    from tests.excuses import WITNESS_PRIORITY

    assert WITNESS_PRIORITY > LOOP_PRIORITY + 10
    hog = (
        "import os, time\n"
        "os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})\n"
        "try:\n"
        f"    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({LOOP_PRIORITY + 10}))\n"
        "except OSError:\n"
        "    pass\n"
        "end = time.monotonic() + 0.3\n"
        "while time.monotonic() < end:\n"
        "    pass\n"
    )
    with Witness(tmp_path / "w.log", WITNESS_PRIORITY) as witness:
        time.sleep(0.1)
        subprocess.run([sys.executable, "-c", hog], check=True, timeout=30)
        freezes = witness.freezes()
    assert not [f for f in freezes if f.seconds >= 0.05], freezes


def test_a_stall_of_the_emulators_own_loop_is_not_excused():
    """The emulator's loop blocks past the watchdog (HANG_S, --faults hang=1): the PC gets no
    replies and stops safely. The emulator reports its stall (the old excuse), but the witness
    saw no freeze."""
    with EmulatorProcess("--init", "0,0,0.02,0", "--faults", "hang=1") as emu:
        r = run_script("scripts/hardware.py", "--port", emu.port, "--duration", "3", timeout=90)
        emu.settle()
    assert r.returncode == 1, r.stderr
    assert emu.events(f"^hang {HANG_S * 1e3:.0f} ms") and emu.events("^stalled"), emu.lines
    with pytest.raises(AssertionError, match="the witness saw no freeze"):
        excuse_stop(r, emu)


def test_a_stall_of_the_pcs_own_loop_is_not_excused():
    """hardware.py's loop blocks past the watchdog (--drill-stall-at 1): the MCU's watchdog
    stops the motor and the PC stops with WATCHDOG. Its own code did it: no excuse."""
    with EmulatorProcess("--init", "0,0,0.02,0") as emu:
        r = run_script(
            "scripts/hardware.py",
            "--port",
            emu.port,
            "--duration",
            "3",
            "--drill-stall-at",
            "1",
            timeout=90,
        )
        emu.settle()
    assert r.returncode == 1 and "WATCHDOG" in r.stderr, r.stderr
    assert emu.events("^fault WATCHDOG"), emu.lines
    with pytest.raises(AssertionError, match="the witness saw no freeze"):
        excuse_stop(r, emu)


def test_an_external_freeze_of_the_run_is_excused_with_the_witnessed_freeze(tmp_path):
    """From outside, the PC's process, the emulator and a witness of the test's own are
    stopped for 150 ms (SIGSTOP, as a frozen machine stops every process): the MCU's watchdog
    ends the run, and the stop is excused with the freeze the witness saw."""
    with Witness(tmp_path / "w.log") as witness:
        with EmulatorProcess("--init", "0,0,0.02,0", "--trace") as emu:
            proc = subprocess.Popen(
                [sys.executable, "scripts/hardware.py", "--port", emu.port, "--duration", "5"],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            deadline = time.monotonic() + 60
            while len(emu.applied_duties()) < 25 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert len(emu.applied_duties()) >= 25, emu.lines
            _stop_and_continue([proc.pid, emu.proc.pid, *witness.pids], 0.15)
            out, err = proc.communicate(timeout=60)
            emu.settle()
        r = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
        assert r.returncode == 1, err
        with pytest.raises(Excused, match=r"witnessed 1[45]\d ms freeze") as excused:
            excuse_stop(r, emu, witness)
    assert "WATCHDOG" in str(excused.value) or "no reply" in str(excused.value)


DEMO = """
import os
from pathlib import Path

from tests.emulator_process import Excused

RUNS = Path(os.environ["DEMO_RUNS"])


def test_excused_once():
    runs = int(RUNS.read_text()) + 1 if RUNS.exists() else 1
    RUNS.write_text(str(runs))
    if runs == 1:
        raise Excused("a demo freeze")


def test_excused_twice():
    raise Excused("a demo freeze again")
"""


@pytest.mark.parametrize("ci", [True, False], ids=["under-CI", "elsewhere"])
def test_an_excused_test_runs_once_more_and_a_second_excuse_fails_under_ci(tmp_path, ci):
    """tests/excuses.py in a session of its own (its own witness and excuse list): a test
    excused once runs again and passes; one excused twice fails under CI and is skipped
    elsewhere; the summary has a line for every excuse."""
    (tmp_path / "test_demo.py").write_text(DEMO)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("CARTPOLE_", "CI"))}
    env["DEMO_RUNS"] = str(tmp_path / "runs")
    if ci:
        env["CI"] = "true"
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-n0", "-p", "no:cacheprovider"]
        + ["-c", str(ROOT / "pyproject.toml"), "--rootdir", str(ROOT), str(tmp_path)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = r.stdout
    assert (tmp_path / "runs").read_text() == "2"  # the excused test ran once more
    assert "real-time excuses: 3" in out, out
    assert out.count("excused: ") == 3 and "a demo freeze again" in out
    if ci:
        assert r.returncode == 1 and "1 failed, 1 passed" in out, out
        assert "excused twice under CI" in out
    else:
        assert r.returncode == 0 and "1 passed, 1 skipped" in out, out
