"""Emulate the rig's microcontroller, backed by the MuJoCo twin in real time.

    python scripts/emulate_rig.py                      # a pty; prints PORT /dev/pts/N
    python scripts/emulate_rig.py --tcp 5555           # PORT socket://127.0.0.1:5555
    python scripts/emulate_rig.py --faults drop=0.01,delay=0.03 --init 0,0,0.05,0

Then run `python scripts/hardware.py --port <the printed port>`. --faults takes
drop=RATE, flip=RATE, delay=S, dup, mute=T, close=T, latch=T, reboot=T, start=T
(see hardware/emulator/mcu.py). The emulator plays the MCU, a real-time device: it runs under
SCHED_FIFO where the OS allows it (above the PC loop's priority), and warns where it cannot.
"""

from __future__ import annotations

import argparse
import sys

import one_blas_thread  # noqa: F401  (before numpy: see its docstring)
import signal

from cli import parser_for, normal_interrupts, quiet_startup_interrupts

quiet_startup_interrupts("the emulator had not opened its port")

from cli import add_param_args, fail, params_from_args, parse_state
from controller.pacing import LOOP_PRIORITY, enter_realtime
from controller.params import Params
from controller.overrides import parse_set_args, read_params_file
from hardware.emulator import Emulator, EmulatorSetup, parse_faults
from hardware.emulator.mcu import emulated_params
from hardware.protocol import BAUD
from twin.simrig import HANGING_AT_REST


def _sets(args: argparse.Namespace, key: str) -> bool:
    """Whether ``--set`` or the ``--params`` file gives ``key``."""
    given = parse_set_args(args.set or [])
    if args.params:
        given.update(read_params_file(args.params))
    return key in given


def _parser() -> argparse.ArgumentParser:
    """The command line: the emulator's options, then the twin's parameters (cli)."""
    parser = parser_for(__doc__)
    parser.add_argument(
        "--tcp",
        type=int,
        metavar="PORT",
        help="serve on socket://127.0.0.1:PORT instead of a pty (0: any) (default: a pty)",
    )
    parser.add_argument(
        "--init", help="initial true state X,XDOT,THETA,THETADOT (default: hanging at rest)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    parser.add_argument(
        "--faults",
        help="faults to inject, comma-separated: drop=RATE, flip=RATE, delay=S, dup, mute=T, "
        "close=T, latch=T, reboot=T, start=T, push=T, tilt=T, hang=T (T: s after the first "
        "ARM; push and tilt: s after the PC's first frame); e.g. drop=0.01,flip=0.01 (default: "
        "none)",
    )
    parser.add_argument(
        "--duration", type=float, help="stop after this many seconds (default: run until stopped)"
    )
    parser.add_argument(
        "--trace", action="store_true", help="print an EVENT line for every motor command"
    )
    parser.add_argument(
        "--firmware",
        metavar="PATH.elf",
        help="run this build of the rig's firmware under simavr instead of "
        "the Python model (make -C hardware/firmware all sim) (default: the Python model)",
    )
    parser.add_argument(
        "--no-realtime", action="store_true", help="do not ask for real-time scheduling"
    )
    add_param_args(parser)
    return parser


def _setup(args: argparse.Namespace, params: Params) -> EmulatorSetup:
    """The emulated rig's setup the options give. Exits 2 at the first wrong option, checked in
    this order: a latency (which the emulator has no use for), --faults, --duration, --init."""
    if _sets(args, "latency"):
        fail(
            f"latency = {params.latency:g} s has no effect here: the emulated MCU applies each "
            "command when it arrives, as the rig's does. To delay the MCU's replies (each "
            "command then follows its reading later, as a latency does), give --faults "
            "delay=SECONDS",
            code=2,
        )
    try:
        faults = parse_faults(args.faults)
    except ValueError as exc:
        fail(str(exc), code=2)
    if args.duration is not None and not args.duration > 0:
        fail(
            f"--duration {args.duration} s must be positive (or leave it out to run until stopped)",
            code=2,
        )
    init = parse_state(args.init, params) if args.init else HANGING_AT_REST
    return EmulatorSetup(init, args.seed, faults, args.trace)


def _started(
    params: Params, setup: EmulatorSetup, args: argparse.Namespace
) -> tuple[Emulator, str]:
    """The emulator and its open port's path or URL; from here a SIGTERM ends it (exit 0).
    Exits 2 if it cannot start (a bad ELF, a bad seed) or its port cannot be opened."""
    try:
        emulator = Emulator(params, setup, tcp_port=args.tcp, firmware=args.firmware)
    except (OSError, RuntimeError, ValueError) as exc:
        fail(f"cannot start the emulator: {exc}", code=2)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        port = emulator.open()
    except OSError as exc:
        fail(
            f"cannot open the emulator's port ({exc}); for --tcp pick a free port, or 0 for any",
            code=2,
        )
    return emulator, port


def _announce(port: str, args: argparse.Namespace) -> None:
    """Real-time scheduling (unless --no-realtime; what the OS refuses is a warning), then the
    PORT line a PC waits for, and with --firmware the reply timeout hardware.py needs."""
    if not args.no_realtime:
        for text in enter_realtime(LOOP_PRIORITY + 10):
            print(f"warning: {text}", file=sys.stderr, flush=True)
    print(f"PORT {port}", flush=True)
    if args.firmware:
        print(
            f"note: the simulated firmware answers in 5-9 ms (its UART at {BAUD} baud plus "
            "the simulation); run hardware.py with --reply-timeout 0.02",
            file=sys.stderr,
            flush=True,
        )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    params = params_from_args(args, base=emulated_params())  # a bearing's hinge damping
    emulator, port = _started(params, _setup(args, params), args)
    _announce(port, args)
    normal_interrupts()
    try:
        emulator.serve(args.duration)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
