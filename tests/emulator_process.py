"""Run scripts/emulate_rig.py as a separate process for the tests, collecting its events."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import threading
import time

from tests.common import ROOT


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

    def applied_duties(self) -> list[tuple[int, int, int]]:
        """(seq, asked duty, applied duty) of every motor command, with --trace."""
        out = []
        for _, text in self.events(r"^command "):
            m = re.match(r"command seq=(\d+) duty=(-?\d+) applied=(-?\d+)", text)
            out.append((int(m.group(1)), int(m.group(2)), int(m.group(3))))
        return out


#: A pause this long (ms) between the PC's commands means the PC did not run: the machine froze.
FROZEN_MS = 40.0


def froze(r, emu: EmulatorProcess) -> bool:
    """True when one end of a real-time run measured a freeze: the emulator reported a stall
    of its loop, or the PC's largest gap between commands (in a stop's message) or its latest
    period start (``period_err_ms_max`` of --json) passed FROZEN_MS."""
    text = r.stdout + r.stderr
    late = re.findall(r"largest gap between its commands was ([0-9.]+) ms", text)
    late += re.findall(r'"period_err_ms_max": ([0-9.]+)', text)
    return bool(stalls_while_armed(emu)) or any(float(ms) > FROZEN_MS for ms in late)


def stalls_while_armed(emu: EmulatorProcess) -> list[tuple[float, str]]:
    """The emulator's stall reports from its first arming to its last disarming (all of them
    if it was never armed: a run that stopped before arming); a stall before or after the run
    cannot disturb it."""
    armed, disarmed = emu.events("^armed"), emu.events("^disarmed")
    start = armed[0][0] if armed else -math.inf
    end = disarmed[-1][0] if armed and disarmed and disarmed[-1][0] > armed[-1][0] else math.inf
    return [(t, text) for t, text in emu.events("^stalled") if start <= t <= end]


def stopped_by_a_freeze(r, emu: EmulatorProcess) -> bool:
    """For a real-time run that did not finish: True when a freeze that one of its ends
    measured explains the stop (the emulator reported a stall of its loop, or the PC's largest
    gap between commands passed FROZEN_MS) and the stop was the safe one. Any other stop fails
    the assertion with the run's own message: only a measured freeze excuses a stop."""
    text = r.stdout + r.stderr
    assert froze(r, emu), f"the run stopped though neither end measured a freeze: {text}"
    assert "0 V" in text and "disarmed" in text, text
    # The MCU's side of the safe stop: never armed, or disarmed after its last arming (by the
    # PC's 0 V and disarm, or by its own watchdog). The test waited for it (emu.settle()).
    last = emu.events("^(armed|disarmed)")
    assert not last or last[-1][1].startswith("disarmed"), emu.lines
    return True
