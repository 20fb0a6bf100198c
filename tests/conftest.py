"""Shared fixtures and the ``--rig-port`` option for tests that need the real rig."""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

import pytest

#: The xdist group of the real-time end-to-end tests (tests/test_hardware_realtime.py, ...).
REALTIME = "realtime"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--rig-port",
        default=None,
        help="serial port of a real rig; tests marked 'rig' run only with it",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:  # one port, one test at a time: all on one test worker
        if "rig" in item.keywords:
            item.add_marker(pytest.mark.xdist_group("rig"))
    if config.getoption("--rig-port"):
        return
    skip = pytest.mark.skip(reason="needs the real rig: pass --rig-port /dev/ttyUSB0")
    for item in items:
        if "rig" in item.keywords:
            item.add_marker(skip)


def _is_realtime(item: pytest.Item) -> bool:
    return any(m.args[:1] == (REALTIME,) for m in item.iter_markers("xdist_group"))


def _needs_quiet(item: pytest.Item) -> bool:
    """A real-time test whose timing-critical end runs in the test's own process (a client of
    the test's own, the Gymnasium env): it also runs as a real-time client (SCHED_FIFO)."""
    return _is_realtime(item) and item.get_closest_marker("quiet") is not None


def _as_realtime_client() -> bool:
    """This thread under SCHED_FIFO at the control loop's priority, as hardware.py's loop
    runs: True where the machine allows it."""
    from controller.pacing import LOOP_PRIORITY

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(LOOP_PRIORITY))
    except OSError:
        return False
    return True


@pytest.fixture(autouse=True)
def runs_alone(request: pytest.FixtureRequest, tmp_path_factory):
    """A real-time test runs with the other test worker idle (one at a time, in their xdist
    group); the others run side by side. A ``quiet`` one also runs as a real-time client
    (SCHED_FIFO at the loop's priority, as hardware.py) where the machine allows it.

    Real-time tests beside the other worker's tests failed 2 of 4 fresh-CI runs: the
    emulator, under SCHED_FIFO, stalled 36-73 ms beyond its own CPU time with no freeze
    witnessed, and the PC missed 3 replies in a row.

    The two workers share a reader-writer lock made of two ``flock`` files in the session's
    temporary directory: every test holds ``work`` shared, a real-time test holds it alone.
    A real-time test first takes ``gate`` and keeps it while it waits and runs, so that the
    other worker, which passes through ``gate`` before each test, cannot keep it waiting. Only
    one test of the group runs at a time anyway (``--dist loadgroup``). A real-time test
    whose next test is a real-time one of its module hands both locks on to it (``_KEPT``).
    Yields the path of ``work``."""
    shared = Path(tmp_path_factory.getbasetemp())
    if hasattr(request.config, "workerinput"):  # each worker's is a folder of the session's
        shared = shared.parent
    fifo = _needs_quiet(request.node) and _as_realtime_client()
    alone = _is_realtime(request.node)
    asked = time.time()
    handed = alone and bool(_KEPT.get("locks"))
    if handed:  # the real-time test before this one kept the machine
        gate, work = _KEPT.pop("locks")
    else:
        gate, work = open(shared / "realtime.gate", "a"), open(shared / "realtime.work", "a")
        fcntl.flock(gate, fcntl.LOCK_EX)
        fcntl.flock(work, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        if not alone:
            fcntl.flock(gate, fcntl.LOCK_UN)
    held = time.time()
    try:
        yield shared / "realtime.work"
    finally:
        _note_wait(shared, request.node, alone, handed, asked, held)
        if fifo:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if alone and _KEPT.pop("next_is_realtime", False):
            _KEPT["locks"] = (gate, work)
        else:
            for lock in (work, gate):
                fcntl.flock(lock, fcntl.LOCK_UN)
                lock.close()


#: Where runs_alone writes down, a line a test, how long each test waited for the locks.
WAITS = "runs_alone.log"


def _note_wait(shared: Path, item: pytest.Item, alone: bool, handed: bool, asked, held) -> None:
    """One line of :data:`WAITS`: worker, real-time, handed the locks, asked and held (Unix
    seconds), the test's node id."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(shared / WAITS, "a") as out:
        out.write(f"{worker} {int(alone)} {int(handed)} {asked:.3f} {held:.3f} {item.nodeid}\n")


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    """How long the real-time tests waited for the machine (the other worker's test ran on,
    with this worker idle), from :data:`WAITS`."""
    path = Path(config._tmp_path_factory.getbasetemp()) / WAITS
    if hasattr(config, "workerinput") or not path.exists():
        return
    waits = []
    for line in path.read_text().splitlines():
        _, alone, handed, asked, held, nodeid = line.split(" ", 5)
        if alone == "1":
            waits.append((float(held) - float(asked), handed == "1", nodeid))
    if waits:
        longest = max(waits)
        terminalreporter.write_line(
            f"real-time tests: {len(waits)}, {sum(h for _, h, _ in waits)} handed the machine, "
            f"waited {sum(w for w, _, _ in waits):.1f} s for it in all "
            f"(longest {longest[0]:.1f} s: {longest[2]})"
        )


#: The locks of a real-time test whose next test on this worker is a real-time test of the
#: same module: it keeps them, so the module's run back to back. Released between them, the
#: other worker would start a test in the gap (a fit can take a minute), and the next
#: real-time test would wait for it with one core idle. (Not across modules: a module's or a
#: session's fixture set up for the next test would then run with the machine held.)
_KEPT: dict = {}


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None):
    """Before ``item``'s fixtures are torn down: is the next test a real-time one of its
    module?"""
    _KEPT["next_is_realtime"] = (
        _is_realtime(item)
        and nextitem is not None
        and _is_realtime(nextitem)
        and nextitem.module is item.module
    )
    yield
