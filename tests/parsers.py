"""Every script's command-line options, as its own parser holds them: ``python -m
tests.parsers scripts/sim.py ...`` prints a JSON object, for each script the list of its
options (the option strings, whether it takes a value, is required, its help as ``--help``
renders it). Each script runs as ``__main__`` up to the point where it parses its command
line, and stops there (argparse's parse_args is replaced by one that hands back the parser),
so what is read is the parser the script really builds, not its source."""

from __future__ import annotations

import argparse
import json
import runpy
import sys
from pathlib import Path


class _Parsed(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        super().__init__("parsed")
        self.parser = parser


def _stop(self, *args, **kwargs):
    raise _Parsed(self)


def options(script: Path) -> list[dict]:
    """The options of ``script``'s parser, without -h."""
    saved = sys.path[:], sys.argv[:], dict(sys.modules)
    sys.path.insert(0, str(script.parent.resolve()))
    sys.argv[:] = [str(script)]
    parse, known = argparse.ArgumentParser.parse_args, argparse.ArgumentParser.parse_known_args
    argparse.ArgumentParser.parse_args = argparse.ArgumentParser.parse_known_args = _stop
    try:
        runpy.run_path(str(script), run_name="__main__")
    except _Parsed as done:
        parser = done.parser
    else:
        raise RuntimeError(f"{script} never parsed its command line")
    finally:
        argparse.ArgumentParser.parse_args, argparse.ArgumentParser.parse_known_args = parse, known
        sys.path[:], sys.argv[:] = saved[0], saved[1]
    formatter = parser._get_formatter()
    out = []
    for action in parser._actions:
        if not action.option_strings or isinstance(action, argparse._HelpAction):
            continue
        shown = formatter._expand_help(action) if action.help else ""
        out.append(
            {
                "options": list(action.option_strings),
                "takes_value": action.nargs != 0,
                "required": bool(action.required),
                "help": shown,
            }
        )
    return out


if __name__ == "__main__":
    print(json.dumps({path: options(Path(path)) for path in sys.argv[1:]}))
