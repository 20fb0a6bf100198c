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
    whose next test is a real-time one hands both locks on to it (``_KEPT``, ``_hands_on``).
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


#: The locks of a real-time test whose next test on this worker is a real-time one too: it
#: keeps them, so the real-time tests run back to back. Released between them, the other
#: worker would start a test in the gap (a fit can take a minute), and the next real-time test
#: would wait for it with one core idle: 53 s in one full run at four module boundaries, where
#: handed on they wait 0 s (the fifth, to learn_cma's, is released for its learnt policy).
_KEPT: dict = {}


def _broader(item: pytest.Item) -> list:
    """The fixtures of ``item`` of a scope broader than the test's (the last definition of
    each name, the one the test gets)."""
    defs = item._fixtureinfo.name2fixturedefs
    return [defs[n][-1] for n in item._fixtureinfo.names_closure if defs.get(n)
            and defs[n][-1].scope != "function"]  # fmt: skip


def _hands_on(item: pytest.Item, nextitem: pytest.Item | None) -> bool:
    """Does real-time ``item`` hand the machine on to ``nextitem``: a real-time test whose
    fixtures of broader scope are all set up already, and none of ``item``'s is torn down
    in between? Across modules too. A fixture to set up or tear down (learn_cma's learnt
    policy: 86 s) runs with the machine free, as between any two tests."""
    if nextitem is None or not (_is_realtime(item) and _is_realtime(nextitem)):
        return False
    after = _broader(nextitem)
    gone = [d for d in _broader(item) if d.scope != "session" and d not in after]
    return not gone and all(d.cached_result is not None for d in after)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None):
    """Around ``item``'s teardown: runs_alone keeps the locks if ``item`` hands the machine on
    to the next test; otherwise locks kept for ``item`` that it never took (skipped before
    runs_alone was set up) are released once the teardown is done."""
    _KEPT["next_is_realtime"] = hands_on = _hands_on(item, nextitem)
    yield
    _KEPT.pop("next_is_realtime", None)
    if not hands_on and "locks" in _KEPT:
        for lock in reversed(_KEPT.pop("locks")):
            fcntl.flock(lock, fcntl.LOCK_UN)
            lock.close()
