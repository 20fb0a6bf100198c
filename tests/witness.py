"""An independent witness of machine freezes, for the real-time tests.

``python tests/witness.py LOG [PRIORITY]`` runs as its own process, apart from every run it
watches and from the project's code (it imports only the standard library): it sleeps 1 ms at
a time and writes each oversleep past ``FREEZE_S`` to LOG as ``<start> <end>`` (CLOCK_MONOTONIC
s, the clock every process of the machine shares), one line each, flushed at once. With
PRIORITY it runs under SCHED_FIFO at that priority, the real-time loop's own (when the machine
allows it; otherwise at normal priority, as the loop then is), so a freeze it sees is one the
loop would have seen; a loop that is merely slow, or sleeps, is not a freeze it sees.

:class:`Witness` starts one and reads it back.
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
    """A witness process writing to ``log``; ``with Witness(log, priority) as w: w.freezes()``."""

    def __init__(self, log: Path, priority: int | None = None) -> None:
        self.log = Path(log)
        self.priority = priority
        self.proc: subprocess.Popen | None = None
        self._pid: int | None = None

    @classmethod
    def attach(cls, log: Path, pid: int) -> Witness:
        """A witness another process started (the test session's)."""
        w = cls(log)
        w._pid = pid
        return w

    def start(self) -> Witness:
        self.log.write_text("")
        args = [sys.executable, __file__, str(self.log)]
        if self.priority is not None:
            args.append(str(self.priority))
        self.proc = subprocess.Popen(args, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + 10
        while not self.log.read_text().startswith("WATCHING"):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"the freeze witness did not start (log {self.log})")
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=10)

    def __enter__(self) -> Witness:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def pid(self) -> int:
        return self.proc.pid if self.proc is not None else self._pid

    def alive(self) -> bool:
        if self.proc is not None:
            return self.proc.poll() is None
        try:
            os.kill(self._pid, 0)
        except (OSError, TypeError):
            return False
        return True

    def freezes(self) -> list[Freeze]:
        """Every freeze written so far (the witness must still be running: a dead witness
        has seen nothing, and saying so is an error, not an excuse)."""
        if not self.alive():
            raise RuntimeError(f"the freeze witness is not running (log {self.log})")
        out = []
        for line in self.log.read_text().splitlines()[1:]:
            start, end = line.split()
            out.append(Freeze(float(start), float(end)))
        return out


def watch(log: str, priority: int | None) -> None:
    """The witness's loop (the process's whole work)."""
    if priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (PermissionError, OSError):
            pass  # as the loop: normal priority when the machine does not allow more
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    with open(log, "a", buffering=1) as out:
        out.write(f"WATCHING pid={os.getpid()} priority={priority}\n")
        while True:
            before = time.monotonic()
            time.sleep(TICK_S)
            after = time.monotonic()
            if after - before - TICK_S > FREEZE_S:
                out.write(f"{before:.6f} {after:.6f}\n")


if __name__ == "__main__":
    watch(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else None)
