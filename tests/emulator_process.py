"""Run scripts/emulate_rig.py as a separate process for the tests, collecting its events."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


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
