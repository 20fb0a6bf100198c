"""Command-line plumbing shared by the scripts: parameter and viewer options, errors, the metrics
table and the exit paths (signal handlers). Entry-point code: it lives beside the scripts, not
in the packages, and the scripts import it as ``cli``."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from controller.overrides import load_params
from controller.params import ParamError, Params, param_fields
from controller.rig import check_state
from controller.scenarios import Scenario


def description(doc: str | None) -> str:
    """A script's ``--help`` description: its docstring's first paragraph, as one line (its
    first line alone stopped mid-sentence in three scripts)."""
    return " ".join((doc or "").split("\n\n")[0].split())


SUPPRESS = argparse.SUPPRESS


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option that takes a value and has a default states it in ``--help``:
    ``(default: X)`` is added where the help does not already say one. (A default of None
    means something the help must say in words: the scenario's start, no file.)"""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        takes_value = action.nargs != 0 and action.option_strings
        if not takes_value or "default" in text or action.default in (None, [], (), SUPPRESS):
            return text
        return f"{text} (default: %(default)s)"


#: The program's name in usage lines: the console command's where one runs the script
#: (scripts/commands.py), else argparse's own (the script's file name).
PROG: str | None = None


class Parser(argparse.ArgumentParser):
    """A script's parser, with ``--config FILE.toml``: a profile of the run's settings (any of
    the command's options: scenario, port, durations, outputs, ``set = ["k=v", ...]``), keyed
    by the long option without its dashes (``reply-timeout`` or ``reply_timeout``). Each value
    is checked as the command line's would be (its type, its choices); an unknown key is an
    error that names the close ones. The command line overrides the profile. Relative paths in
    it are taken from the folder the command runs in, as on the command line."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_argument(
            "--config",
            metavar="FILE.toml",
            help='a TOML profile of this command\'s options (e.g. scenario = "hold", '
            'duration = 20, log = "runs/hold.csv"); the command line overrides it '
            "(default: none)",
        )

    def parse_known_args(self, args=None, namespace=None):
        argv = sys.argv[1:] if args is None else list(args)
        path = None
        for k, word in enumerate(argv):
            if word == "--config" and k + 1 < len(argv):
                path = argv[k + 1]
            elif word.startswith("--config="):
                path = word.partition("=")[2]
        if path is not None and not any(w in ("-h", "--help") for w in argv):
            self._apply_profile(path)
        return super().parse_known_args(argv, namespace)

    def _apply_profile(self, path: str) -> None:
        import difflib
        import tomllib

        try:
            profile = tomllib.loads(Path(path).read_text())
        except OSError as exc:
            self.error(f"--config {path}: cannot read it ({exc.strerror or exc})")
        except tomllib.TOMLDecodeError as exc:
            self.error(f"--config {path}: not TOML ({exc})")
        actions = {a.dest: a for a in self._actions if a.option_strings and a.dest != "help"}
        defaults = {}
        for key, value in profile.items():
            dest = key.replace("-", "_")
            action = actions.get(dest)
            if action is None or dest == "config":
                names = [d.replace("_", "-") for d in actions if d != "config"]
                close = difflib.get_close_matches(key.replace("_", "-"), names, n=3)
                hint = f" (did you mean {', '.join(close)}?)" if close else ""
                self.error(f"--config {path}: {self.prog} has no option --{key}{hint}")
            defaults[dest] = self._profile_value(path, key, action, value)
            action.required = False  # given by the profile; the command line may override
        self.set_defaults(**defaults)

    def _profile_value(self, path: str, key: str, action: argparse.Action, value):
        where = f"--config {path}: {key} = {value!r}"
        if action.nargs == 0:  # a flag
            if not isinstance(value, bool):
                self.error(f"{where} must be true or false")
            return value
        many = action.nargs in ("+", "*") or isinstance(action, argparse._AppendAction)
        if many != isinstance(value, list):
            self.error(f"{where} must be {'a list' if many else 'a single value'}")
        items = value if many else [value]
        out = []
        for item in items:
            if isinstance(item, (dict, list)):
                self.error(f"{where}: a {type(item).__name__} is not an option's value")
            try:
                item = action.type(str(item)) if action.type is not None else str(item)
            except (TypeError, ValueError, argparse.ArgumentTypeError) as exc:
                self.error(f"{where} is not a valid value ({exc})")
            if action.choices is not None and item not in action.choices:
                choices = ", ".join(map(str, action.choices))
                self.error(f"{where} is not one of {choices}")
            out.append(item)
        return out if many else out[0]


def parser_for(doc: str | None) -> argparse.ArgumentParser:
    """The ``argparse`` parser every script starts from: its description (the docstring's first
    paragraph), help that states each option's default, and ``--config`` (:class:`Parser`)."""
    return Parser(prog=PROG, description=description(doc), formatter_class=HelpFormatter)


def add_param_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--params FILE`` and repeatable ``--set key=value``."""
    parser.add_argument(
        "--params",
        metavar="FILE",
        help="TOML file of parameter overrides (default: controller/params.py's values)",
    )
    parser.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one parameter (repeatable), e.g. --set "
        "cart_friction=0.4; --list-params shows them all (default: none)",
    )
    parser.add_argument(
        "--list-params",
        action="store_true",
        help="print every parameter with its unit, default and source, and exit",
    )


def add_viewer_args(
    parser: argparse.ArgumentParser, default: str = "none", what: str = "the run"
) -> None:
    """Add ``--viewer {none,meshcat}`` and ``--zmq-url`` (an already running meshcat server)."""
    parser.add_argument(
        "--viewer",
        choices=["none", "meshcat"],
        default=default,
        help=f"meshcat: watch {what} in a browser",
    )
    parser.add_argument(
        "--zmq-url",
        help="connect to a running meshcat server instead (default: start one on 127.0.0.1)",
    )


def add_scope_arg(parser: argparse.ArgumentParser) -> None:
    """Add ``--scope``: the live scope in the browser (twin/viewing/scope.py)."""
    parser.add_argument(
        "--scope",
        action="store_true",
        help="plot x, theta, u and the mode live in the browser (a Bokeh server on "
        "127.0.0.1; beside the 3D view with --viewer meshcat; the run is paced to real time)",
    )


def start_scope(params: Params, shadow=None, viewer=None):
    """The live scope's loop observer (its server runs in its own process, off the loop's
    path); prints its URL. ``viewer``: the 3D viewer's observer, shown beside it."""
    from twin.viewing.scope import start_scope as start

    try:
        scope = start(params, shadow_rig=shadow, viewer_url=getattr(viewer, "url", None))
    except RuntimeError as exc:
        fail(f"{exc}; run without --scope")
    print(f"scope: {scope.url}", flush=True)
    return scope


def add_scheduler_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scheduler",
        metavar="tcp://HOST:8786",
        help="run the sweep's chunks on this Dask cluster (or local:N for N local worker "
        "processes); by default in this process (twin/studies/sweep.py)",
    )


@contextlib.contextmanager
def open_cluster(scheduler: str | None, threads_per_worker: int = 1):
    """twin.studies.sweep.cluster, with a clear exit 2 if the scheduler is wrong or unreachable."""
    from twin.studies import sweep

    with contextlib.ExitStack() as stack:
        try:
            client = stack.enter_context(sweep.cluster(scheduler, threads_per_worker))
        except (RuntimeError, ValueError) as exc:
            fail(str(exc), code=2)
        yield client


def add_policy_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policy",
        metavar="MODULE:CALLABLE",
        help="run this policy (obs [x, x_dot, theta, theta_dot] -> V) in place of the "
        "scenario's laws, inside the voltage cap and the rail braking; e.g. "
        "mypkg.policies:balance or runs/learnt_policy.py:policy (controller/policy.py) "
        "(default: the scenario's laws)",
    )


def policy_from_args(args: argparse.Namespace, params: Params):
    """The shielded controller of ``--policy``, or None without it; a bad spec exits 2."""
    if not args.policy:
        return None
    from controller.policy import load_policy, shielded

    try:
        return shielded(load_policy(args.policy), params)
    except ValueError as exc:
        fail(str(exc), code=2)


def params_from_args(
    args: argparse.Namespace, scenario: Scenario | None = None, base: Params | None = None
) -> Params:
    """The run's parameters: the defaults (or ``base``), the ``scenario``'s settings (its
    fallback), then ``--params`` and ``--set``; prints a clear error and exits 2 on bad
    input."""
    if getattr(args, "list_params", False):
        print(params_table())
        raise SystemExit(0)
    try:
        base = scenario.base_params() if scenario is not None else base
        return load_params(args.params, args.set, base)
    except ParamError as exc:
        fail(f"bad parameter: {exc}", code=2)


def params_table() -> str:
    """Every parameter: name, default, unit and source, one a line."""
    lines = []
    for name, f in param_fields().items():
        default = f"{f.default:.6g}" if isinstance(f.default, float) else str(f.default)
        lines.append(f"{name:20s} {default:>10} {f.metadata['unit']:9s} {f.metadata['source']}")
    return "\n".join(lines)


def parse_state(text: str, params: Params | None = None) -> tuple[float, float, float, float]:
    """Parse ``X,XDOT,THETA,THETADOT`` (m, m/s, rad, rad/s) for ``--init``; with ``params``,
    also check that the cart starts on the rail."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        fail(
            f"--init {text!r} must be four finite numbers X,XDOT,THETA,THETADOT "
            "(m, m/s, rad, rad/s), e.g. --init 0,0,2.6,0",
            code=2,
        )
    if params is not None:
        try:
            check_state(values, params)
        except ValueError as exc:
            fail(f"--init {text!r}: {exc}", code=2)
    return values  # type: ignore[return-value]


def check_writable(path: str | None, option: str) -> None:
    """Before a run starts: fail with a clear error if ``path`` (for ``option``) cannot be
    written, so that no run's result is lost at its end. Creates missing parent folders."""
    if path is None:
        return
    target = Path(path)
    try:
        if target.is_dir():
            raise IsADirectoryError(f"{path} is a folder")
        for parent in target.parents:
            if parent.exists():
                if not parent.is_dir():
                    raise NotADirectoryError(f"{parent} is a file, not a folder")
                break
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=target.parent):
            pass
        if target.exists() and not os.access(target, os.W_OK):
            raise PermissionError(f"{path} is read-only")
    except OSError as exc:
        fail(
            f"{option} {path!r} cannot be written ({exc.strerror or exc}); give a path in a "
            "folder you can write to",
            code=2,
        )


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


def quiet_startup_interrupts(what: str) -> None:
    """Until :func:`normal_interrupts`, Ctrl-C exits at once with one line (code 130) instead
    of a traceback from whatever import or set-up it lands in. Only for the start-up, before
    anything is driven or written: ``what`` says what had not started yet."""

    def handler(signum, frame):
        print(f"error: interrupted by Ctrl-C during start-up; {what}", file=sys.stderr, flush=True)
        os._exit(130)

    signal.signal(signal.SIGINT, handler)


def normal_interrupts() -> None:
    """From here on Ctrl-C raises KeyboardInterrupt, which the run's safe stop handles; it is
    also recorded, so the loop stops one period later if a native call swallowed it
    (controller.interrupts)."""
    from controller import interrupts

    interrupts.install()


def run_main(body, args: argparse.Namespace, interrupted: str) -> int:
    """Run a script's ``body(args)`` with the exit paths the scripts share: SIGTERM exits
    cleanly, Ctrl-C raises KeyboardInterrupt (a run's safe stop handles it), and a Ctrl-C that
    lands outside a run is one line, exit 130, saying ``interrupted``."""
    exit_cleanly_on_sigterm()
    normal_interrupts()
    try:
        return body(args)
    except KeyboardInterrupt:
        fail(f"interrupted by Ctrl-C {interrupted}", code=130)


def exit_cleanly_on_sigterm() -> None:
    """Turn SIGTERM into SystemExit, so that the loop's safe stop, the log flush and atexit
    clean-ups (e.g. the meshcat server) also run when the process is terminated."""

    def handler(signum, frame):
        raise SystemExit(143)

    signal.signal(signal.SIGTERM, handler)
