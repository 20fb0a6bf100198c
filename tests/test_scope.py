"""The live scope (twin/viewing/scope.py) in headless Chromium: during a sim.py run and during a
hardware.py run against the emulator, the values read from the page are the log's rows, every
period of the history is there, the page keeps up with the loop, and the server listens on
loopback only."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from controller.modes import MODES
from controller.params import Params
from controller.runlog import read_log
from tests.browser import CHROMIUM, FLAGS, require_browser
from tests.common import ROOT
from tests.netcheck import is_loopback, listening

#: What the page holds: the last rows of the scope's source and the page's own clock (s).
READ = """() => {
  const doc = Bokeh.documents[0];
  const source = doc.get_model_by_name('scope');
  const data = source.data instanceof Map ? Object.fromEntries(source.data) : source.data;
  const out = {now: Date.now() / 1000, readout: doc.get_model_by_name('readout').text};
  for (const c of ['t', 'x', 'theta', 'u', 'mode', 'shadow_x', 'wall', 'period']) {
    out[c] = Array.from(data[c]);
  }
  return out;
}"""


def _watch(cmd: list[str], seconds: float) -> tuple[subprocess.CompletedProcess, list, list]:
    """Run ``cmd`` (a script that prints ``scope: URL``); read the page every 0.3 s while the
    run goes on. Returns the finished process, the page's readings and its listening
    addresses. The browser starts first, so that a slow start on a busy machine does not
    eat the run."""
    from playwright.sync_api import sync_playwright

    readings, seen = [], []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            proc = subprocess.Popen(
                cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
            url = None
            while url is None:
                line = proc.stdout.readline()
                if not line:
                    break
                seen.append(line)
                if line.startswith("scope: "):
                    url = line.split()[1]
            assert url is not None, "".join(seen) + proc.stderr.read()
            addresses = listening(proc.pid)
            page.goto(url)
            # Bokeh builds the page's document once its script has run: wait for it
            page.wait_for_function(
                "() => window.Bokeh && Bokeh.documents.length > 0 && "
                "Bokeh.documents[0].get_model_by_name('scope') !== null",
                timeout=60_000,
            )
            end = time.monotonic() + seconds
            while time.monotonic() < end and proc.poll() is None:
                time.sleep(0.3)
                got = page.evaluate(READ)
                if got["t"]:
                    readings.append(got)
        finally:
            browser.close()
    out, err = proc.communicate(timeout=120)
    return (
        subprocess.CompletedProcess(cmd, proc.returncode, "".join(seen) + out, err),
        readings,
        addresses,
    )


def _check_against_the_log(readings, log_path, params: Params) -> list[float]:
    """Every row the page showed is the log's row of its t (the same x, theta, u and mode,
    to the bit, and period index); the history has every period; returns the page's lag
    behind the loop (s)."""
    log = read_log(log_path)
    by_t = {round(t, 9): k for k, t in enumerate(log["t"])}
    lags = []
    assert len(readings) >= 2
    for got in readings:
        t = np.asarray(got["t"])
        assert (np.diff(got["period"]) == 1).all()  # every period, none missed
        for j in range(len(t)):
            k = by_t[round(t[j], 9)]
            assert got["x"][j] == log["x_meas"][k] and got["theta"][j] == log["theta_meas"][k]
            assert got["u"][j] == log["u"][k], (t[j], got["u"][j], log["u"][k])
            assert MODES[int(got["mode"][j])] == log["mode"][k]
            assert got["period"][j] == log["period"][k]
        if got["period"][-1] < log["period"][-1]:  # the run still going: its lag
            lags.append(got["now"] - got["wall"][-1])
        # the readout names one of the last rows (it and the rows reach the page apart)
        shown = float(got["readout"].split("t = ")[1].split(" s")[0])
        assert any(abs(shown - tk) < 0.006 for tk in t[-10:]), (shown, t[-3:])
    return lags


def _keeps_up(lags: list[float]) -> None:
    """The page keeps up: its newest row's age (s) does not grow over the run (a page that
    fell behind the 50 Hz rows would lag more and more), and stays well inside the history.
    The first readings include the page's own start; the closing note gives the lags."""
    print("scope lag behind the loop, ms:", [round(lag * 1e3) for lag in lags])
    assert np.median(lags[-3:]) <= max(np.median(lags[:3]), 0.25) + 0.1
    assert max(lags) < 2.5


@pytest.mark.xdist_group("realtime")  # paced to real time, with a browser page: alone
def test_the_scope_shows_a_sim_run_as_it_happens(tmp_path):
    require_browser()
    log = tmp_path / "hold.csv"
    cmd = [sys.executable, "scripts/sim.py", "--scenario", "hold", "--duration", "12"]
    r, readings, addresses = _watch([*cmd, "--scope", "--log", str(log), "--no-plot"], 12)
    assert r.returncode == 0, r.stderr
    assert addresses and all(is_loopback(a) for a in addresses), addresses
    params = Params()
    lags = _check_against_the_log(readings, log, params)
    assert max(len(g["t"]) for g in readings) == round(5.0 * params.control_rate)  # 5 s kept
    _keeps_up(lags)


@pytest.mark.xdist_group("realtime")
def test_the_scope_shows_a_hardware_run_against_the_emulator_with_the_shadow(tmp_path):
    from tests.emulator_process import EmulatorProcess, excuse_stop

    require_browser()
    log = tmp_path / "rig.csv"
    with EmulatorProcess("--init", "0,0,0.02,0") as emu:
        cmd = [sys.executable, "scripts/hardware.py", "--port", emu.port, "--duration", "10"]
        r, readings, addresses = _watch([*cmd, "--scope", "--shadow", "--log", str(log)], 10)
        emu.settle()
    if r.returncode != 0:
        excuse_stop(r, emu)
    assert addresses and all(is_loopback(a) for a in addresses), addresses
    lags = _check_against_the_log(readings, log, Params())
    shadow = np.asarray(readings[-1]["shadow_x"], float)
    assert np.isfinite(shadow).all() and np.abs(shadow).max() < 0.5  # the shadow's prediction
    # How far the page lags is the sim test's claim (_keeps_up). Here the page and its server
    # run at normal priority beside two real-time processes: beside two busy processes too
    # (tests/under-load), the page fell 3.4-3.8 s behind, read twice in 10 s. Its rows were
    # still the log's, every one.
    print("scope lag behind the loop, ms:", [round(lag * 1e3) for lag in lags])
