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
"""

from __future__ import annotations

import csv
import math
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


class RunLog:
    """Rows of a run; ``path`` (optional) receives them as CSV as they arrive.

    The rig-specific columns are the keys of the first reading's ``extra`` (the loop passes
    them with the first row); the CSV header is written with that row. ``keep`` names the
    columns held in memory (all by default): a long batched run keeps only what its metrics
    read.
    """

    def __init__(self, path: str | Path | None = None, keep: Sequence[str] | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.columns = BASE_COLUMNS
        self.rows: list[tuple] = []
        self._keep = None if keep is None else tuple(keep)
        self._index: tuple[int, ...] | None = None
        self._fh: IO[str] | None = None
        self._writer = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", newline="")
            self._writer = csv.writer(self._fh)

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
        if self._writer is not None:
            self._writer.writerow(all_columns)

    def flush(self) -> None:
        """Push everything written so far to disk."""
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()

    def close(self) -> None:
        """Flush and close the CSV file (the rows stay in memory)."""
        if self._writer is not None and not self.rows and not self._fh.closed:
            self._writer.writerow(self.columns)  # an empty run still has a header
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()
            self._fh.close()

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


class TruncatedLog(dict):
    """The arrays of a log whose last row was cut short (a run killed mid-write); that row is
    left out, and :attr:`dropped_line` says which line of the file it was."""

    dropped_line: int | None = None


def read_log(path: str | Path, drop_truncated: bool = False) -> dict[str, np.ndarray]:
    """Read a CSV log written by :class:`RunLog` into arrays keyed by column name.

    A last row cut short (the run was killed while writing it) raises ValueError, or with
    ``drop_truncated`` is left out: the result is then a :class:`TruncatedLog` that names the
    line. Any other malformed row, a missing header or a log without rows raises ValueError
    naming the line and the problem.
    """
    name = str(path)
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
    out: dict[str, np.ndarray] = {}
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
