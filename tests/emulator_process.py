"""Run scripts/emulate_rig.py as a separate process for the tests, collecting its events."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import NoReturn

from hardware.firmware import WATCHDOG_S
from tests.common import ROOT
from tests.witness import Freeze, Witness


class EmulatorProcess:
    """``with EmulatorProcess(args) as emu: emu.port ...``; ``emu.events`` are its lines."""

    def __init__(self, *args: str) -> None:
        self.args = args
        self.lines: list[str] = []
        self.port = ""

    def __enter__(self) -> EmulatorProcess:
        self.proc = subprocess.Popen(
            [sys.executable, "scripts/emulate_rig.py", *self.args],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        first = self.proc.stdout.readline()
        if not first.startswith("PORT "):
            self.proc.kill()
            raise RuntimeError(f"emulator did not start: {first!r} {self.proc.stderr.read()}")
        self.port = first.split(None, 1)[1].strip()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self._reader.join(timeout=5)

    def wait_for(self, pattern: str, timeout: float = 10.0) -> str | None:
        """The first event line matching ``pattern`` (regex), waiting up to ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if re.search(pattern, line):
                    return line
            time.sleep(0.01)
        return None

    def settle(self, timeout: float = 10.0) -> bool:
        """Wait up to ``timeout`` s for the MCU to be disarmed: True once it is disarmed after
        its last arming, or was never armed (a run that stopped before it armed the MCU)."""
        deadline = time.monotonic() + timeout
        while True:
            times = [(t, text.startswith("armed")) for t, text in self.events("^(armed|disarmed)")]
            if not times or not times[-1][1]:
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)

    def events(self, pattern: str) -> list[tuple[float, str]]:
        """(time s, text) of the event lines matching ``pattern``."""
        out = []
        for line in list(self.lines):
            m = re.match(r"EVENT t=([0-9.]+) (.*)", line)
            if m and re.search(pattern, m.group(2)):
                out.append((float(m.group(1)), m.group(2)))
        return out

    def monotonic(self, t: float) -> float:
        """The machine's CLOCK_MONOTONIC (s) at the emulator's event time ``t`` (s)."""
        ((_, text),) = self.events("^clock monotonic=")[:1]
        return float(text.split("=", 1)[1]) + t

    def applied_duties(self) -> list[tuple[int, int, int]]:
        """(seq, asked duty, applied duty) of every motor command, with --trace."""
        out = []
        for _, text in self.events(r"^command "):
            m = re.match(r"command seq=(\d+) duty=(-?\d+) applied=(-?\d+)", text)
            out.append((int(m.group(1)), int(m.group(2)), int(m.group(3))))
        return out


class Excused(Exception):
    """A real-time check failed, and the independent witness saw a machine freeze that overlaps
    the failing window and is long enough to cause the failure. tests/conftest.py runs the
    test once more; under CI a second excuse fails it. The message names the freeze."""


def session_witness() -> Witness:
    """The test session's witnesses (tests/excuses.py starts them before the first test)."""
    log, pid = os.environ.get("CARTPOLE_WITNESS_LOG"), os.environ.get("CARTPOLE_WITNESS_PID")
    if not log or not pid:
        raise RuntimeError("no freeze witness runs: start the tests with pytest (conftest.py)")
    return Witness.attach(Path(log), [int(p) for p in pid.split(",")])


#: How far (s) a freeze may lie outside a stop's window and still be its cause: a control
#: period (the PC's last command went out up to one period before a freeze began) and the
#: time the PC takes to stop and disarm.
WINDOW_SLACK_S = 0.03


def _explained(witness: Witness, start: float, end: float, need: float) -> Freeze | None:
    """A witnessed freeze of at least ``need`` s that overlaps [start, end] (monotonic s)."""
    found = [f for f in witness.freezes() if f.seconds >= need and f.overlaps(start, end)]
    return max(found, key=lambda f: f.seconds) if found else None


def excuse_stop(r, emu: EmulatorProcess, witness: Witness | None = None) -> NoReturn:
    """For a real-time run that did not finish. The stop must be the safe one (the PC's 0 V
    and disarm; the MCU disarmed after its last arming, or never armed); then it is excused
    (raises :class:`Excused`) only when the witness saw a freeze that overlaps the stop's
    window and is long enough to cause it: WATCHDOG_S before the MCU's WATCHDOG fault, or the
    misses times the reply timeout before a no-reply stop. Any other stop, or one that no
    witnessed freeze explains, fails with the run's own message."""
    witness = witness or session_witness()
    text = r.stdout + r.stderr
    assert "0 V" in text and "disarmed" in text, text
    last = emu.events("^(armed|disarmed)")
    assert not last or last[-1][1].startswith("disarmed"), emu.lines
    watchdog = emu.events("^fault WATCHDOG")
    missed = re.search(r"to (\d+) consecutive requests .*?each given ([0-9.]+) ms", text)
    if watchdog:
        end, need, what = emu.monotonic(watchdog[0][0]), WATCHDOG_S, "the MCU's WATCHDOG"
    elif missed:
        need = int(missed.group(1)) * float(missed.group(2)) * 1e-3
        disarms = emu.events("^disarmed")
        end = emu.monotonic(disarms[-1][0]) if disarms else time.monotonic()
        what = f"no reply to {missed.group(1)} requests"
    else:
        raise AssertionError(f"the run stopped, and not for want of time: {text}")
    freeze = _explained(witness, end - need - WINDOW_SLACK_S, end + WINDOW_SLACK_S, need)
    if freeze is None:
        raise AssertionError(
            f"the run stopped ({what} at monotonic {end:.3f} s) and the witness saw no freeze "
            f"of {need * 1e3:.0f} ms or more around it "
            f"(emulator: {[t for _, t in emu.events('^stalled')]}): {text}"
        )
    raise Excused(f"{what} at monotonic {end:.3f} s: witnessed {freeze}")


def excuse_miss(emu: EmulatorProcess, what: str, need: float = WATCHDOG_S, witness=None) -> None:
    """For a real-time run that finished but missed a check (``what``): raises
    :class:`Excused` when the witness saw a freeze of at least ``need`` s while the MCU was
    armed; returns otherwise, and the caller's assertion fails."""
    witness = witness or session_witness()
    armed, disarmed = emu.events("^armed"), emu.events("^disarmed")
    start = emu.monotonic(armed[0][0]) if armed else emu.monotonic(0.0)
    end = emu.monotonic(disarmed[-1][0]) if disarmed else time.monotonic()
    freeze = _explained(witness, start, end + WINDOW_SLACK_S, need)
    if freeze is not None:
        raise Excused(f"{what}: witnessed {freeze}")
