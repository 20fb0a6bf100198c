"""The other test worker yields the CPUs to a real-time test (tests/conftest.py::runs_alone).

While a real-time test runs on one xdist worker, every thread of the other worker's process
and of its children is under SCHED_IDLE: it runs only on CPU time that nothing else wants.
The real-time test's processes (the PC loop and the emulator under SCHED_FIFO, and their
helpers and the test's own process at normal priority) preempt it at once, so the real-time
test sees an idle machine, and the other worker's fits go on with what is left, where they
used to wait with a core idle for the whole real-time block (about 150 s of a full run).

The protocol, on files in the session's temporary directory:

- each worker's :class:`Yielder` (a thread) writes ``yielder.<worker>`` with its pid;
- a real-time test writes ``realtime.running`` with a fresh token (:func:`announce`);
- each other live worker's yielder demotes its process tree, then writes the token to
  ``yielded.<worker>``; the real-time test waits for every live one (:func:`await_yield`);
- the real-time test removes ``realtime.running`` when it ends (:func:`withdraw`), and the
  yielders put back each thread's own policy.

While demoted, a yielder walks its tree again every :data:`REWALK_S`, so a child that
raised itself to SCHED_FIFO meanwhile (an emulator a test starts) is demoted too, and gets the
policy it set itself back after. Threads and children started meanwhile inherit SCHED_IDLE
and are put back to SCHED_OTHER. A real-time test whose process has died is over. Where the
OS would not let a thread back out of SCHED_IDLE (no CAP_SYS_NICE), nothing is demoted, and
the session's summary says so.

Not covered: a process that leaves the tree (a double fork to a daemon) before a demotion is
not demoted, and one that does so while demoted stays so; a thread id reused within one
real-time test gets the policy saved for the thread that had it.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path

#: How often (s) a yielder looks for a real-time test's file.
POLL_S = 0.02
#: How often (s) a demoted yielder walks its tree again (new children, a child gone FIFO).
REWALK_S = 0.05
#: How long (s) a real-time test waits for the other workers to yield before it fails.
YIELD_TIMEOUT_S = 10.0

RUNNING = "realtime.running"


def _children_of(pid: int) -> list[int] | None:
    """The children of process ``pid``, from /proc/PID/task/*/children; None where the
    kernel has no such file (then :func:`_all_children` scans every process)."""
    out = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return []
    for tid in tasks:
        try:
            out.extend(int(c) for c in Path(f"/proc/{pid}/task/{tid}/children").read_text().split())
        except FileNotFoundError:
            if not os.path.exists(f"/proc/{pid}/task/{tid}"):
                continue  # the thread ended
            return None
        except OSError:
            continue
    return out


def _all_children() -> dict[int, list[int]]:
    """Each process's children, from /proc/*/stat (the parent pid is its 4th field)."""
    out: dict[int, list[int]] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        with contextlib.suppress(OSError, IndexError, ValueError):
            stat = Path(entry.path, "stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
            out.setdefault(ppid, []).append(int(entry.name))
    return out


def tree_threads(root: int) -> list[int]:
    """The thread ids of process ``root`` and of all its descendants (alive now)."""
    scanned: dict[int, list[int]] | None = None
    pids, todo = [], [root]
    while todo:
        pid = todo.pop()
        pids.append(pid)
        children = _children_of(pid) if scanned is None else scanned.get(pid, [])
        if children is None:
            scanned = _all_children()
            children = scanned.get(pid, [])
        todo.extend(children)
    tids = []
    for pid in pids:
        with contextlib.suppress(OSError):
            tids.extend(int(t) for t in os.listdir(f"/proc/{pid}/task"))
    return tids


def policy_of(tid: int) -> tuple[int, int] | None:
    """(policy, priority) of thread ``tid``, the policy with its SCHED_RESET_ON_FORK bit;
    None when it has gone."""
    try:
        return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority
    except OSError:
        return None


def _set(tid: int, policy: int, priority: int) -> None:
    """Set thread ``tid``'s policy; a thread that has gone is left alone."""
    try:
        os.sched_setscheduler(tid, policy, os.sched_param(priority))
    except OSError:
        pass


_RESET = getattr(os, "SCHED_RESET_ON_FORK", 0)


def _base(policy: int) -> int:
    return policy & ~_RESET


def can_yield() -> str | None:
    """None where this process may put a thread under SCHED_IDLE and back to SCHED_OTHER
    (root, or CAP_SYS_NICE, or RLIMIT_NICE of 20); else why not. Tried on a scratch thread."""
    said: list[str] = []

    def probe() -> None:
        tid = threading.get_native_id()
        try:
            os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError as exc:
            said.append(f"{exc.strerror} (SCHED_IDLE and back needs CAP_SYS_NICE)")

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return said[0] if said else None


class Yielder:
    """A thread that demotes the process tree of ``root`` (its own process by default) to
    SCHED_IDLE while a real-time test of another worker runs, and puts each thread's own
    policy back after. ``worker``: this worker's name (its files' suffix).

    Where the OS would not let a thread back out of SCHED_IDLE (no CAP_SYS_NICE), it does not
    demote at all (the worker would stay idle for the session) and answers each real-time
    test with the reason, which the session's summary prints."""

    def __init__(self, shared: Path, worker: str, root: int | None = None) -> None:
        self.shared, self.worker = Path(shared), worker
        self.root = os.getpid() if root is None else root
        self.saved: dict[int, tuple[int, int]] = {}  # tid -> its own policy, to put back
        self.token: str | None = None  # the real-time test's we yielded to
        self.refused = can_yield()  # None, or why this process cannot yield
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="yielder", daemon=True)
        self._own = None
        self._seen: tuple | None = None  # (the file's stat, its token or None, when read)

    def start(self) -> Yielder:
        self._thread.start()
        _write(self.shared / f"yielder.{self.worker}", str(os.getpid()))
        return self

    def stop(self) -> None:
        """No more yields (a real-time test no longer waits for this worker; its
        ``stopped.<worker>`` file says it has ended), then each thread's own policy back."""
        with contextlib.suppress(OSError):
            (self.shared / f"yielder.{self.worker}").unlink()
            (self.shared / f"stopped.{self.worker}").touch()
        self._stop.set()
        self._thread.join(timeout=5)
        self._restore()

    def _foreign(self) -> str | None:
        """The token of another worker's real-time test that is running, else None (a token
        whose process has died is a test that ended). The file is read only when it has
        changed (its inode and time), and the process looked for every REWALK_S: a poll
        costs a stat."""
        path = self.shared / RUNNING
        try:
            st = os.stat(path)
        except OSError:
            self._seen = None
            return None
        key, now = (st.st_ino, st.st_mtime_ns, st.st_size), time.monotonic()
        if self._seen is None or self._seen[0] != key or now - self._seen[2] >= REWALK_S:
            token = _read(path)
            if token is not None and not token.startswith(f"{self.worker} "):
                try:
                    alive = _alive(int(token.split()[1]))
                except (IndexError, ValueError):
                    alive = False
                token = token if alive else None
            else:
                token = None
            self._seen = (key, token, now)
        return self._seen[1]

    def _run(self) -> None:
        self._own = threading.get_native_id()
        last_walk = 0.0
        while not self._stop.wait(POLL_S):
            token = self._foreign()
            if token is not None:
                now = time.monotonic()
                if self.refused is None and (token != self.token or now - last_walk >= REWALK_S):
                    first = self.token is None  # no demotion yet: IDLE ones are their own
                    for _ in range(5):  # again until a walk finds nothing new to demote
                        if not self._demote(first):
                            break
                        first = False
                    last_walk = time.monotonic()
                if token != self.token:
                    self.token = token
                    state = "idle" if self.refused is None else f"refused: {self.refused}"
                    _write(self.shared / f"yielded.{self.worker}", f"{token}\n{state}")
            elif self.token is not None:
                self._restore()
                self.token = None

    def _demote(self, first: bool) -> int:
        """Every thread of the tree under SCHED_IDLE; how many were not. A thread's own
        policy is kept the first time it is seen, and again whenever it has set a policy of
        its own meanwhile (it is then demoted again). On the ``first`` walk a thread already
        under SCHED_IDLE is so of its own; one found so later was born demoted (it inherited
        it) and is to get SCHED_OTHER."""
        demoted = 0
        for tid in tree_threads(self.root):
            if tid == self._own:
                continue
            now = policy_of(tid)
            if now is None:
                continue
            if _base(now[0]) == os.SCHED_IDLE:
                self.saved.setdefault(tid, now if first else (os.SCHED_OTHER, 0))
                continue
            self.saved[tid] = now
            _set(tid, os.SCHED_IDLE | (now[0] & _RESET), 0)
            demoted += 1
        return demoted

    def _restore(self) -> None:
        """Each thread's own policy back (:meth:`_demote`); a thread born demoted gets
        SCHED_OTHER. Threads that ended are forgotten."""
        for tid in tree_threads(self.root):
            now = policy_of(tid)
            if now is None or _base(now[0]) != os.SCHED_IDLE:
                continue
            policy, priority = self.saved.get(tid, (os.SCHED_OTHER, 0))
            if (policy, priority) != now:
                _set(tid, policy, priority)
        self.saved.clear()


def _read(path: Path) -> str | None:
    try:
        return path.read_text() or None
    except OSError:
        return None


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def announce(shared: Path, worker: str) -> str:
    """A real-time test of ``worker`` begins: its token, written to ``realtime.running``."""
    token = f"{worker} {os.getpid()} {time.monotonic_ns()}"
    _write(Path(shared) / RUNNING, token)
    return token


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def await_yield(shared: Path, worker: str, token: str, timeout: float = YIELD_TIMEOUT_S):
    """Wait until every other live worker's yielder has demoted its tree for ``token``:
    the seconds it took, and each one's answer ("idle", or "refused: WHY" where the OS would
    not let it yield). A yielder that does not answer within ``timeout`` is an error."""
    shared = Path(shared)
    start = time.monotonic()
    while True:
        waiting, answers = [], []
        for path in shared.glob("yielder.*"):
            other = path.name.split(".", 1)[1]
            pid = _read(path)
            if other == worker or pid is None or not _alive(int(pid)):
                continue
            answer = _read(shared / f"yielded.{other}")
            if answer is None or answer.split("\n")[0] != token:
                waiting.append(other)
            else:
                answers.append(answer.split("\n", 1)[-1])
        if not waiting:
            return time.monotonic() - start, answers
        if time.monotonic() - start > timeout:
            raise RuntimeError(
                f"test worker(s) {', '.join(waiting)} did not yield the CPUs to a real-time "
                f"test within {timeout:g} s (tests/yielding.py): its yielder thread has died, "
                "or a call of the worker's test held the GIL all that time"
            )
        time.sleep(POLL_S / 2)


def withdraw(shared: Path, token: str) -> None:
    """The real-time test of ``token`` has ended: the other workers may run again."""
    path = Path(shared) / RUNNING
    if _read(path) == token:
        with contextlib.suppress(OSError):
            path.unlink()
