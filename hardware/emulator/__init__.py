"""The emulator of the rig's microcontroller, for use without a rig.

- :mod:`~hardware.emulator.mcu`: the MCU (the Python model of the firmware duties) and the twin
  behind it, on any clock, and the :class:`EmulatorSetup` (initial state, seed, faults, trace)
  that every emulated MCU takes.
- :mod:`~hardware.emulator.faults`: the fault plan and its injection.
- :mod:`~hardware.emulator.avr`: the same interface with the rig's own C firmware on simavr.
- :mod:`~hardware.emulator.server`: either served in real time on a pty or TCP socket.

This package is the one part of hardware/ that imports twin/: it drives the twin's physics from
the far side of the serial line.
"""

from hardware.emulator.faults import FaultInjector, FaultPlan, parse_faults
from hardware.emulator.mcu import HANDLING_S, EmulatorSetup, Mcu
from hardware.emulator.server import POLL_S, TCP_TX_BUFFER, Emulator

__all__ = [
    "HANDLING_S",
    "POLL_S",
    "TCP_TX_BUFFER",
    "Emulator",
    "EmulatorSetup",
    "FaultInjector",
    "FaultPlan",
    "Mcu",
    "parse_faults",
]
