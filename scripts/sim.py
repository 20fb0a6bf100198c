"""Run a scenario on the MuJoCo twin, headless by default, and print its metrics.

python scripts/sim.py                       # swingup, metrics table, plot under runs/
python scripts/sim.py --scenario hold --json --log runs/hold.csv
python scripts/sim.py --scenario free --init 0,0,2.6,0 --set cart_friction=0
python scripts/sim.py --viewer meshcat --scenario kick --speed 0.5
python scripts/sim.py --scenario swingup --record runs/swingup.html
"""

from __future__ import annotations

import math
import sys

from cli import quiet_startup_interrupts

quiet_startup_interrupts("the run had not started; nothing was written")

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
    parse_state,
    policy_from_args,
    print_json,
    start_scope,
    run_main,
)
from controller.loop import RunAborted
from controller.pacing import RealTimePacer
from controller.runlog import RunLog, run_context
from controller.scenarios import DEFAULT_SCENARIO, SCENARIOS, get_scenario


def export_html(log, params, path, vis):
    """The self-contained HTML animation (see twin.viewing.viewer.export_html)."""
    from twin.viewing.viewer import export_html as export

    return export(log, params, path, vis)


def _parser():
    parser = parser_for(__doc__)
    parser.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        choices=list(SCENARIOS),
        help="what to run: the paper's closed-loop experiments (swingup, hold, release, kick) "
        "or an open-loop excitation on the hanging rod (free, chirp, pulses, ramp); README's "
        "table says what each does",
    )
    parser.add_argument(
        "--duration", type=float, help="run length, s (default: the scenario's own)"
    )
    parser.add_argument(
        "--init",
        help="initial true state X,XDOT,THETA,THETADOT (SI) (default: the scenario's start)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of noise and perturbation")
    _add_output_args(parser)
    add_viewer_args(parser, what="the run, paced to real time")
    add_scope_arg(parser)
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="with a viewer: F times faster (or slower) than real time",
    )
    parser.add_argument(
        "--record",
        metavar="PATH.html",
        help="write a self-contained HTML animation of the run (default: none)",
    )
    add_policy_arg(parser)
    add_param_args(parser)
    return parser


def _add_output_args(parser) -> None:
    parser.add_argument(
        "--log", metavar="PATH.csv", help="write the run log as CSV (default: no log)"
    )
    parser.add_argument(
        "--plot", metavar="PATH.png", help="plot x, theta, u, mode vs t (default runs/SCENARIO.png)"
    )
    parser.add_argument("--no-plot", action="store_true", help="do not write a plot")
    parser.add_argument("--json", action="store_true", help="last line: metrics as JSON")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    # The physics engine after --help (which does not need it), still under the quiet start-up:
    # a Ctrl-C inside MuJoCo's import would otherwise surface as its ImportError.
    import twin.scenarios  # noqa: F401

    return run_main(_main, args, "outside the run (before or after it); nothing was lost")


def _main(args) -> int:
    scenario = get_scenario(args.scenario)
    params = params_from_args(args, scenario)
    duration, init = _checked(args, scenario, params)
    controller = policy_from_args(args, params)
    log = RunLog(args.log, context=run_context(params, scenario.name, args.seed, loop="twin"))
    viewer = start_viewer(args, params) if args.viewer == "meshcat" else None
    scope = start_scope(params, viewer=viewer) if args.scope else None
    metrics = _run(args, scenario, params, duration, init, log, controller, viewer, scope)
    print(f"scenario {scenario.name}: {scenario.description}")
    print(format_table(metrics))
    if args.log:
        print(f"log: {args.log}")
    _write_outputs(args, scenario, params, log)
    if args.json:
        print_json(metrics)
    if (viewer or scope) and sys.stdin.isatty():
        input("run finished; press Enter to close the viewer and the scope ")
    if scope:
        scope.stop()
    return 0


def _checked(args, scenario, params):
    """The run's duration (s) and initial state (or None), with every output path checked
    writable before anything runs; bad options exit 2."""
    duration = args.duration if args.duration is not None else scenario.duration
    if not (duration > 0 and math.isfinite(duration)):
        fail(f"--duration {duration} s must be a positive number of seconds", code=2)
    if not args.speed > 0:
        fail(f"--speed {args.speed} must be positive", code=2)
    init = parse_state(args.init, params) if args.init else None
    check_writable(args.log, "--log")
    if not args.no_plot:
        check_writable(args.plot or f"runs/{scenario.name}.png", "--plot")
    check_writable(args.record, "--record")
    return duration, init


def _run(args, scenario, params, duration, init, log, controller, viewer, scope) -> dict:
    """The run on the twin, paced to real time when something watches it; the log is closed
    and the viewer stopped on every exit. An aborted run exits 130 (Ctrl-C) or 1."""
    from twin.scenarios import run_scenario  # MuJoCo: not needed for --help

    observers = [o for o in (viewer, scope) if o is not None]
    pacer = RealTimePacer(params.control_period, args.speed) if observers else None
    try:
        metrics, _ = run_scenario(
            scenario.name,
            params,
            args.seed,
            duration,
            init,
            log,
            observers=observers,
            pacer=pacer,
            controller=controller,
        )
    except RunAborted as exc:
        fail(str(exc), code=130 if exc.interrupted else 1)
    finally:
        log.close()
        if viewer:
            viewer.stop()
    return metrics


def _write_outputs(args, scenario, params, log) -> None:
    """The plot (unless --no-plot) and the --record animation."""
    if not args.no_plot:
        from twin.viewing.plots import plot_run  # matplotlib: imported only when a plot is made

        plot = plot_run(
            log.arrays(),
            params,
            args.plot or f"runs/{scenario.name}.png",
            f"{scenario.name}: {scenario.description}",
        )
        print(f"plot: {plot}")
    if args.record:
        path = export_html(log.arrays(), params, args.record, None)
        print(f"recording: {path}")


def start_viewer(args, params):
    """A meshcat server (or --zmq-url), the rig scene, and the process that draws it."""
    from twin.viewing.viewer import start_viewer as start

    url, viewer = start(params, args.zmq_url)
    print(f"viewer: {url}", flush=True)
    return viewer


if __name__ == "__main__":
    raise SystemExit(main())
