"""The real-time tests' excuses, a pytest plugin (pyproject.toml loads it with ``-p``).

- Before the first test, the process that runs the session starts the freeze witnesses
  (tests/witness.py, one a CPU) above the run's priority; the test workers inherit
  where they write.
- A test that raises :class:`tests.emulator_process.Excused` (a failure that a witnessed
  freeze explains) runs once more. A second excuse fails it under CI (``CI`` set) and skips it
  elsewhere.
- The session ends with one line for every excuse, with its witnessed freeze.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from controller.pacing import LOOP_PRIORITY
from tests.emulator_process import Excused
from tests.witness import Witness

#: The witnesses' SCHED_FIFO priority: above every process of a run (the PC loop at
#: LOOP_PRIORITY, the emulator 10 above it), so nothing a run does (a busy emulator on the
#: witness's CPU) can starve a witness; a freeze it sees stopped the run's processes on that
#: CPU as well. At the run's own priority, a witness pinned to a CPU that the emulator kept
#: busy would "see" the emulator's own slowness, and the system under test would excuse
#: itself again.
WITNESS_PRIORITY = LOOP_PRIORITY + 20


def pytest_configure(config: pytest.Config) -> None:
    """The session's freeze witnesses (tests/witness.py, one a CPU), started once by the
    process that runs the session (the workers inherit where they write)."""
    if hasattr(config, "workerinput") or os.environ.get("CARTPOLE_WITNESS_PID"):
        return
    folder = Path(tempfile.mkdtemp(prefix="cartpole-witness-"))
    witness = Witness(folder / "freezes.log", WITNESS_PRIORITY).start()
    config._cartpole_witness = witness
    os.environ["CARTPOLE_WITNESS_LOG"] = str(witness.log)
    os.environ["CARTPOLE_WITNESS_PID"] = ",".join(map(str, witness.pids))
    os.environ["CARTPOLE_EXCUSES"] = str(folder / "excuses.log")


def pytest_unconfigure(config: pytest.Config) -> None:
    witness = getattr(config, "_cartpole_witness", None)
    if witness is not None:
        witness.stop()


def _note_excuse(item: pytest.Item, excuse: Excused, verdict: str) -> None:
    with open(os.environ["CARTPOLE_EXCUSES"], "a") as out:
        out.write(f"{item.nodeid} | {verdict} | {excuse}\n")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item: pytest.Item):
    """A real-time test whose failure the witness excused (tests/emulator_process.Excused)
    runs once more; a second excuse fails it under CI (CI set) and skips it elsewhere."""
    outcome = yield
    excinfo = outcome.excinfo
    if not excinfo or not isinstance(excinfo[1], Excused):
        return
    _note_excuse(item, excinfo[1], "excused, run again")
    try:
        item.runtest()
    except Excused as again:
        if os.environ.get("CI"):
            _note_excuse(item, again, "excused twice: FAILED (CI)")
            outcome.force_exception(
                pytest.fail.Exception(f"excused twice under CI: {excinfo[1]}; then {again}")
            )
        else:
            _note_excuse(item, again, "excused twice: skipped")
            outcome.force_exception(pytest.skip.Exception(f"excused twice: {again}"))
    except BaseException as exc:  # the second run's own verdict
        outcome.force_exception(exc)
    else:
        outcome.force_result(None)


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    """One line for every excuse of the session, with the witnessed freeze."""
    path = os.environ.get("CARTPOLE_EXCUSES")
    lines = Path(path).read_text().splitlines() if path and Path(path).exists() else []
    terminalreporter.write_line(
        f"real-time excuses: {len(lines)}" + ("" if lines else " (no test was excused)")
    )
    for line in lines:
        terminalreporter.write_line(f"  excused: {line}")
