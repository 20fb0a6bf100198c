"""An independent witness of machine freezes, for the real-time tests.

``python tests/witness.py LOG [PRIORITY [CPU]]`` runs as its own process, apart from every run
it watches and from the project's code (it imports only the standard library): it sleeps 1 ms
at a time and writes each oversleep past ``FREEZE_S`` to LOG as ``<start> <end> <cpu>``
(CLOCK_MONOTONIC s, the clock every process of the machine shares), one line each, flushed at
once. With PRIORITY it runs under SCHED_FIFO at that priority (tests/excuses.py: above every
process of a run, when the machine allows it; otherwise at normal priority, as the run then
is), so a freeze it sees stopped the run's processes too; a run that is merely slow, or
sleeps, is not a freeze it sees. With CPU it is pinned to that CPU.

:class:`Witness` starts one pinned to each CPU the tests may use: a freeze of one CPU alone (a
virtual machine's CPU that its host runs something else on) stops whatever runs there, and
only a witness on that CPU sees it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

#: The witness's sleep, s, and the oversleep it writes down, s.
TICK_S = 0.001
FREEZE_S = 0.002


@dataclass(frozen=True)
class Freeze:
    """A witnessed freeze: the machine did not run the witness from ``start`` to ``end``
    (CLOCK_MONOTONIC s)."""

    start: float
    end: float

    @property
    def seconds(self) -> float:
        return self.end - self.start

    def overlaps(self, start: float, end: float) -> bool:
        return self.start < end and start < self.end

    def __str__(self) -> str:
        return f"{self.seconds * 1e3:.0f} ms freeze at monotonic {self.start:.3f} s"


class Witness:
    """Witness processes, one a CPU, writing to ``log``;
    ``with Witness(log, priority) as w: w.freezes()``."""

    def __init__(self, log: Path, priority: int | None = None) -> None:
        self.log = Path(log)
        self.priority = priority
        self.procs: list[subprocess.Popen] = []
        self._pids: list[int] = []

    @classmethod
    def attach(cls, log: Path, pids: list[int]) -> Witness:
        """Witnesses another process started (the test session's)."""
        w = cls(log)
        w._pids = list(pids)
        return w

    def start(self) -> Witness:
        self.log.write_text("")
        cpus = sorted(os.sched_getaffinity(0))
        for cpu in cpus:
            args = [sys.executable, __file__, str(self.log), str(self.priority or 0), str(cpu)]
            self.procs.append(subprocess.Popen(args, stdin=subprocess.DEVNULL))
        deadline = time.monotonic() + 10
        while self.log.read_text().count("WATCHING") < len(cpus):
            if time.monotonic() > deadline or not self.alive():
                self.stop()
                raise RuntimeError(f"the freeze witnesses did not start (log {self.log})")
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout=10)

    def __enter__(self) -> Witness:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs] if self.procs else list(self._pids)

    def alive(self) -> bool:
        """Every witness process still runs."""
        if self.procs:
            return all(p.poll() is None for p in self.procs)
        try:
            for pid in self._pids:
                os.kill(pid, 0)
        except OSError:
            return False
        return bool(self._pids)

    def freezes(self) -> list[Freeze]:
        """Every freeze written so far, on any CPU (the witnesses must still be running: a dead
        witness has seen nothing, and saying so is an error, not an excuse)."""
        if not self.alive():
            raise RuntimeError(f"a freeze witness is not running (log {self.log})")
        out = []
        for line in self.log.read_text().splitlines():
            if line.startswith("WATCHING"):
                continue
            start, end, _cpu = line.split()
            out.append(Freeze(float(start), float(end)))
        return out


def watch(log: str, priority: int, cpu: int | None) -> None:
    """A witness's loop (the process's whole work); ``priority`` 0: normal priority."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (PermissionError, OSError):
            pass  # as the loop: normal priority when the machine does not allow more
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    with open(log, "a", buffering=1) as out:
        out.write(f"WATCHING pid={os.getpid()} priority={priority} cpu={cpu}\n")
        while True:
            before = time.monotonic()
            time.sleep(TICK_S)
            after = time.monotonic()
            if after - before - TICK_S > FREEZE_S:
                out.write(f"{before:.6f} {after:.6f} {cpu}\n")


if __name__ == "__main__":
    watch(
        sys.argv[1],
        int(sys.argv[2]) if len(sys.argv) > 2 else 0,
        int(sys.argv[3]) if len(sys.argv) > 3 else None,
    )
