"""Shared fixtures and the ``--rig-port`` option for tests that need the real rig."""

from __future__ import annotations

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


@pytest.hookimpl(trylast=True)  # after the tmpdir plugin's, whose factory it uses
def pytest_configure(config: pytest.Config) -> None:
    """This worker's :class:`tests.yielding.Yielder`, from its start to its end whether or not
    it gets a test: while another worker's real-time test runs, this worker's processes run
    under SCHED_IDLE (tests/yielding.py)."""
    from tests.yielding import Yielder

    if not hasattr(config, "workerinput") and getattr(config.option, "numprocesses", None):
        return  # xdist's controller: its tree is every worker's, the real-time one's too
    config._cartpole_yielder = Yielder(_shared(config._tmp_path_factory), _worker()).start()


def pytest_unconfigure(config: pytest.Config) -> None:
    y = getattr(config, "_cartpole_yielder", None)
    if y is not None:
        y.stop()


@pytest.fixture(scope="session")
def yielder(pytestconfig):
    """This worker's :class:`tests.yielding.Yielder` (pytest_configure)."""
    return pytestconfig._cartpole_yielder


def _shared(tmp_path_factory) -> Path:
    """The session's temporary directory, shared by the workers (each worker's own
    basetemp is a folder of it)."""
    shared = Path(tmp_path_factory.getbasetemp())
    return shared.parent if os.environ.get("PYTEST_XDIST_WORKER") else shared


def _worker() -> str:
    return os.environ.get("PYTEST_XDIST_WORKER", "main")


@pytest.fixture(autouse=True)
def runs_alone(request: pytest.FixtureRequest, tmp_path_factory, yielder):
    """A real-time test runs with the other test worker yielded: every thread of that
    worker's processes under SCHED_IDLE (tests/yielding.py), so it runs only on CPU time the
    real-time test leaves. Only one real-time test runs at a time anyway (their xdist group,
    ``--dist loadgroup``). A ``quiet`` one also runs as a real-time client (SCHED_FIFO at
    the loop's priority, as hardware.py) where the machine allows it.

    Beside the other worker's tests at their normal priority, real-time tests failed 2 of 4
    fresh-CI runs (the emulator, under SCHED_FIFO, stalled 36-73 ms beyond its own CPU time
    with no freeze witnessed, and the PC missed 3 replies in a row: a wait on some helper at
    normal priority). They then held the other worker idle, which cost the suite about 150 s
    of one core. Yields the token of this real-time test (None for the others)."""
    from tests.yielding import announce, await_yield, withdraw

    if not _is_realtime(request.node):
        yield None
        return
    fifo = _needs_quiet(request.node) and _as_realtime_client()
    shared = _shared(tmp_path_factory)
    token = announce(shared, _worker())
    answers = None  # until the yield is answered: a test whose wait failed is not noted
    try:
        waited, answers = await_yield(shared, _worker(), token)
        since = time.monotonic()
        yield token
    finally:
        withdraw(shared, token)
        if answers is not None:
            _note_wait(shared, request.node, waited, time.monotonic() - since, answers)
        if fifo:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


#: Where runs_alone writes down, a line a real-time test, how long the other workers took to
#: yield the CPUs to it.
WAITS = "runs_alone.log"


def _note_wait(
    shared: Path, item: pytest.Item, waited: float, held: float, answers: list[str]
) -> None:
    """One line of :data:`WAITS`, as the test ends: worker, seconds waited, seconds the test
    then ran alone (its setup after runs_alone, its call and its teardown), how many other
    workers refused to yield, the test's node id; then a line for each refusal's reason."""
    refused = [a for a in answers if a != "idle"]
    with open(shared / WAITS, "a") as out:
        out.write(f"{_worker()} {waited:.4f} {held:.3f} {len(refused)} {item.nodeid}\n")
        out.writelines(f"# {item.nodeid}: the other worker {a}\n" for a in refused)


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    """How long the real-time tests waited for the other worker to yield, from :data:`WAITS`."""
    path = Path(config._tmp_path_factory.getbasetemp()) / WAITS
    if hasattr(config, "workerinput") or not path.exists():
        return
    waits, refusals = [], []
    for line in path.read_text().splitlines():
        if line.startswith("# "):
            refusals.append(line[2:])
            continue
        _, waited, held, refused, nodeid = line.split(" ", 4)
        waits.append((float(waited), float(held), int(refused), nodeid))
    if waits:
        longest = max(waits)
        yielded = sum(1 for *_, refused, _ in waits if not refused)
        terminalreporter.write_line(
            f"real-time tests: {len(waits)}, {yielded} with the other worker under SCHED_IDLE; "
            f"it yielded in {sum(w[0] for w in waits) / len(waits) * 1e3:.0f} ms on average "
            f"(longest {longest[0] * 1e3:.0f} ms: {longest[3]})"
        )
        # one at a time (their xdist group): no run of the suite is shorter than their sum
        terminalreporter.write_line(
            f"  they ran one at a time for {sum(w[1] for w in waits):.0f} s in all, after the "
            "yields: the least wall time of this suite on any number of cores"
        )
        if refusals:  # the real-time tests ran beside the other worker's at its priority
            terminalreporter.write_line(f"  not yielded, {len(refusals)}: {refusals[0]}")
