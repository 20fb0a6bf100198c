"""Parameter overrides: from a TOML file (``--params FILE``) and from ``--set key=value``.

:func:`load_params` applies them in that order to the defaults of controller.params and
validates the result; any bad key or value raises ParamError naming the key, the value and the
allowed range.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from controller.params import ParamError, Params, param_fields, range_text


def _convert(f: dataclasses.Field, value: Any) -> Any:
    """Convert a TOML or command-line value to the field's type, or raise ParamError."""
    if f.metadata["choices"]:
        return str(value)
    if f.default == ():  # a list of numbers: a TOML array, or "a,b,c" on the command line
        items = value.split(",") if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)):
            items = [items]
        out = []
        for k, item in enumerate(items):
            if isinstance(item, str):
                if not item.strip():
                    continue
                try:
                    item = float(item)
                except ValueError:
                    raise ParamError(
                        f"{f.name}[{k}] = {item!r} is not a number; give knots (N) as 0,0.2,0"
                    ) from None
            is_int = isinstance(item, int) and not isinstance(item, bool)
            out.append(float(item) if is_int else item)
        return tuple(out)
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ParamError(
                f"{f.name} = {value!r} is not a number; allowed range "
                f"{range_text(f.metadata)} {f.metadata['unit']}"
            ) from None
    if f.type in ("int", int) and isinstance(value, float):
        if not value.is_integer():
            raise ParamError(
                f"{f.name} = {value!r} must be a whole number; allowed range "
                f"{range_text(f.metadata)}"
            )
        value = int(value)
    return value


def with_overrides(base: Params, overrides: Mapping[str, Any]) -> Params:
    """A copy of ``base`` with ``overrides`` applied; unknown keys and bad values raise."""
    fields = param_fields()
    changes = {}
    for key, value in overrides.items():
        if key not in fields:
            close = [n for n in fields if key.split("_")[0] in n][:5]
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ParamError(f"unknown parameter {key!r}{hint}; see README.md for the list")
        changes[key] = _convert(fields[key], value)
    return dataclasses.replace(base, **changes)


def parse_set_args(items: Iterable[str]) -> dict[str, str]:
    """Parse ``key=value`` strings from ``--set`` into a dict, raising on a malformed item."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ParamError(
                f"--set {item!r} is not of the form key=value, e.g. --set cart_friction=0.4"
            )
        out[key.strip()] = value.strip()
    return out


def read_params_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML parameter file (flat ``key = value`` pairs; tables are flattened)."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ParamError(f"parameter file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParamError(f"parameter file {str(path)!r} is not valid TOML: {exc}") from None
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            flat.update(value)
        else:
            flat[key] = value
    return flat


def load_params(
    params_file: str | Path | None = None, sets: Iterable[str] = (), base: Params | None = None
) -> Params:
    """Defaults, then the TOML file, then ``--set`` items; validated. Raises ParamError."""
    params = base or Params()
    if params_file is not None:
        params = with_overrides(params, read_params_file(params_file))
    return with_overrides(params, parse_set_args(sets))
