"""Timing of the 50 Hz hardware loop against the emulator over a pty.

    python scripts/bench_loop.py [--seconds 20]

Starts scripts/emulate_rig.py (rod near upright), runs the supervisor through SerialRig on
absolute deadlines, and prints the loop period p50 and its error p50/p99/max, the round-trip
p50/p99 of a state request, and the overruns.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[0] = str(ROOT)      # `hardware` is the package, not scripts/hardware.py

from controller.cli import add_param_args, params_from_args  # noqa: E402
from controller.loop import run  # noqa: E402
from controller.pacing import RealTimePacer, timing_stats  # noqa: E402
from controller.runlog import RunLog  # noqa: E402
from controller.supervisor import Supervisor  # noqa: E402
from hardware.serial_rig import SerialRig  # noqa: E402


def measure(params, seconds: float, observers=()) -> dict:
    """Run the loop against a fresh emulator; return the timing statistics."""
    emu = subprocess.Popen([sys.executable, "scripts/emulate_rig.py", "--init", "0,0,0.02,0"],
                           cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        port = emu.stdout.readline().split()[1]
        pacer = RealTimePacer(params.control_period)
        log = RunLog(extra_columns=("rtt_ms", "period_ms"))
        with SerialRig(port, params) as rig:
            run(rig, Supervisor(params), seconds, params, log, pacer=pacer,
                observers=observers)
        stats = timing_stats(pacer.periods, log.column("rtt_ms"), params.control_period)
        return {**stats, "overruns": pacer.overruns, "periods": len(pacer.periods)}
    finally:
        emu.terminate()
        emu.wait(timeout=10)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    add_param_args(parser)
    args = parser.parse_args(argv)
    params = params_from_args(args)
    stats = measure(params, args.seconds)
    print(f"emulator over a pty, {stats['periods']} periods of "
          f"{params.control_period * 1e3:.0f} ms:")
    for key, value in stats.items():
        print(f"  {key:18s} {value:.4g}" if isinstance(value, float) else
              f"  {key:18s} {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
