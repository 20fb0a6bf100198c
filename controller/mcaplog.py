"""A run log as MCAP (https://mcap.dev), the container Foxglove and PlotJuggler open as it is.

One channel, ``/rig``: a JSON message a control period, whose fields are the log's columns
(controller/runlog.py; SI units; NaN as null), described by a JSON Schema (``jsonschema``
encoding) named ``cartpole_twin.LogRow``; the column order is in the channel's metadata
``columns``. A message's log time is the wall time the log started plus its ``t``, in ns.
The run's context (controller.runlog.run_context) is the metadata record ``context``: each of
its keys, its value as JSON text.

Written with the ``mcap`` library (Foxglove's own), read back with it by :func:`read_mcap`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

#: The topic, schema name and metadata record name of a log.
TOPIC, SCHEMA, CONTEXT = "/rig", "cartpole_twin.LogRow", "context"


def _schema(columns: Sequence[str]) -> bytes:
    props = {
        c: {"type": "string"} if c == "mode" else {"type": ["number", "null"]} for c in columns
    }
    return json.dumps(
        {
            "title": SCHEMA,
            "description": "one control period of a cartpole-twin run log (SI units)",
            "type": "object",
            "properties": props,
        }
    ).encode()


def _value(v):
    if isinstance(v, str):
        return v
    v = float(v)
    return v if math.isfinite(v) else None


class McapLog:
    """Rows written to ``path`` as MCAP as they come (a chunk at a time, compressed);
    :meth:`close` writes the summary. A run killed before that leaves the file without its
    last chunk and summary: :func:`read_mcap` reads the rows before (the CSV beside it holds
    every row)."""

    def __init__(self, path: str | Path, chunk_size: int = 64 * 1024) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        self._fh = self.path.open("wb")
        self._writer = Writer(self._fh, chunk_size=chunk_size)
        self._writer.start(profile="", library="cartpole-twin")
        self._columns: tuple[str, ...] | None = None
        self._channel = 0
        self._t0 = time.time_ns()
        self._seq = 0
        self._closed = False

    def start(self, columns: Sequence[str], context: dict) -> None:
        """The columns (their order) and the run's context, before the first row."""
        self._columns = tuple(columns)
        schema = self._writer.register_schema(SCHEMA, "jsonschema", _schema(self._columns))
        self._channel = self._writer.register_channel(
            TOPIC, "json", schema, metadata={"columns": json.dumps(list(self._columns))}
        )
        self._writer.add_metadata(CONTEXT, {k: json.dumps(v) for k, v in context.items()})

    def append(self, flat: Sequence) -> None:
        """One row: the values of the columns given to :meth:`start`, in their order."""
        message = {c: _value(v) for c, v in zip(self._columns, flat)}
        t = message["t"] if message.get("t") is not None else 0.0
        stamp = self._t0 + round(t * 1e9)
        self._writer.add_message(
            self._channel, stamp, json.dumps(message).encode(), stamp, sequence=self._seq
        )
        self._seq += 1

    def flush(self) -> None:
        """Write the chunk in progress to disk."""
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        """Write the summary and close the file."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._fh.close()


def read_mcap(path: str | Path, drop_truncated: bool = False):
    """The arrays of an MCAP log keyed by column name, with its context
    (controller.runlog.LogArrays), read by the ``mcap`` library record by record. A file that
    ends early (the run was killed) raises ValueError, or with ``drop_truncated`` gives the
    rows before the damage as a TruncatedLog."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    from controller.runlog import LogArrays, TruncatedLog

    name = str(path)
    columns: list[str] | None = None
    channel_id = None
    context: dict = {}
    rows: list[dict] = []
    cut = False
    with Path(path).open("rb") as fh:
        try:
            for record in StreamReader(fh, validate_crcs=True).records:
                if isinstance(record, Channel) and record.topic == TOPIC:
                    channel_id = record.id
                    columns = json.loads(record.metadata["columns"])
                elif isinstance(record, Metadata) and record.name == CONTEXT:
                    context = {k: json.loads(v) for k, v in record.metadata.items()}
                elif isinstance(record, Message) and record.channel_id == channel_id:
                    rows.append(json.loads(record.data))
        except (McapError, EOFError, ValueError, KeyError) as exc:
            if columns is None:
                raise ValueError(f"log {name!r} is not an MCAP run log ({exc})") from None
            cut = True
    if columns is None:
        raise ValueError(f"log {name!r} has no {TOPIC} channel; is it a run log?")
    if cut and not drop_truncated:
        raise ValueError(
            f"log {name!r} ends early after {len(rows)} rows (the run was stopped while "
            "writing it); add --drop-truncated to use the rows before, or read the CSV beside it"
        )
    if not rows:
        raise ValueError(f"log {name!r} has no row; the run logged nothing to replay")
    out = TruncatedLog() if cut else LogArrays()
    for c in columns:
        values = [r.get(c) for r in rows]
        if c == "mode":
            out[c] = np.array(values, dtype=object)
        else:
            out[c] = np.array([math.nan if v is None else float(v) for v in values])
    out.context = context
    return out
