"""What several test modules share: the repository root, running a script as a user does,
and independent references (the paper's published gains, a bit-by-bit CRC)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
#: The paper's eq. (12): u = 10 X + 16.099 X_dot + 74.049 theta + 14.815 theta_dot, as u = -K x.
PAPER_K = np.array([-10.0, -16.099, -74.049, -14.815])


def run_script(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """``python ARGS...`` from the repository root (``args[0]`` is the script), its output
    captured as text."""
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE written out bit by bit (independent of binascii)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc
