"""Ctrl-C in the long scripts (identify.py, tune_dither.py, robustness.py, regress.py,
calibrate_friction.py; interval_coverage.py's is in tests/test_interval_coverage.py): one line,
exit 130, no traceback, and what had finished is kept. Each is interrupted at a moment it
reports (a line on its output, a file it wrote), not after a guessed delay."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from controller.params import Params
from controller.runlog import RunLog
from tests.common import ROOT
from twin.scenarios import run_scenario


def _interrupt_when(
    args, ready, folder: Path, timeout: float = 240.0, watch: str = "stdout"
) -> tuple[int, str, str]:
    """Start ``python ARGS`` (its output into files in ``folder``); send SIGINT once
    ``ready(its stdout so far)`` (or its stderr, ``watch="stderr"``) is true; return its exit
    code, stdout and stderr."""
    out_path, err_path = folder / "stdout.txt", folder / "stderr.txt"
    with open(out_path, "w") as out, open(err_path, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=ROOT,
            stdout=out,
            stderr=err,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    deadline = time.monotonic() + timeout
    try:
        watched = out_path if watch == "stdout" else err_path
        while not ready(watched.read_text()):
            assert proc.poll() is None, (out_path.read_text(), err_path.read_text())
            assert time.monotonic() < deadline, out_path.read_text()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    finally:
        proc.kill()
    return proc.returncode, out_path.read_text(), err_path.read_text()


def _one_line(code: int, err: str) -> str:
    assert code == 130, err
    lines = err.strip().splitlines()  # a progress bar (tqdm, on stderr) may come first
    assert "Traceback" not in err and lines[-1].startswith("error: "), err
    assert sum(line.startswith("error: ") for line in lines) == 1, err
    return lines[-1]


def test_ctrl_c_in_identify_keeps_the_fits_that_finished(tmp_path):
    paths = []
    for seed in (0, 1, 2):
        log = RunLog(tmp_path / f"chirp{seed}.csv")
        run_scenario("chirp", Params(), seed, duration=6.0, log=log)
        log.close()
        paths.append(str(log.path))
    out = tmp_path / "fit.toml"
    code, stdout, err = _interrupt_when(
        ["scripts/identify.py", *paths, "--out", str(out), "--no-plots"],
        lambda seen: "fitting deadband" in seen,  # coulomb has finished
        tmp_path,
    )
    assert "interrupted by Ctrl-C while fitting deadband" in _one_line(code, err)
    assert "finished fits (coulomb)" in err and str(out) in err
    text = out.read_text()
    assert text.startswith("# interrupted by Ctrl-C") and "cart_friction = " in text


def test_ctrl_c_in_identify_before_a_fit_finished_writes_nothing(tmp_path):
    log = RunLog(tmp_path / "chirp.csv")
    run_scenario("chirp", Params(), 0, duration=6.0, log=log)
    log.close()
    out = tmp_path / "fit.toml"
    code, _, err = _interrupt_when(
        ["scripts/identify.py", str(log.path), "--out", str(out)],
        lambda seen: "fitting coulomb" in seen,
        tmp_path,
    )
    assert "nothing was written" in _one_line(code, err) and not out.exists()


def test_ctrl_c_in_tune_dither_keeps_the_grid_once_it_is_scored(tmp_path):
    csv = tmp_path / "dither.csv"
    code, _, err = _interrupt_when(
        ["scripts/tune_dither.py", "--out", str(tmp_path), "--grid", "2x2", "--optimise", "40"],
        lambda seen: csv.exists(),  # written whole, then renamed
        tmp_path,
    )
    assert f"its scores are in {csv}" in _one_line(code, err)
    rows = [line.split(",") for line in csv.read_text().splitlines()[1:]]
    assert len({(r[1], r[2]) for r in rows}) == 5  # the 2x2 grid and the paper's point
    assert len(rows) % 5 == 0 and len(rows) > 5


def test_ctrl_c_in_tune_dither_while_scoring_says_nothing_was_written(tmp_path):
    out = tmp_path / "tune"
    code, _, err = _interrupt_when(
        ["scripts/tune_dither.py", "--out", str(out)],
        lambda seen: "objective:" in seen,  # printed just before the grid's batch starts
        tmp_path,
    )
    assert "nothing was written" in _one_line(code, err)
    assert "motor" not in err  # a study has no motor to stop
    assert not out.exists() or not list(out.iterdir())


def test_ctrl_c_in_regress_prints_the_scenarios_that_finished(tmp_path):
    code, out, err = _interrupt_when(
        ["scripts/regress.py", "--scenarios", "hold", "kick", "--plot", str(tmp_path / "r.png")],
        lambda seen: "hold: 30 seeds run in" in seen,  # its progress line, a scenario each
        tmp_path,
        watch="stderr",
    )
    assert "the table above has the scenarios that finished (hold)" in _one_line(code, err)
    rows = [line.split() for line in out.splitlines()]
    assert any(r[:2] == ["hold", "hunting_amplitude"] for r in rows)
    assert not any(r[:1] == ["kick"] for r in rows)


def test_ctrl_c_in_calibrate_friction_prints_the_levels_that_finished(tmp_path):
    import re

    levels = ["1.2", "1.3", "1.4", "1.5"]
    code, out, err = _interrupt_when(
        ["scripts/calibrate_friction.py", "--frictions", *levels, "--seeds", "0", "1"],
        lambda seen: re.search(r" [2-5]/8 ", seen) is not None,  # tqdm: the first level done
        tmp_path,
        watch="stderr",
    )
    line = _one_line(code, err)
    assert "Traceback" not in err  # nor one from a worker of the pool
    runs, kept = re.search(
        r"after (\d+) of 8 runs; .* every seed finished \((\d+)\)", line
    ).groups()
    assert int(runs) < 8 and 1 <= int(kept) == int(runs) // 2  # what finished, no more
    rows = [row.split()[0] for row in out.splitlines()[1:]]
    assert rows == [f"{float(f):.3f}" for f in levels[: int(kept)]]


def _identify_interrupted_in_a_print(starts: str, tmp_path: Path) -> tuple:
    """identify.py on one 6 s chirp (coulomb only), where Ctrl-C arrives while it prints the
    line that begins with ``starts``: its own SIGINT, raised inside that print as a Ctrl-C
    typed then would be (a CI run's Ctrl-C, sent once "fitting coulomb" was out, landed there
    and gave a traceback)."""
    log = RunLog(tmp_path / "chirp.csv")
    run_scenario("chirp", Params(), 0, duration=6.0, log=log)
    log.close()
    out = tmp_path / "fit.toml"
    hook = (
        "import builtins, os, runpy, signal, sys\n"
        "real = builtins.print\n"
        "def hooked(*a, **k):\n"
        f"    if a and str(a[0]).startswith({starts!r}):\n"
        "        os.kill(os.getpid(), signal.SIGINT)\n"
        "    real(*a, **k)\n"
        "builtins.print = hooked\n"
        "sys.path.insert(0, 'scripts')\n"
        "sys.argv = ['scripts/identify.py', *sys.argv[1:]]\n"
        "runpy.run_path('scripts/identify.py', run_name='__main__')\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", hook, str(log.path), "--structures", "coulomb", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return r, out


def test_ctrl_c_in_identifys_progress_line_is_one_line_and_writes_nothing(tmp_path):
    r, out = _identify_interrupted_in_a_print("fitting coulomb", tmp_path)
    line = _one_line(r.returncode, r.stderr)
    assert "while fitting coulomb; nothing was written" in line and not out.exists(), line


def test_ctrl_c_in_identifys_plots_keeps_the_fits_it_wrote(tmp_path):
    r, out = _identify_interrupted_in_a_print("wrote ", tmp_path)
    line = _one_line(r.returncode, r.stderr)
    assert "after the fits, best coulomb" in line and f"the fits are in {out}" in line, line
    assert "cart_friction = " in out.read_text()
