"""Replay a run log from sim.py or hardware.py in the meshcat viewer, or export it as HTML.

python scripts/replay.py runs/hold.csv --viewer meshcat [--speed 2]
python scripts/replay.py runs/rig.csv --record runs/rig.html
python scripts/replay.py runs/rig.mcap --viewer none        # the log's metrics

A log is CSV or MCAP (controller/runlog.py). The parameters are the ones the log's context
names (the run's own), then --params and --set; a log without a context starts from the
defaults.
"""

from __future__ import annotations

import sys

from cli import normal_interrupts, quiet_startup_interrupts

quiet_startup_interrupts("nothing was replayed or written")

from cli import (
    parser_for,
    add_param_args,
    add_viewer_args,
    check_writable,
    exit_cleanly_on_sigterm,
    fail,
    format_table,
    params_from_args,
    print_json,
)
from controller.runlog import context_params, read_log


def _parser():
    parser = parser_for(__doc__)
    parser.add_argument("log", help="a run log, CSV or MCAP")
    add_viewer_args(parser, default="meshcat", what="the replay")
    parser.add_argument("--speed", type=float, default=1.0, help="F times real time")
    parser.add_argument(
        "--record", metavar="PATH.html", help="write an HTML animation (default: none)"
    )
    parser.add_argument(
        "--drop-truncated",
        action="store_true",
        help="replay a log whose last row was cut short, without that row",
    )
    parser.add_argument("--json", action="store_true", help="last line: the metrics as JSON")
    add_param_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    exit_cleanly_on_sigterm()
    normal_interrupts()
    if not args.speed > 0:
        fail(f"--speed {args.speed} must be positive", code=2)
    log, params = _read(args)
    from twin.viewing.viewer import export_html

    if args.record:
        check_writable(args.record, "--record")
        print(f"recording: {export_html(log, params, args.record)}")
        return 0
    if args.viewer == "none":
        print(f"{len(log['t'])} rows of {args.log} read; nothing shown (--viewer none)")
        _print_metrics(log, params, args.json)
        return 0
    return _show(log, params, args)


def _read(args):
    """The log and its run's parameters (its context's, then --params and --set); a log that
    cannot be read exits 2, a cut-short last row left out is warned of."""
    try:
        log = read_log(args.log, drop_truncated=args.drop_truncated)
        base = context_params(log.context)
    except (OSError, ValueError) as exc:
        fail(f"cannot replay {args.log!r}: {exc}", code=2)
    params = params_from_args(args, base=base)
    if getattr(log, "dropped_line", None):
        print(
            f"warning: {args.log}: the last row (line {log.dropped_line}) was cut short and "
            "is left out",
            file=sys.stderr,
        )
    return log, params


def _show(log, params, args) -> int:
    """The replay in the meshcat viewer at --speed; Ctrl-C ends it, exit 130."""
    from twin.viewing.viewer import RigScene, open_visualizer, play

    try:
        vis = open_visualizer(args.zmq_url)
    except KeyboardInterrupt:
        return 130
    print(f"viewer: {vis.url()}", flush=True)
    scene = RigScene(vis, params)
    try:
        play(scene, log, args.speed)
    except KeyboardInterrupt:
        return 130
    print(f"replayed {len(log['t'])} rows of {args.log}")
    return 0


def _print_metrics(log, params, as_json: bool) -> None:
    """The run the log's context names, and the log's metrics (controller/metrics.py)."""
    from controller.metrics import compute_metrics

    context = log.context
    if context:
        firmware = context.get("firmware_version")
        print(
            f"run: {context.get('scenario')}, seed {context.get('seed')}, commit "
            f"{context.get('commit')}" + (f", firmware v{firmware}" if firmware else "")
        )
    metrics = compute_metrics(log, params)
    print(format_table(metrics))
    if as_json:
        print_json(metrics)


if __name__ == "__main__":
    raise SystemExit(main())
