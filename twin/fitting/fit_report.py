"""What an identification gives and how it is reported: the :class:`Fit` of one model
structure, the choice between structures, the misfit warning and the ``--params`` TOML.

twin/fitting/identify.py makes the fits; scripts/identify.py and scripts/commission.py report them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.encoder import x_metres
from controller.metrics import travel_warning
from controller.params import Params
from controller.randomise import fit_line

#: The RMS residual (counts) of perfect quantisation of a continuous signal.
QUANTISATION_FLOOR = 1.0 / math.sqrt(12.0)


def travel_warnings(logs: Sequence, params: Params) -> list[str]:
    """:func:`travel_warning` of each log (twin.fitting.identify.RigLog: its name and cart counts)
    that hardly moved the cart."""
    said = (travel_warning(log.name, x_metres(np.asarray(log.x_counts), params)) for log in logs)
    return [w for w in said if w is not None]


@dataclass
class Fit:
    """A fitted structure: its values, 95 % intervals, correlations and residuals."""

    structure: str
    names: tuple[str, ...]
    values: dict[str, float]
    intervals: dict[str, float]  # +/- half-width, 95 %
    correlation: np.ndarray
    train_rms: float  # counts
    validation_rms: float  # counts
    logs: tuple[str, ...] = ()
    unidentified: list[str] = field(default_factory=list)

    def params(self, base: Params) -> Params:
        """``base`` with the fitted values (a map's knots as the list parameter)."""
        return assign(base, self.values)


def split_name(name: str) -> tuple[str, int | None]:
    """A fitted name's parameter and knot: ``rack_friction_map[3]`` gives
    (``rack_friction_map``, 3), a plain name (name, None)."""
    field_name, bracket, index = name.partition("[")
    return field_name, int(index.rstrip("]")) if bracket else None


def assign(base: Params, values: dict[str, float]) -> Params:
    """``base`` with ``values``, where ``field[k]`` is knot k of a list parameter
    (``rack_friction_map[3]``). A fit of the rack's map as absolute levels (cart_friction not
    among ``values``) is written as cart_friction = the knots' mean and the map as each knot
    less it, the form controller/params.py documents."""
    plain, knots = {}, {}
    for name, value in values.items():
        field_name, knot = split_name(name)
        if knot is not None:
            knots.setdefault(field_name, {})[knot] = float(value)
        else:
            plain[name] = value
    for field_name, by_index in knots.items():
        levels = [by_index.get(k, 0.0) for k in range(max(by_index) + 1)]
        if field_name == "rack_friction_map" and "cart_friction" not in plain:
            mean = float(np.mean(levels))
            plain["cart_friction"] = max(mean, 0.0)
            levels = [v - plain["cart_friction"] for v in levels]
        plain[field_name] = tuple(levels)
    return base.replace(**plain)


#: A richer structure is chosen only when its validation residual beats a simpler one's by
#: more than this share (else the extra term is fitting the noise).
PARSIMONY = 0.02


#: A best validation residual past this many quantisation floors means the model misses
#: something the logs show (0.5 counts of sensor noise alone gives 2 floors).
MISFIT_FLOORS = 3.0


#: Commissioning fails a best fit past this many quantisation floors: it is not this rig's
#: twin. Physics inside the menu, on logs of a real-time line with its timing jitter, left
#: 8-29 floors (emulator logs over a pty; 10 in this project's end-to-end run), physics outside
#: it 147-1479 (a rippled rack, a gain by direction). Between MISFIT_FLOORS and this the fit
#: passes with the misfit warning on screen.
FAIL_FLOORS = 50.0


def misfit(best: Fit) -> str | None:
    """What to say when even the best structure leaves far more than the floor, else None."""
    ratio = best.validation_rms / QUANTISATION_FLOOR
    if ratio <= MISFIT_FLOORS:
        return None
    return (
        f"the best structure ({best.structure}) leaves {best.validation_rms:.2f} counts RMS, "
        f"{ratio:.0f}x the quantisation floor: the model misses something these logs show. "
        "Try the structures direction (a drive gain that differs by direction) and rack "
        "(friction that varies along the rail: an eccentric pinion, tight spots; with logs "
        "that travel the rail, ramp), --rod (a rod other than 0.06 kg, 0.6 m), or check the "
        "logs (a rod that was still swinging at the start, a cart that hit an end stop)"
    )


def choose(fits: Sequence[Fit]) -> Fit:
    """The structure to write: of those whose validation residual is within PARSIMONY of the
    least, the one with the fewest parameters (the first of equals, in STRUCTURES order)."""
    least = min(f.validation_rms for f in fits)
    return min(
        (f for f in fits if f.validation_rms <= least * (1 + PARSIMONY)),
        key=lambda f: len(f.names),
    )


def to_toml(fits: Sequence[Fit], best: Fit) -> str:
    """Flat ``key = value`` lines of ``best`` (keys as in controller/params.py), with each
    value's interval and the logs it came from as comments, and the other structures'
    residuals."""
    lines = [
        f"# identified by scripts/identify.py: structure {best.structure!r} from "
        f"{', '.join(best.logs)}",
        f"# residual RMS: train {best.train_rms:.3f} counts, validation "
        f"{best.validation_rms:.3f} counts (quantisation floor {QUANTISATION_FLOOR:.3f})",
    ]
    for other in fits:
        lines.append(f"#   {other.structure:9s} validation {other.validation_rms:.3f} counts")
    if best.unidentified:
        lines.append(f"# not identified by these logs: {'; '.join(best.unidentified)}")
    if warning := misfit(best):
        lines.append(f"# WARNING: {warning}")
    listed = False
    for name in best.names:
        if "[" not in name:
            lines.append(fit_line(name, best.values[name], best.intervals[name]))
        elif not listed:  # the rack's map: its level and knots, as Fit.params writes them
            listed = True
            p = best.params(Params())
            knots = [n for n in best.names if "[" in n]
            widths = ", ".join(f"{best.intervals[n]:.2g}" for n in knots)
            lines.append(f"cart_friction = {p.cart_friction!r}  # the knots' mean level")
            lines.append(f"# rack_friction_map knots +/- {widths} N (95 %)")
            lines.append(f"rack_friction_map = [{', '.join(repr(v) for v in p.rack_friction_map)}]")
    how = "the profile of the fit's cost over the physics-step grid"
    lines.append(fit_line("latency", best.values["latency"], best.intervals["latency"], how))
    return "\n".join(lines) + "\n"


def table(fits: Sequence[Fit]) -> str:
    """The printed table of the fits: a line a structure with its train and validation
    residuals (counts RMS) and each value with its 95 % interval (the units of
    controller/params.py; the latency in ms)."""
    lines = [f"{'structure':10s} {'train RMS':>10s} {'valid RMS':>10s}  values (95 % interval)"]
    for f in fits:
        values = ", ".join(f"{n} {f.values[n]:.4g} ±{f.intervals[n]:.2g}" for n in f.names)
        lines.append(
            f"{f.structure:10s} {f.train_rms:10.3f} {f.validation_rms:10.3f}  {values}, "
            f"latency {f.values['latency'] * 1e3:g} ±{f.intervals['latency'] * 1e3:.2g} ms"
        )
    return "\n".join(lines)
