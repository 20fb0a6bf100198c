"""Speed of the firmware in the loop: AVR seconds simulated per wall second, side by side.

    python scripts/bench_firmware.py [--seconds 10]

Builds hardware/firmware (make), then measures in one run
- simavr alone running the firmware's ELF (idle: no bytes, no edges);
- the firmware in lock-step with the twin behind a virtual serial line, the supervisor
  swinging the rod up through SerialRig (what emulate_rig.py --firmware does in real time).
A factor of at least 1 is what the real-time emulator needs to keep up.
"""

from __future__ import annotations

import time


from cli import parser_for

from controller.loop import run
from controller.pacing import RealTimePacer
from controller.params import Params
from controller.supervisor import Supervisor
from hardware.emulator import avr
from hardware.serial_rig import SerialRig
from hardware.virtual import VirtualLink


def simavr_alone(seconds: float) -> float:
    lib = avr._library()
    with avr._quiet_stdout():
        sim = lib.fwsim_new(str(avr.DEFAULT_ELF).encode(), avr.F_CPU, 115200)
    t0 = time.perf_counter()
    lib.fwsim_run_to(sim, round(seconds * avr.F_CPU))
    wall = time.perf_counter() - t0
    lib.fwsim_free(sim)
    return seconds / wall


def in_the_loop(seconds: float) -> float:
    params = Params()
    link = VirtualLink(avr.AvrMcu(params))
    rig = SerialRig(link, params, clock=link)
    t0 = time.perf_counter()
    with rig:
        run(
            rig,
            Supervisor(params),
            seconds,
            params,
            pacer=RealTimePacer(params.control_period, clock=link),
        )
    return seconds / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
    parser.add_argument("--seconds", type=float, default=10.0, help="AVR seconds per case")
    args = parser.parse_args(argv)
    avr.build()
    rows = {
        "simavr alone (idle firmware)": simavr_alone(args.seconds),
        "firmware + twin + SerialRig, swing-up": in_the_loop(args.seconds),
    }
    print(f"ATmega16 at {avr.F_CPU / 1e6:g} MHz, {args.seconds:g} AVR s each")
    for name, factor in rows.items():
        print(f"  {name:40s} {factor:6.2f} AVR s / wall s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
