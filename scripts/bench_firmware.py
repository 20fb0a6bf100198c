"""Speed of the firmware in the loop, and its CPU budget, side by side.

    python scripts/bench_firmware.py [--seconds 10] [--budget-seconds 1]

Builds hardware/firmware (make), then measures in one run
- simavr alone running the firmware's ELF (idle: no bytes, no edges);
- the firmware in lock-step with the twin behind a virtual serial line, the supervisor
  swinging the rod up through SerialRig (what emulate_rig.py --firmware does in real time).
A factor of at least 1 is what the real-time emulator needs to keep up.

Then the firmware's CPU budget (hardware/emulator/budget.py), from its own counters in AVR
time: the safety tick's mean and longest time (cycles of the 9216 a 625 us tick has), and the
main loop's idle passes relative to the idle firmware's, with the PC's loop or the MCU's law,
the cart still or at its top speed (5.3 m/s), the PC's 50 Hz traffic or a flood.
"""

from __future__ import annotations

import time


from cli import parser_for

from controller.loop import run
from controller.pacing import RealTimePacer
from controller.params import Params
from controller.supervisor import Supervisor
from hardware.emulator import avr, budget
from hardware.protocol import BAUD
from hardware.serial_rig import SerialRig
from hardware.virtual import VirtualLink


def simavr_alone(seconds: float) -> float:
    lib = avr._library()
    with avr._quiet_stdout():
        sim = lib.fwsim_new(str(avr.DEFAULT_ELF).encode(), avr.F_CPU, BAUD)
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
    parser.add_argument(
        "--budget-seconds", type=float, default=1.0, help="AVR seconds per budget case"
    )
    args = parser.parse_args(argv)
    avr.build()
    rows = {
        "simavr alone (idle firmware)": simavr_alone(args.seconds),
        "firmware + twin + SerialRig, swing-up": in_the_loop(args.seconds),
    }
    print(f"ATmega16 at {avr.F_CPU / 1e6:g} MHz, {args.seconds:g} AVR s each")
    for name, factor in rows.items():
        print(f"  {name:40s} {factor:6.2f} AVR s / wall s")
    print(f"CPU budget, {args.budget_seconds:g} AVR s each (a tick: 9216 cycles)")
    heads = ("tick mean", "longest", "main idle", "replies/s")
    print(f"  {'case':30s} " + " ".join(f"{h:>10s}" for h in heads))
    for name, b in budget.table(args.budget_seconds).items():
        faults = "" if not b.faults else f"  faults {b.faults.name}"
        print(
            f"  {name:30s} {b.tick_mean:10.0f} {b.tick_longest:8d} {b.idle_share:10.0%} "
            f"{b.replies_per_s:10.0f}{faults}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
