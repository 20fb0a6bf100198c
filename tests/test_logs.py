"""Logs with their context: a run's CSV, its MCAP beside it (read back here with the ``mcap``
library's own reader, not the project's), and the context both carry."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess

import pytest
from mcap.reader import make_reader

from controller.params import Params
from controller.runlog import read_log
from tests.common import ROOT, run_script


def _csv_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _mcap(path):
    """(column order, rows as dicts, context) by the mcap library's seeking reader."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        (channel,) = [c for c in summary.channels.values() if c.topic == "/rig"]
        schema = summary.schemas[channel.schema_id]
        rows = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/rig"])]
        (meta,) = [m for m in reader.iter_metadata() if m.name == "context"]
    assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
    assert set(json.loads(schema.data)["properties"]) == set(
        json.loads(channel.metadata["columns"])
    )
    context = {k: json.loads(v) for k, v in meta.metadata.items()}
    return json.loads(channel.metadata["columns"]), rows, context


def _same(csv_value: str, mcap_value) -> bool:
    if csv_value == "nan":
        return mcap_value is None
    try:
        return float(csv_value) == mcap_value
    except ValueError:
        return csv_value == mcap_value


def test_a_runs_mcap_holds_every_row_of_its_csv_and_both_carry_the_runs_context(tmp_path):
    log = tmp_path / "hold.csv"
    r = run_script(
        "scripts/sim.py",
        "--scenario",
        "hold",
        "--duration",
        "4",
        "--seed",
        "7",
        "--set",
        "cart_friction=0.9",
        "--log",
        str(log),
        "--no-plot",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    rows = _csv_rows(log)
    assert len(rows) == 200  # the CSV's header is its first line, as every CSV reader wants
    columns, messages, context = _mcap(tmp_path / "hold.mcap")
    assert columns == list(rows[0])
    assert len(messages) == len(rows)
    for row, message in zip(rows, messages):
        bad = [c for c in columns if not _same(row[c], message[c])]
        assert bad == [], (row["period"], bad)
    # the context: the run's scenario, seed, parameters (with the --set) and the commit
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    assert context["scenario"] == "hold" and context["seed"] == 7
    assert context["commit"].split("+")[0] == head
    # the hold scenario's own settings (it balances only: no swing-up fallback), then --set
    want = dataclasses.asdict(Params().replace(fallback="off", cart_friction=0.9))
    assert context["params"] == {k: list(v) if isinstance(v, tuple) else v for k, v in want.items()}
    beside = json.loads((tmp_path / "hold.context.json").read_text())
    assert beside == context
    assert read_log(log).context == read_log(tmp_path / "hold.mcap").context == context


def test_replay_of_the_mcap_gives_the_csvs_metrics_and_the_runs_own_parameters(tmp_path):
    log = tmp_path / "hold.csv"
    r = run_script(
        "scripts/sim.py",
        *("--scenario", "hold", "--duration", "4", "--set", "control_rate=25"),
        *("--log", str(log), "--no-plot"),
    )
    assert r.returncode == 0, r.stderr

    def metrics(path, *extra):
        out = run_script("scripts/replay.py", str(path), "--viewer", "none", "--json", *extra)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout.strip().splitlines()[-1])

    from_csv, from_mcap = metrics(log), metrics(tmp_path / "hold.mcap")
    assert from_mcap == from_csv and from_csv["caught_at"] == 0.0
    # the log's own parameters (a 25 Hz loop): its 100 rows last 4 s; read with the default
    # 50 Hz they would last 3.98 s
    assert from_csv["duration"] == pytest.approx(4.0)
    assert metrics(log, "--set", "control_rate=50")["duration"] == pytest.approx(3.98)


def test_a_cut_mcap_is_a_clear_error_or_its_rows_before_the_cut(tmp_path):
    log = tmp_path / "hold.csv"
    r = run_script(
        "scripts/sim.py", "--scenario", "hold", "--duration", "60", "--log", str(log), "--no-plot"
    )
    assert r.returncode == 0, r.stderr
    whole = (tmp_path / "hold.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(ValueError, match="ends early .* --drop-truncated"):
        read_log(cut)
    some = read_log(cut, drop_truncated=True)
    rows = _csv_rows(log)
    assert 0 < len(some["t"]) < len(rows)
    assert [float(x["x_counts"]) for x in rows[: len(some["t"])]] == list(some["x_counts"])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="not an MCAP run log"):
        read_log(bad)


def test_identify_and_compare_read_an_mcap_log_as_its_csv(tmp_path):
    """compare.py on the MCAP of a chirp prints what it prints on the CSV."""
    log = tmp_path / "chirp.csv"
    r = run_script(
        "scripts/sim.py", "--scenario", "chirp", "--duration", "4", "--log", str(log), "--no-plot"
    )
    assert r.returncode == 0, r.stderr
    outs = []
    for path in (log, tmp_path / "chirp.mcap"):
        out = run_script("scripts/compare.py", str(path), "--out", str(tmp_path / path.suffix[1:]))
        assert out.returncode == 0, out.stdout + out.stderr
        outs.append(out.stdout.replace(str(path), "LOG").replace(path.suffix[1:], "X"))
    assert outs[0] == outs[1]
    from twin.fitting.identify import RigLog

    a = RigLog.from_arrays("a", read_log(log))
    b = RigLog.from_arrays("a", read_log(tmp_path / "chirp.mcap"))
    assert (a.x_counts == b.x_counts).all() and (a.u == b.u).all() and (a.t == b.t).all()
