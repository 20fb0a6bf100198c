"""Run the controller on the real rig (or its emulator) over RS-232.

    python scripts/hardware.py --port /dev/ttyUSB0                 # hold: lift the rod first
    python scripts/hardware.py --port /dev/ttyUSB0 --scenario swingup --log runs/rig.csv
    python scripts/emulate_rig.py &  python scripts/hardware.py --port /dev/pts/N
    python scripts/hardware.py --port /dev/ttyUSB0 --viewer meshcat --shadow
    python scripts/hardware.py --port /dev/ttyUSB0 --scenario swingup --loop mcu

The supervisor, the controllers, the estimator and the loop are the ones sim.py uses. The loop
runs at control_rate on absolute deadlines. Every exit (the end, Ctrl-C, a controller error, a
vanished port, a rig fault) commands 0 V, disarms, flushes the log and closes the port.
"""

from __future__ import annotations

# The body of scripts/hardware.py, which has the name of the package `hardware` and so holds
# only the entry point (see there).

import math
import sys
import time

import one_blas_thread  # noqa: F401  (before numpy: see its docstring)

from cli import quiet_startup_interrupts

quiet_startup_interrupts("the port was not opened and the motor was not driven")

from cli import (
    parser_for,
    add_param_args,
    add_policy_arg,
    add_scope_arg,
    add_viewer_args,
    check_writable,
    fail,
    format_table,
    params_from_args,
    policy_from_args,
    print_json,
    run_main,
    start_scope,
)
from controller.loop import RunAborted, run
from controller.metrics import compute_metrics
from controller.pacing import RealTimePacer, enter_realtime, is_realtime, timing_stats
from controller.runlog import RunLog, run_context
from controller.scenarios import RIG_SCENARIOS, build_controller, get_scenario
from controller.params import Params
from hardware.firmware import PAST_WATCHDOG_S, WATCHDOG_S
from hardware.protocol import BAUD
from hardware.serial_rig import REPLY_TIMEOUT, RigFault, SerialRig

#: The fastest line rate accepted (an FTDI adapter's 3 Mbaud, with margin).
MAX_BAUD = 4_000_000
#: How long --drill-stall-at blocks the loop (s): past the MCU's watchdog (WATCHDOG_S).
DRILL_STALL_S = PAST_WATCHDOG_S


class DrillFault:
    """Wraps a controller and raises at ``at`` s: a drill of the controller-error exit path."""

    def __init__(self, controller, at: float) -> None:
        self.controller, self.at = controller, at
        self.K = getattr(controller, "K", None)

    def reset(self) -> None:
        self.controller.reset()

    def __call__(self, obs):
        if obs.t >= self.at:
            raise RuntimeError(f"drill: controller error injected at t = {self.at} s")
        return self.controller(obs)


class DrillStall(DrillFault):
    """Wraps a controller and blocks the control loop for ``seconds`` once, at ``at`` s: a
    drill of the MCU's watchdog (the PC's own code stalls; the MCU must stop the motor)."""

    def __init__(self, controller, at: float, seconds: float = DRILL_STALL_S) -> None:
        super().__init__(controller, at)
        self.seconds, self.done = seconds, False

    def __call__(self, obs):
        if obs.t >= self.at and not self.done:
            self.done = True
            time.sleep(self.seconds)
        return self.controller(obs)


def _parser():
    parser = parser_for(__doc__)
    _add_link_args(parser)
    _add_run_args(parser)
    parser.add_argument(
        "--log", metavar="PATH.csv", help="write the run log as CSV (default: no log)"
    )
    parser.add_argument(
        "--plot",
        metavar="PATH.png",
        help="write the run plot (x, theta, u, mode against t; with --loop mcu the MCU's own "
        "ticks too: the range and mean of the volts it applied each period), and beside it "
        "PATH-timing.png, the histograms of the period error and the round trip; default: none",
    )
    parser.add_argument("--json", action="store_true", help="last line: metrics as JSON")
    _add_drill_args(parser)
    add_viewer_args(parser, what="the measured state live")
    add_scope_arg(parser)
    parser.add_argument(
        "--shadow",
        action="store_true",
        help="run the twin beside the rig from the same commands, re-anchored to the measured "
        "state at every horizon of the drift gate's x (twin.fitting.compare.X_HORIZON): report "
        "its prediction error, warn when the model goes stale (with --viewer: drawn "
        "translucent)",
    )
    add_policy_arg(parser)
    add_param_args(parser)
    return parser


def _add_link_args(parser) -> None:
    """The serial line: its port, rate and reply timeout."""
    parser.add_argument(
        "--port",
        required=True,
        help="serial device or pyserial URL, e.g. /dev/ttyUSB0, socket://127.0.0.1:5555",
    )
    parser.add_argument("--baud", type=int, default=BAUD, help="serial line rate, bit/s")
    parser.add_argument(
        "--reply-timeout",
        type=float,
        default=REPLY_TIMEOUT,
        metavar="S",
        help=f"wait this long for each reply (default {REPLY_TIMEOUT} s)",
    )


def _add_run_args(parser) -> None:
    """What runs: the scenario, its duration and seed, and who closes the loop."""
    parser.add_argument(
        "--scenario",
        choices=RIG_SCENARIOS,
        default="hold",
        help="hold balances only (lift the rod by hand toward upright); swingup starts from "
        "hanging at rest; free, chirp, pulses and ramp are the excitations for identify.py",
    )
    parser.add_argument(
        "--duration",
        type=float,
        help="s (default: the scenario's, "
        + ", ".join(f"{name} {get_scenario(name).duration:g}" for name in RIG_SCENARIOS)
        + ")",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seeds the excitation (chirp's phase and amplitude, the pulses): a different "
        "seed a log gives the identification different excitations",
    )
    parser.add_argument(
        "--loop",
        choices=("pc", "mcu"),
        default="pc",
        help="who closes the loop: pc (default: the PC at 50 Hz, as in the paper) or mcu (the "
        "firmware's own integer law at 1600 Hz wherever the rod is within the switch angle, "
        "the PC's commands elsewhere; protocol v1.2, firmware built from the same "
        "parameters; if the PC falls silent the MCU holds the rod mcu_hold_time s, brings the "
        "cart to rest and disarms)",
    )


def _add_drill_args(parser) -> None:
    """The safety drills, the real-time request and the wait for a still rod."""
    parser.add_argument(
        "--drill-fault-at",
        type=float,
        metavar="S",
        help="raise an error in the controller at S s (safety drill) (default: never)",
    )
    parser.add_argument(
        "--drill-stall-at",
        type=float,
        metavar="S",
        help=f"block the control loop for {DRILL_STALL_S * 1e3:g} ms at S s, once (watchdog "
        f"drill: the MCU stops the motor {WATCHDOG_S * 1e3:g} ms after the last command, and "
        "the run ends with WATCHDOG) (default: never)",
    )
    parser.add_argument(
        "--no-realtime",
        action="store_true",
        help="do not ask for real-time scheduling (SCHED_FIFO, locked memory)",
    )
    parser.add_argument(
        "--still-timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="an excitation (chirp, pulses, ramp) starts once the rod has hung still for 1 s, "
        "waiting up to S s (default 60); 0 starts after one period of the rod's swing "
        f"({Params().hanging_period:.2g} s), and the run says whether the rod was still",
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_main(_run, args, "before the run started; the motor was not driven (0 V, disarmed)")


#: The open-loop excitations identification fits: a log of one must start with the rod at
#: rest, as the fit's replay does (a rod still swinging biases every term).
EXCITATIONS = ("chirp", "pulses", "ramp")


def _start_from_rest(rig: SerialRig, timeout: float) -> None:
    """Wait (disarmed, motor off) until the rod has hung still for 1 s, up to ``timeout`` s;
    with 0, watch it for one period of its swing and say whether it was still. Exits 1 if it
    does not come to rest."""
    from controller.encoder import theta_radians
    from hardware.commissioning import STILL_POLL_S, rod_swing, wait_still

    if timeout <= 0:
        window = rig.params.hanging_period + STILL_POLL_S  # one whole swing, then a read
        swing = rod_swing(rig, window)
        if swing > 1:
            degrees = math.degrees(theta_radians(swing, rig.params))
            print(
                f"warning: the rod swung by {swing} counts ({degrees:.2g} deg) in "
                f"{window:.2g} s: this log starts with it swinging, which biases a fit of it "
                "(leave out --still-timeout 0 to wait)",
                file=sys.stderr,
                flush=True,
            )
        return
    print("waiting for the rod to hang still (1 s within a count) ...", flush=True)
    try:
        wait_still(rig, timeout=timeout)
    except RuntimeError as exc:  # the rig was never armed: the motor is off
        fail(f"{exc} (or --still-timeout 0 to record anyway); nothing was recorded")
    print("the rod hangs still: the excitation starts", flush=True)


def _run(args) -> int:
    scenario = get_scenario(args.scenario)
    params = params_from_args(args, scenario)  # hold: fallback off, lift the rod by hand
    duration = _checked(args, scenario, params)
    controller = _controller(args, scenario, params, duration)
    pacer = RealTimePacer(params.control_period)
    rig = SerialRig(
        args.port, params, baud=args.baud, reply_timeout=args.reply_timeout, loop=args.loop
    )
    log = RunLog(
        args.log,
        context=run_context(params, args.scenario, args.seed, port=args.port, loop=args.loop),
    )
    shadow, observers = _observers(args, params)
    if not args.no_realtime:  # after the viewer: its processes stay at normal priority
        for text in enter_realtime():
            print(f"warning: {text}", file=sys.stderr, flush=True)
    _drive(args, rig, controller, duration, params, log, pacer, observers)
    metrics = _metrics(args, log, params, controller, pacer, shadow)
    print(format_table(metrics))
    if args.plot:
        _plot(args, log, params)
    print(_summary(log, args))
    if args.json:
        print_json(metrics)
    return 0


def _checked(args, scenario, params) -> float:
    """The run's duration (s), with the line's options and the output paths checked before
    anything is opened; bad options exit 2."""
    duration = args.duration if args.duration is not None else scenario.duration
    if not (duration > 0 and math.isfinite(duration)):
        fail(
            f"--duration {args.duration} s must be a positive number of seconds, e.g. "
            f"--duration 30 (or leave it out: {args.scenario} runs "
            f"{scenario.duration:g} s)",
            code=2,
        )
    if not 0 < args.baud <= MAX_BAUD:
        fail(
            f"--baud {args.baud} is not a line rate; give the rate the firmware uses, "
            f"e.g. --baud {BAUD} (1 .. {MAX_BAUD})",
            code=2,
        )
    if not 0.001 <= args.reply_timeout <= params.control_period:
        fail(
            f"--reply-timeout {args.reply_timeout} s must be between 0.001 s and one control "
            f"period ({params.control_period} s)",
            code=2,
        )
    check_writable(args.log, "--log")
    check_writable(args.plot, "--plot")
    return duration


def _controller(args, scenario, params, duration: float):
    """The --policy, or the scenario's controllers, wrapped in the drills asked for."""
    # the excitations span the run's duration, as on the twin (sim.py)
    controller = policy_from_args(args, params) or build_controller(
        scenario, params, seed=args.seed, duration=duration
    )
    if args.drill_fault_at is not None:
        controller = DrillFault(controller, args.drill_fault_at)
    if args.drill_stall_at is not None:
        controller = DrillStall(controller, args.drill_stall_at)
    return controller


def _observers(args, params):
    """The shadow twin (or None) and the loop's observers: the shadow, the viewer, the scope."""
    shadow = start_shadow(params) if args.shadow else None
    observers = [shadow] if shadow else []
    viewer = start_viewer(args, params, shadow) if args.viewer == "meshcat" else None
    if viewer:
        observers.append(viewer)
    if args.scope:  # its server runs in its own process, at normal priority
        observers.append(start_scope(params, shadow, viewer))
    return shadow, observers


def _drive(args, rig, controller, duration, params, log, pacer, observers) -> None:
    """The run on the rig. Leaving the rig's context commands 0 V, disarms and closes the
    port; then the log is flushed and the observers stopped, on every exit. A rig fault exits
    1, an aborted run 130 (Ctrl-C) or 1, each with what was logged."""
    try:
        with rig:
            log.context.update(rig.context())  # the firmware's version, known once connected
            if args.scenario in EXCITATIONS:
                _start_from_rest(rig, args.still_timeout)
            run(rig, controller, duration, params, log, pacer=pacer, observers=observers)
    except RigFault as exc:
        log.close()
        fail(str(exc))
    except RunAborted as exc:
        log.close()
        fail(f"{exc}\n{_summary(log, args)}", code=130 if exc.interrupted else 1)
    finally:
        log.close()
        for observer in observers:
            getattr(observer, "stop", lambda: None)()


def _metrics(args, log, params, controller, pacer, shadow) -> dict:
    """The run's metrics, its timing (ms) and the shadow twin's prediction errors."""
    metrics = compute_metrics(log.arrays(), params, controller.K)
    return {
        "scenario": args.scenario,
        "port": args.port,
        "loop": args.loop,
        **metrics,
        **timing_stats(pacer.periods, log.column("rtt_ms"), params.control_period),
        "overruns": pacer.overruns,
        "realtime": is_realtime(),
        **(shadow.metrics() if shadow else {}),
    }


def _plot(args, log, params) -> None:
    """--plot: the run plot and, beside it, the timing histograms."""
    from twin.viewing.plots import plot_run, plot_timing, timing_path  # matplotlib: only here

    title = f"{args.scenario} on {args.port}, the {args.loop.upper()} closing the loop"
    print(f"plot: {plot_run(log.arrays(), params, args.plot, title)}")
    timing = plot_timing(log.arrays(), params, timing_path(args.plot), title, args.reply_timeout)
    print(f"timing plot: {timing}")


def start_shadow(params):
    """The shadow twin, a loop observer (it steps the twin about 0.1 ms a period)."""
    from twin.fitting.shadow import ShadowTwin

    return ShadowTwin(params)


def start_viewer(args, params, shadow=None):
    """The viewer's loop observer; drawing happens in its own process, off the 50 Hz path."""
    from twin.viewing.viewer import start_viewer as start

    url, viewer = start(params, args.zmq_url, shadow_rig=shadow)
    print(f"viewer: {url}", flush=True)
    return viewer


def _summary(log: RunLog, args) -> str:
    where = f"; log: {args.log}" if args.log else ""
    return f"{len(log)} periods logged, motor at 0 V, disarmed, port closed{where}"


if __name__ == "__main__":
    raise SystemExit(main())
