"""A run log as MCAP (https://mcap.dev), the container Foxglove and PlotJuggler open as it is.

Written when the run's log is closed, from its rows in memory (the CSV beside it is written
as the run goes). One channel, ``/rig``: a JSON message a control period, whose fields are
the log's columns (controller/runlog.py; SI units; NaN as null), described by a JSON
Schema (``jsonschema`` encoding) named ``cartpole_twin.LogRow``; the column order is in the
channel's metadata ``columns``. A message's log time is the wall time the run started plus
its ``t``, in ns. The run's context (controller.runlog.run_context) is the metadata record
``context``: each of its keys, its value as JSON text.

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
    """The MCAP file of a run log at ``path``: :meth:`write` writes it whole, once the run
    is over (controller.runlog.RunLog.close), a chunk at a time, compressed, with its summary.
    A file cut short (a disk that filled) is read up to the cut by :func:`read_mcap`."""

    def __init__(self, path: str | Path, chunk_size: int = 256 * 1024) -> None:
        self.path = Path(path)
        self.chunk_size = chunk_size

    def write(self, columns: Sequence[str], rows: Sequence[Sequence], context: dict) -> Path:
        """Write the rows (the values of ``columns``, in their order) and the context; a
        message's log time is the wall time now minus the run's length plus its ``t``."""
        from mcap.writer import Writer

        columns = tuple(columns)
        t_index = columns.index("t") if "t" in columns else None
        last = rows[-1][t_index] if rows and t_index is not None else 0.0
        t0 = time.time_ns() - round(float(last) * 1e9) if math.isfinite(float(last)) else 0
        with self.path.open("wb") as fh:
            writer = Writer(fh, chunk_size=self.chunk_size)
            writer.start(profile="", library="cartpole-twin")
            schema = writer.register_schema(SCHEMA, "jsonschema", _schema(columns))
            channel = writer.register_channel(
                TOPIC, "json", schema, metadata={"columns": json.dumps(list(columns))}
            )
            writer.add_metadata(CONTEXT, {k: json.dumps(v) for k, v in context.items()})
            for seq, flat in enumerate(rows):
                message = {c: _value(v) for c, v in zip(columns, flat)}
                t = message["t"] if message.get("t") is not None else 0.0
                stamp = t0 + round(t * 1e9)
                writer.add_message(channel, stamp, json.dumps(message).encode(), stamp, seq)
            writer.finish()
        return self.path


def read_mcap(path: str | Path, drop_truncated: bool = False) -> tuple[dict, dict, bool]:
    """(the arrays of an MCAP log keyed by column name, its context, whether it was cut), read
    by the ``mcap`` library record by record; controller.runlog.read_log makes them its
    LogArrays. A file that ends early (cut while it was written) raises ValueError, or with
    ``drop_truncated`` gives the rows before the damage (and True)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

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
            f"log {name!r} ends early after {len(rows)} rows (cut while it was written); "
            "add --drop-truncated to use the rows before, or read the CSV beside it"
        )
    if not rows:
        raise ValueError(f"log {name!r} has no row; the run logged nothing to replay")
    out = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        if c == "mode":
            out[c] = np.array(values, dtype=object)
        else:
            out[c] = np.array([math.nan if v is None else float(v) for v in values])
    return out, context, cut
