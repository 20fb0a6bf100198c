"""Command-line plumbing shared by the scripts: parameter options, errors, the metrics table."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from collections.abc import Sequence

from controller.overrides import load_params
from controller.params import ParamError, Params, param_fields


def add_param_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--params FILE`` and repeatable ``--set key=value``."""
    parser.add_argument("--params", metavar="FILE", help="TOML file of parameter overrides")
    parser.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                        help="override one parameter (repeatable), e.g. --set "
                             "cart_friction=0.4; --list-params shows them all")
    parser.add_argument("--list-params", action="store_true",
                        help="print every parameter with its unit, default and source, and exit")


def add_viewer_args(parser: argparse.ArgumentParser, default: str = "none",
                    what: str = "the run") -> None:
    """Add ``--viewer {none,meshcat}`` and ``--zmq-url`` (an already running meshcat server)."""
    parser.add_argument("--viewer", choices=["none", "meshcat"], default=default,
                        help=f"meshcat: watch {what} in a browser")
    parser.add_argument("--zmq-url", help="connect to a running meshcat server instead")


def params_from_args(args: argparse.Namespace) -> Params:
    """The run's parameters; prints a clear error and exits 2 on bad input."""
    if getattr(args, "list_params", False):
        print(params_table())
        raise SystemExit(0)
    try:
        return load_params(args.params, args.set)
    except ParamError as exc:
        fail(f"bad parameter: {exc}", code=2)


def params_table() -> str:
    """Every parameter: name, default, unit and source, one a line."""
    lines = []
    for name, f in param_fields().items():
        default = f"{f.default:.6g}" if isinstance(f.default, float) else str(f.default)
        lines.append(f"{name:20s} {default:>10} {f.metadata['unit']:9s} {f.metadata['source']}")
    return "\n".join(lines)


def parse_state(text: str) -> tuple[float, float, float, float]:
    """Parse ``X,XDOT,THETA,THETADOT`` (m, m/s, rad, rad/s) for ``--init``."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        fail(f"--init {text!r} must be four finite numbers X,XDOT,THETA,THETADOT "
             "(m, m/s, rad, rad/s), e.g. --init 0,0,2.6,0", code=2)
    return values  # type: ignore[return-value]


def fail(message: str, code: int = 1) -> None:
    """Print ``error: message`` to stderr and exit with ``code`` (no traceback)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def format_table(metrics: dict, keys: Sequence[str] | None = None) -> str:
    """A two-column table of metrics for people."""
    keys = list(keys or metrics)
    width = max(len(k) for k in keys)
    out = []
    for k in keys:
        v = metrics[k]
        if isinstance(v, float):
            v = f"{v:.4g}"
        elif isinstance(v, list):
            v = "[" + ", ".join(f"{x:.5g}" for x in v) + "]"
        out.append(f"{k:<{width}}  {v}")
    return "\n".join(out)


def print_json(metrics: dict) -> None:
    """Print the metrics as one JSON line (the last line of stdout)."""
    print(json.dumps(metrics), flush=True)


def exit_cleanly_on_sigterm() -> None:
    """Turn SIGTERM into SystemExit, so that the loop's safe stop, the log flush and atexit
    clean-ups (e.g. the meshcat server) also run when the process is terminated."""
    def handler(signum, frame):
        raise SystemExit(143)

    signal.signal(signal.SIGTERM, handler)
