"""The run log: one row per control period, kept in memory and optionally streamed to CSV.

Columns (SI units):
    t, x, x_dot, theta, theta_dot   the true state at the sample time, where the rig knows it
                                    (the twin); NaN on the real rig
    x_meas, theta_meas              what the PC computed from the counts (m, rad)
    x_dot_est, theta_dot_est        the PC's finite-difference velocities (m/s, rad/s)
    u_cmd                           what the controller asked for (V)
    u                               the volts actually applied after clipping and PWM
                                    quantisation; they take effect ``latency`` after t and hold
                                    for one control period
    mode                            the controller's active mode (lqr, swingup, brake, ...)
    x_counts, theta_counts, mcu_time_us, flags
                                    the raw reading
    period                          the loop's period index, 0, 1, 2, ...
followed by any rig-specific columns (the serial rig adds rtt_ms, period_ms, ...).

Every log carries its context (:func:`run_context`: the parameters, the seed, the scenario,
the project's commit and, on the rig, the firmware's version and ``pwm_levels``). A CSV log
``run.csv`` keeps it beside it, in ``run.context.json`` (:func:`context_path`): inside, a line
above the header would break every CSV reader that takes line 1 as the header (csv.DictReader,
pandas, spreadsheets). Beside ``run.csv`` a log also writes ``run.mcap``
(:class:`controller.mcaplog.McapLog`): the same rows as JSON messages on the topic ``/rig``,
and the context as the MCAP metadata record ``context``, so that Foxglove and PlotJuggler open
a run as it is. The CSV is written row by row as the run goes (a run killed keeps every row
there); the MCAP is written when the log is closed, from the rows in memory, so the control
loop pays nothing for it. :func:`read_log` reads either.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np


class Row(NamedTuple):
    """One logged period; the fields are the columns above, then the rig's own values.

    For a batch of twins every field holds an array, one element a rig.
    """

    t: Any
    x: Any
    x_dot: Any
    theta: Any
    theta_dot: Any
    x_meas: Any
    theta_meas: Any
    x_dot_est: Any
    theta_dot_est: Any
    u_cmd: Any
    u: Any
    mode: Any
    x_counts: Any
    theta_counts: Any
    mcu_time_us: Any
    flags: Any
    period: int
    extra: tuple = ()


BASE_COLUMNS = Row._fields[:-1]
NAN = math.nan


def context_path(path: str | Path) -> Path:
    """Where the context of the CSV log ``path`` is kept: ``run.csv`` -> ``run.context.json``."""
    path = Path(path)
    return path.with_name(path.stem + ".context.json")


#: The project's root (the checkout this module runs from), for the commit in a context.
ROOT = Path(__file__).resolve().parent.parent


def project_commit() -> str:
    """The commit of the checkout the code runs from, with ``+dirty`` when files differ from
    it; ``unknown`` outside a git checkout (an installed copy)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def run_context(params, scenario: str, seed: int | None, **more) -> dict:
    """A log's context: ``scenario``, ``seed``, every parameter of ``params`` (SI, as
    controller/params.py names them), the project's commit, and ``more`` (on the rig:
    ``port``, ``firmware_version``, ``pwm_levels``, ``loop``). JSON-serialisable."""
    values = {
        f.name: list(v) if isinstance(v := getattr(params, f.name), tuple) else v
        for f in dataclasses.fields(params)
    }
    return {
        "scenario": scenario,
        "seed": seed,
        "commit": project_commit(),
        "params": values,
        **more,
    }


def context_params(context: dict):
    """The parameters a log's context names (controller.params.Params, checked), or None for a
    log without them. Raises ValueError (ParamError) on a value the parameters refuse."""
    from controller.params import Params

    values = context.get("params") if context else None
    if not values:
        return None
    return Params(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


class RunLog:
    """Rows of a run; ``path`` (optional) receives them as CSV as they arrive, and its
    ``.mcap`` beside it the same rows as MCAP (``mcap=False``: no MCAP).

    The rig-specific columns are the keys of the first reading's ``extra`` (the loop passes
    them with the first row); the CSV header is written with that row, after the ``context``
    (a dict, :func:`run_context`; it may be filled in until the first row, as the rig's
    firmware version is known only once connected). ``keep`` names the columns held in memory
    (all by default): a long batched run keeps only what its metrics read.
    """

    def __init__(
        self,
        path: str | Path | None = None,
        keep: Sequence[str] | None = None,
        context: dict | None = None,
        mcap: bool = True,
    ) -> None:
        self.path = Path(path) if path is not None else None
        self.context: dict = dict(context or {})
        self.columns = BASE_COLUMNS
        self.rows: list[tuple] = []
        self._keep = None if keep is None else tuple(keep)
        self._index: tuple[int, ...] | None = None
        self._fh: IO[str] | None = None
        self._writer = None
        self._mcap = None
        self._started = False
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", newline="")
            self._writer = csv.writer(self._fh)
            if mcap:
                from controller.mcaplog import McapLog

                self._mcap = McapLog(self.path.with_suffix(".mcap"))

    def append(self, row: Row, extra_columns: Sequence[str] = ()) -> None:
        """Add one row; ``extra_columns`` names the values of ``row.extra``."""
        if not self.rows:
            self._start(tuple(extra_columns))
        flat = (*row[:-1], *row.extra)
        self.rows.append(flat if self._index is None else tuple(flat[i] for i in self._index))
        if self._writer is not None:
            self._writer.writerow(flat)

    def _start(self, extra_columns: tuple[str, ...]) -> None:
        all_columns = BASE_COLUMNS + extra_columns
        if self._keep is not None:
            unknown = sorted(set(self._keep) - set(all_columns))
            if unknown:
                raise ValueError(f"cannot keep unknown log columns {unknown}")
            self._index = tuple(all_columns.index(c) for c in self._keep)
        self.columns = all_columns if self._keep is None else self._keep
        self._write_head(all_columns)

    def _write_head(self, columns: Sequence[str]) -> None:
        self._started = True
        if self._writer is not None:
            if self.context:
                text = json.dumps(_plain(self.context), indent=1)
                context_path(self.path).write_text(text + "\n")
            self._writer.writerow(columns)

    def flush(self) -> None:
        """Push everything written so far to disk (the CSV; the MCAP is written at close)."""
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()

    def close(self) -> None:
        """Flush and close the CSV file, then write the MCAP beside it from the rows in
        memory, off the control loop's path (the rows stay in memory)."""
        if not self._started and self._fh is not None and not self._fh.closed:
            self._write_head(self.columns)  # an empty run still has a header
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()
            self._fh.close()
        if self._mcap is not None:
            mcap, self._mcap = self._mcap, None  # once, whatever close is called again
            mcap.write(self.columns, self.rows, _plain(self.context))

    def __len__(self) -> int:
        return len(self.rows)

    def column(self, name: str) -> np.ndarray:
        """One column as an array (float, or str for ``mode``); shape (periods,) for one rig,
        (periods, rigs) for a batch."""
        i = self.columns.index(name)
        values = [r[i] for r in self.rows]
        return np.array(values, dtype=object if name == "mode" else float)

    def arrays(self) -> dict[str, np.ndarray]:
        """All columns as arrays, keyed by name."""
        return {name: self.column(name) for name in self.columns}


def _plain(value):
    """``value`` as strict JSON holds it: NaN and infinities as None, tuples as lists."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _plain(value.item())
    return value


class LogArrays(dict):
    """The arrays of a log keyed by column name, with the log's :attr:`context` (a dict,
    :func:`run_context`; empty for a log that carries none, as older logs)."""

    context: dict = {}
    dropped_line: int | None = None


class TruncatedLog(LogArrays):
    """The arrays of a log whose last row was cut short (a run killed mid-write); that row is
    left out, and :attr:`dropped_line` says which line of the file it was."""


def read_log(path: str | Path, drop_truncated: bool = False) -> LogArrays:
    """Read a log written by :class:`RunLog`, CSV or MCAP (by its ``.mcap`` suffix), into
    arrays keyed by column name, with its context (:attr:`LogArrays.context`).

    A last row cut short (the run was killed while writing it) raises ValueError, or with
    ``drop_truncated`` is left out: the result is then a :class:`TruncatedLog` that names the
    line. Any other malformed row, a missing header or a log without rows raises ValueError
    naming the line and the problem.
    """
    if Path(path).suffix.lower() == ".mcap":
        from controller.mcaplog import read_mcap

        columns, context, cut = read_mcap(path, drop_truncated)
        out = TruncatedLog(columns) if cut else LogArrays(columns)
        out.context = context
        return out
    name = str(path)
    context: dict = {}
    beside = context_path(path)
    if beside.is_file():
        try:
            context = json.loads(beside.read_text())
        except ValueError as exc:
            raise ValueError(
                f"the context of log {name!r}, {beside}, is not JSON ({exc})"
            ) from None
    with Path(path).open(newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise ValueError(f"log {name!r} is empty; expected a CSV header") from None
        except csv.Error as exc:
            raise ValueError(f"log {name!r} is not a CSV file ({exc})") from None
        rows = list(reader)
    if "t" not in header or "mode" not in header:
        raise ValueError(f"log {name!r} has no 't'/'mode' columns; is it a run log?")
    out = _rows_to_arrays(name, header, rows, drop_truncated)
    out.context = context
    return out


def _rows_to_arrays(
    name: str, header: Sequence[str], rows: list, drop_truncated: bool
) -> LogArrays:
    """The columns of ``rows`` (lists of CSV fields) as arrays."""
    out = LogArrays()
    if rows and len(rows[-1]) != len(header):
        if not drop_truncated:
            raise ValueError(
                f"log {name!r} line {len(rows) + 1} is cut short (the run was "
                "stopped while writing it); add --drop-truncated to use the "
                "complete rows before it"
            )
        rows.pop()
        out = TruncatedLog()
        out.dropped_line = len(rows) + 2
    if not rows:
        raise ValueError(
            f"log {name!r} has a header but no complete row; the run logged nothing to replay"
        )
    for k, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(
                f"log {name!r} line {k + 2} has {len(row)} fields, the header "
                f"{len(header)}; the file is damaged"
            )
    for i, column in enumerate(header):
        values = [r[i] for r in rows]
        if column == "mode":
            out[column] = np.array(values, dtype=object)
            continue
        try:
            out[column] = np.array([float(v) if v != "" else NAN for v in values])
        except ValueError as exc:
            raise ValueError(
                f"log {name!r} column {column!r} has a value that is not a number ({exc})"
            ) from None
    return out
