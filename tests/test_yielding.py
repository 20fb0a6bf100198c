"""tests/yielding.py on a real process tree: a worker's yielder puts every thread of its tree
under SCHED_IDLE while another worker's real-time test runs, keeps it there (a child that
raises itself to SCHED_FIFO meanwhile too), and puts each thread's own policy back after."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.yielding import (
    REWALK_S,
    Yielder,
    announce,
    await_yield,
    policy_of,
    tree_threads,
    withdraw,
)

#: With the real-time tests, one at a time: while another worker's real-time test runs, the
#: session's own yielder of this worker would demote these trees too (they are its children).
pytestmark = pytest.mark.xdist_group("realtime")

#: A process with a second thread and a child process of its own, all asleep; it prints
#: its thread's id, its child's pid, then waits for a line to start one more thread.
TREE = textwrap.dedent(
    """
    import subprocess, sys, threading, time
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    ids = []
    t = threading.Thread(target=lambda: (ids.append(threading.get_native_id()), time.sleep(60)),
                         daemon=True)
    t.start()
    while not ids:
        time.sleep(0.01)
    print(ids[0], child.pid, flush=True)
    sys.stdin.readline()
    threading.Thread(target=lambda: (print(threading.get_native_id(), flush=True),
                     time.sleep(60)), daemon=True).start()
    sys.stdin.readline()
    child.kill()
    """
)


def _base(policy: int) -> int:
    return policy & ~getattr(os, "SCHED_RESET_ON_FORK", 0)


def _policies(root: int) -> dict[int, int]:
    out = {}
    for tid in tree_threads(root):
        got = policy_of(tid)
        if got is not None:
            out[tid] = _base(got[0])
    return out


def _until(check, seconds: float = 5.0) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if check():
            return True
        time.sleep(0.01)
    return check()


@pytest.fixture
def tree():
    proc = subprocess.Popen(
        [sys.executable, "-c", TREE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    thread, child = map(int, proc.stdout.readline().split())
    yield proc, thread, child
    proc.kill()
    proc.wait()
    with contextlib.suppress(ProcessLookupError):
        os.kill(child, signal.SIGKILL)


def test_a_yielder_demotes_its_tree_while_another_workers_real_time_test_runs(tmp_path, tree):
    proc, thread, child = tree
    os.sched_setscheduler(thread, os.SCHED_BATCH, os.sched_param(0))  # its own policy
    before = _policies(proc.pid)
    assert child in tree_threads(proc.pid) and thread in before
    assert os.SCHED_IDLE not in before.values()
    y = Yielder(tmp_path, "gw1", root=proc.pid).start()
    try:
        token = announce(tmp_path, "gw0")
        waited, answers = await_yield(tmp_path, "gw0", token)
        assert waited < 5.0 and answers == ["idle"]
        assert (tmp_path / "yielded.gw1").read_text() == f"{token}\nidle"
        assert set(_policies(proc.pid).values()) == {os.SCHED_IDLE}
        # a thread born meanwhile inherits it; a thread that raises itself is put back
        proc.stdin.write("\n")
        proc.stdin.flush()
        born = int(proc.stdout.readline())
        assert _base(os.sched_getscheduler(born)) == os.SCHED_IDLE
        os.sched_setscheduler(child, os.SCHED_FIFO, os.sched_param(1))
        assert _until(lambda: _base(os.sched_getscheduler(child)) == os.SCHED_IDLE, 20 * REWALK_S)
        withdraw(tmp_path, token)
        assert _until(lambda: y.token is None)
        after = _policies(proc.pid)
        assert after[thread] == os.SCHED_BATCH  # its own policy back
        assert after[born] == os.SCHED_OTHER  # born demoted: the normal one
        assert after[child] == os.SCHED_FIFO  # what it set itself meanwhile is its own
        assert os.SCHED_IDLE not in after.values()
        os.sched_setscheduler(child, os.SCHED_OTHER, os.sched_param(0))
    finally:
        y.stop()


def test_a_worker_does_not_yield_to_its_own_real_time_test(tmp_path, tree):
    proc, _, _ = tree
    y = Yielder(tmp_path, "gw0", root=proc.pid).start()
    try:
        token = announce(tmp_path, "gw0")
        assert await_yield(tmp_path, "gw0", token) < (1.0, [])  # no other worker to wait for
        time.sleep(10 * 0.01)
        assert os.SCHED_IDLE not in _policies(proc.pid).values() and y.token is None
        withdraw(tmp_path, token)
    finally:
        y.stop()


def test_a_yielder_that_does_not_answer_is_an_error_and_a_gone_one_is_not_waited_for(tmp_path):
    token = announce(tmp_path, "gw0")
    (tmp_path / "yielder.gw1").write_text(str(os.getpid()))  # alive, but no yielder answers
    with pytest.raises(RuntimeError, match="gw1 did not yield the CPUs.*held the GIL"):
        await_yield(tmp_path, "gw0", token, timeout=0.2)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (tmp_path / "yielder.gw1").write_text(str(gone.pid))  # a worker that has ended
    assert await_yield(tmp_path, "gw0", token, timeout=0.2)[0] < 0.2


def test_without_the_kernels_children_files_the_tree_comes_from_a_scan_of_every_process(
    tree, monkeypatch
):
    import tests.yielding as yielding

    proc, thread, child = tree
    direct = sorted(tree_threads(proc.pid))
    monkeypatch.setattr(yielding, "_children_of", lambda pid: None)
    assert sorted(tree_threads(proc.pid)) == direct
    assert thread in direct and child in direct


def test_a_thread_of_its_own_policy_gets_it_back_even_if_it_changed_it_while_demoted(
    tmp_path, tree
):
    """Already under SCHED_IDLE before: left so. FIFO before, then (while demoted) back to
    SCHED_OTHER of its own: SCHED_OTHER after, not the FIFO it had dropped."""
    proc, thread, child = tree
    os.sched_setscheduler(thread, os.SCHED_IDLE, os.sched_param(0))
    os.sched_setscheduler(child, os.SCHED_FIFO, os.sched_param(5))
    y = Yielder(tmp_path, "gw1", root=proc.pid).start()
    try:
        token = announce(tmp_path, "gw0")
        await_yield(tmp_path, "gw0", token)
        assert _base(os.sched_getscheduler(child)) == os.SCHED_IDLE
        os.sched_setscheduler(child, os.SCHED_OTHER, os.sched_param(0))  # its own doing
        assert _until(lambda: _base(os.sched_getscheduler(child)) == os.SCHED_IDLE, 20 * REWALK_S)
        withdraw(tmp_path, token)
        assert _until(lambda: y.token is None)
        after = _policies(proc.pid)
        assert after[thread] == os.SCHED_IDLE and after[child] == os.SCHED_OTHER
        assert after[proc.pid] == os.SCHED_OTHER
    finally:
        y.stop()


def test_a_real_time_test_whose_process_died_is_over_and_the_tree_gets_its_policies_back(
    tmp_path, tree
):
    proc, _, _ = tree
    y = Yielder(tmp_path, "gw1", root=proc.pid).start()
    try:
        rt = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        (tmp_path / "realtime.running").write_text(f"gw0 {rt.pid} 1")  # as announce() writes
        assert _until(lambda: set(_policies(proc.pid).values()) == {os.SCHED_IDLE})
        rt.kill()
        rt.wait()  # it never withdrew: its token stays behind
        assert _until(lambda: y.token is None)
        assert os.SCHED_IDLE not in _policies(proc.pid).values()
        time.sleep(5 * REWALK_S)
        assert os.SCHED_IDLE not in _policies(proc.pid).values()  # and is not demoted again
    finally:
        y.stop()


def test_where_the_os_would_not_let_a_thread_back_out_of_sched_idle_nothing_is_demoted(
    tmp_path, tree, monkeypatch
):
    """The answer says why, and the worker keeps its priority (it would stay idle for the
    session). Whether this process may: as root it may; as nobody (no CAP_SYS_NICE, an
    RLIMIT_NICE of 0) it may not."""
    import resource

    import tests.yielding as yielding

    if os.geteuid() == 0:
        assert yielding.can_yield() is None
        # imported first: a fresh clone's folder may be closed to nobody
        nobody = subprocess.run(
            [sys.executable, "-c", "import os; from tests.yielding import can_yield; "
             "os.setuid(65534); print(can_yield())"],
            capture_output=True, text=True, cwd=Path(__file__).parent.parent,
        )  # fmt: skip
        assert nobody.returncode == 0, nobody.stderr
        assert "CAP_SYS_NICE" in nobody.stdout, nobody.stdout + nobody.stderr
    else:
        able = resource.getrlimit(resource.RLIMIT_NICE)[0] >= 20
        assert (yielding.can_yield() is None) == able
    proc, _, _ = tree
    monkeypatch.setattr(yielding, "can_yield", lambda: "Operation not permitted (no cap)")
    y = Yielder(tmp_path, "gw1", root=proc.pid).start()
    try:
        token = announce(tmp_path, "gw0")
        _, answers = await_yield(tmp_path, "gw0", token)
        assert answers == ["refused: Operation not permitted (no cap)"]
        assert os.SCHED_IDLE not in _policies(proc.pid).values()
        withdraw(tmp_path, token)
    finally:
        y.stop()


def test_a_stopped_yielder_is_not_waited_for(tmp_path, tree):
    proc, _, _ = tree
    y = Yielder(tmp_path, "gw1", root=proc.pid).start()
    y.stop()
    token = announce(tmp_path, "gw0")
    assert await_yield(tmp_path, "gw0", token, timeout=0.5) < (0.5, [])
    withdraw(tmp_path, token)
