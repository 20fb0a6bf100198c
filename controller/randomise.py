"""Domain randomisation: parameter ranges, drawn anew for each episode, seeded.

A randomisation file is flat TOML, keys as in controller/params.py:

    fraction = 0.1                       # +/- 10 % of the nominal value of each key in `vary`
    vary = ["rod_mass", "motor_damping"]
    cart_friction = [0.9, 1.5]           # or an explicit [low, high] range, in the key's unit

``fit = "rigs/lab1.toml"`` takes the 95 % intervals that scripts/identify.py wrote as comments
(``key = value  # +/- d (95 %)``) as ranges; an explicit range or ``vary`` wins over a fit's.
A draw is uniform in each range, the keys in sorted order from one numpy Generator, so the same
seed gives the same parameters.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import numpy as np

from controller.params import ParamError, Params, param_fields

_FIT_LINE = re.compile(r"^(\w+)\s*=\s*([-+0-9.eE]+)\s*#\s*\+/-\s*([0-9.eE+-]+)\s*\(95 %[,)]")


def fit_line(name: str, value: float, half: float, how: str = "") -> str:
    """A fitted value and its 95 % half-width (the value's unit) as a fit's TOML writes it
    (twin.fitting.fit_report.to_toml) and :func:`fit_intervals` reads it back: the one home of
    the format. ``how`` says how the interval was computed, inside the comment."""
    return f"{name} = {value!r}  # +/- {half:.3g} (95 %{', ' + how if how else ''})"


@dataclasses.dataclass(frozen=True)
class Randomisation:
    """Uniform ranges (low, high) per parameter name, in the parameter's unit."""

    ranges: tuple[tuple[str, float, float], ...]

    def __post_init__(self) -> None:
        fields = param_fields()
        for name, low, high in self.ranges:
            if name not in fields or fields[name].type not in ("float", float):
                raise ParamError(f"cannot randomise {name!r}: not a numeric parameter")
            if not low <= high:
                raise ParamError(f"range of {name}: low {low} > high {high}")

    def draw(self, params: Params, rng: np.random.Generator) -> Params:
        """``params`` with each ranged parameter drawn uniformly from its range."""
        changes = {name: float(rng.uniform(low, high)) for name, low, high in self.ranges}
        return params.replace(**changes)


def load_randomisation(path: str | Path, params: Params | None = None) -> Randomisation:
    """The :class:`Randomisation` a file describes (see the module's docstring), the
    fractions taken of ``params`` (the defaults if None). Raises ParamError on a bad file."""
    params = params if params is not None else Params()
    path = Path(path)
    try:
        table = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ParamError(f"randomisation file {path}: {exc}") from exc
    ranges: dict[str, tuple[float, float]] = {}
    if "fit" in table:
        ranges.update(fit_intervals(path.parent / table.pop("fit")))
    fraction = float(table.pop("fraction", 0.0))
    for name in table.pop("vary", []):
        nominal = getattr(params, name, None)
        if not isinstance(nominal, float):
            raise ParamError(f"{path}: cannot vary {name!r}: not a numeric parameter")
        ranges[name] = tuple(sorted((nominal * (1 - fraction), nominal * (1 + fraction))))
    for name, value in table.items():
        if not (isinstance(value, list) and len(value) == 2):
            raise ParamError(f"{path}: {name} = {value!r}: give a range [low, high]")
        ranges[name] = (float(value[0]), float(value[1]))
    return Randomisation(tuple((n, *ranges[n]) for n in sorted(ranges)))


def fit_intervals(path: str | Path) -> dict[str, tuple[float, float]]:
    """The 95 % intervals of a fit written by scripts/identify.py, as (low, high) ranges."""
    out = {}
    for line in Path(path).read_text().splitlines():
        m = _FIT_LINE.match(line)
        if m:
            value, half = float(m.group(2)), float(m.group(3))
            out[m.group(1)] = (value - half, value + half)
    return out
