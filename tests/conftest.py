"""Shared fixtures and the ``--rig-port`` option for tests that need the real rig."""

from __future__ import annotations

import fcntl
import os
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
    _set_up_first(items)
    if config.getoption("--rig-port"):
        return
    skip = pytest.mark.skip(reason="needs the real rig: pass --rig-port /dev/ttyUSB0")
    for item in items:
        if "rig" in item.keywords:
            item.add_marker(skip)


def _is_realtime(item: pytest.Item) -> bool:
    return any(m.args[:1] == (REALTIME,) for m in item.iter_markers("xdist_group"))


def _own_wide_fixtures(item: pytest.Item) -> list:
    """The FixtureDefs of ``item`` wider than a function (session, package, module, class)
    that the suite itself defines (not pytest's, as tmp_path_factory)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return []
    out = []
    for name in item.fixturenames:
        defs = info.name2fixturedefs.get(name)
        if defs and defs[-1].scope != "function" and defs[-1].baseid:
            out.append(defs[-1])
    return out


def _set_up_first(items: list[pytest.Item]) -> None:
    """The real-time tests that need a wide fixture of the suite's own (test_learn_cma's
    learnt policy: a search of 10-40 s) go first among the real-time tests, in their order.
    Their group runs on one worker, in this order, from the session's start: the fixture is
    set up there before the test takes the machine (runs_alone), while the other worker runs
    its tests, and the real-time tests then run back to back (pytest_runtest_teardown). Set
    up between two real-time tests, the fixture's search ran while the other worker began a
    test that could take a minute (a fit), and the next real-time test waited for it with one
    core idle."""
    realtime = [k for k, item in enumerate(items) if _is_realtime(item)]
    if not realtime:
        return
    first = [items[k] for k in realtime if _own_wide_fixtures(items[k])]
    if not first:
        return
    rest = [item for item in items if item not in first]
    at = rest.index(next(items[k] for k in realtime if items[k] not in first))
    items[:] = rest[:at] + first + rest[at:]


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
    if alone and _KEPT.get("locks"):  # the real-time test before this one kept the machine
        gate, work = _KEPT.pop("locks")
    else:
        gate, work = open(shared / "realtime.gate", "a"), open(shared / "realtime.work", "a")
        fcntl.flock(gate, fcntl.LOCK_EX)
        fcntl.flock(work, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        if not alone:
            fcntl.flock(gate, fcntl.LOCK_UN)
    try:
        yield shared / "realtime.work"
    finally:
        if fifo:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if alone and _KEPT.pop("next_is_realtime", False):
            _KEPT["locks"] = (gate, work)
        else:
            for lock in (work, gate):
                fcntl.flock(lock, fcntl.LOCK_UN)
                lock.close()


#: The locks of a real-time test whose next test on this worker is a real-time test whose
#: wider fixtures are all set up: it keeps them, so that the real-time tests run back to
#: back. Released between them, the other worker would start a test in the gap (a fit can
#: take a minute), and the next real-time test would wait for it with one core idle. (Not
#: when the next test still needs a module's or a session's fixture of the suite's own: it
#: would be set up with the machine held, the other worker idle.)
_KEPT: dict = {}


def _ready(item: pytest.Item, nextitem: pytest.Item) -> bool:
    """Whether ``nextitem`` needs no wide fixture of the suite's own to be set up: it is of
    ``item``'s module, or each of its wide fixtures is set up already."""
    if nextitem.module is item.module:
        return True
    return all(d.cached_result is not None for d in _own_wide_fixtures(nextitem))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None):
    """Before ``item``'s fixtures are torn down: is the next test a real-time one that can
    take the machine on from this one?"""
    _KEPT["next_is_realtime"] = (
        _is_realtime(item)
        and nextitem is not None
        and _is_realtime(nextitem)
        and _ready(item, nextitem)
    )
    yield


def _release_kept() -> None:
    for lock in reversed(_KEPT.pop("locks", ())):  # work, then gate
        fcntl.flock(lock, fcntl.LOCK_UN)
        lock.close()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item: pytest.Item):
    """Locks kept for a real-time test that did not take them (it was skipped before its
    fixtures) go before any other test starts."""
    if not _is_realtime(item):
        _release_kept()
    yield


def pytest_sessionfinish(session: pytest.Session) -> None:
    _release_kept()
