"""SerialRig against the emulator process over a real pty (and a TCP socket), fault injection,
the watchdog, and every exit path of scripts/hardware.py."""

from __future__ import annotations

import csv
import re
import signal
import subprocess
import sys
import time
import warnings

import pytest

from controller.params import Params
from controller.rig import quantise_volts
from hardware.serial_rig import REPLY_TIMEOUT, LatencyTimerWarning, RigFault, SerialRig, \
    latency_warning
from tests.emulator_process import ROOT, EmulatorProcess

P = Params()
PERIOD = P.control_period


def hardware(port: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "scripts/hardware.py", "--port", port, *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def sent_duties(rows) -> set[int]:
    return {quantise_volts(float(r["u_cmd"]), P.voltage_limit, P.pwm_levels)[1] for r in rows}


def test_serial_rig_over_tcp_reads_and_writes():
    with EmulatorProcess("--tcp", "0", "--init", "0.1,0,0.5,0", "--trace") as emu:
        assert emu.port.startswith("socket://127.0.0.1:")
        with SerialRig(emu.port, P) as rig:
            r = rig.read()
            assert r.x_counts == round(0.1 / P.x_resolution)
            assert r.theta_counts == round((0.5 - 3.141592653589793) / P.theta_resolution)
            assert rig.write(2.0) == pytest.approx(quantise_volts(2.0, 24, 255)[0])
        assert emu.wait_for("disarmed")


def test_the_watchdog_stops_the_motor_within_100_ms_of_silence():
    with EmulatorProcess("--init", "0,0,3.14159,0", "--trace") as emu:
        rig = SerialRig(emu.port, P)
        rig.connect()
        rig.write(3.0)
        time.sleep(0.4)                                       # the PC goes silent
        with pytest.raises(RigFault, match="WATCHDOG"):
            rig.read()
        rig.close()
        (t_cmd, _), = emu.events(r"^command .* applied=32$")
        (t_off, _), = emu.events(r"fault WATCHDOG")
        assert 0.1 - 2e-4 <= t_off - t_cmd <= 0.105      # events are printed to 0.1 ms


def test_wrong_port_is_one_clear_line():
    r = hardware("/dev/ttyNOPE9")
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    assert "/dev/ttyNOPE9" in r.stderr and "serial.tools.list_ports" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_latency_timer_warning(tmp_path):
    dev = tmp_path / "dev"
    dev.mkdir()
    (dev / "ttyUSB3").touch()
    sysfs = tmp_path / "sys"
    (sysfs / "ttyUSB3").mkdir(parents=True)
    (sysfs / "ttyUSB3" / "latency_timer").write_text("16\n")
    text = latency_warning(str(dev / "ttyUSB3"), sysfs)
    assert "16 ms" in text and "latency_timer" in text
    (sysfs / "ttyUSB3" / "latency_timer").write_text("1\n")
    assert latency_warning(str(dev / "ttyUSB3"), sysfs) is None
    assert latency_warning("/dev/pts/3", sysfs) is None
    assert issubclass(LatencyTimerWarning, Warning)
    warnings.simplefilter("ignore")


def _check_safe_stop(emu, rows, r):
    """The run ended in a safe stop right after the fault, and the log is whole."""
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert "0 V" in r.stderr and "disarm" in r.stderr
    mcu = [int(row["mcu_time_us"]) * 1e-6 for row in rows]
    # Every cycle up to the fault is on disk: periods 0..k-1, and k too if it got as far as
    # its command (the abort message names the period k that stopped).
    stopped = int(re.search(r"\(period (\d+)\)", r.stderr).group(1))
    assert [int(row["period"]) for row in rows] == list(range(len(rows)))
    assert len(rows) in (stopped, stopped + 1)
    assert emu.wait_for("disarmed", timeout=5)
    (t_stop, _) = emu.events("disarmed")[-1]
    if emu.events("unplug"):          # the PC cannot reach the MCU: its watchdog stops it
        (t_unplug, _), = emu.events("unplug")
        assert emu.events("fault WATCHDOG")
        assert t_stop - t_unplug <= 0.1 + 0.005
    else:
        # Last good sample -> (at most one more period) -> 3 reply timeouts to detect the
        # fault -> the safe stop in the same call, so DISARM reaches the MCU within:
        assert t_stop - mcu[-1] <= 2 * PERIOD + 3 * REPLY_TIMEOUT + 0.005


@pytest.mark.parametrize("faults, stops", [
    ("drop=0.01,start=1", None),        # None: retries may ride it out, or it safe-stops
    ("flip=0.01,start=1", None),
    ("delay=0.03,start=1", True),
    ("dup,start=1", False),
    ("mute=1", True),
    ("close=1", True),
    ("latch=1", True),
])
def test_fault_injection(faults, stops, tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess("--init", "0,0,0.02,0", "--trace", "--faults", faults) as emu:
        r = hardware(emu.port, "--duration", "4", "--log", str(log), "--json")
        time.sleep(0.2)
    rows = read_csv(log)
    assert len(rows) >= 40, "the run went on for at least the fault-free second"
    asked = {duty for _, duty, _ in emu.applied_duties()}
    assert asked <= sent_duties(rows) | {0}, "a command was applied that the PC did not send"
    if stops is None:
        stops = r.returncode != 0
        assert stops or len(rows) == 200
    if stops:
        _check_safe_stop(emu, rows, r)
        if faults.startswith("close"):
            assert "vanished" in r.stderr
        if faults.startswith("latch"):
            assert "END_OF_TRAVEL" in r.stderr
    else:
        assert r.returncode == 0, r.stderr
        assert len(rows) == 200


def test_ctrl_c_stops_safely(tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess("--init", "0,0,0.02,0", "--trace") as emu:
        proc = subprocess.Popen([sys.executable, "scripts/hardware.py", "--port", emu.port,
                                 "--duration", "30", "--log", str(log)], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert emu.wait_for("armed", timeout=20)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
        assert emu.wait_for("disarmed", timeout=5)
    assert proc.returncode == 130
    assert "Ctrl-C" in err and "0 V" in err and "Traceback" not in err
    rows = read_csv(log)
    assert 30 <= len(rows) <= 80
    assert emu.applied_duties()[-1][2] == 0


def test_a_controller_error_stops_safely(tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess("--init", "0,0,0.02,0", "--trace") as emu:
        r = hardware(emu.port, "--duration", "10", "--log", str(log), "--drill-fault-at", "1")
        assert emu.wait_for("disarmed", timeout=5)
    assert r.returncode == 1 and "drill: controller error" in r.stderr
    assert "Traceback" not in r.stderr
    rows = read_csv(log)
    assert 45 <= len(rows) <= 52 and float(rows[-1]["t"]) < 1.0     # every cycle before it
    assert emu.applied_duties()[-1][2] == 0


def test_hardware_hold_waits_for_the_rod_instead_of_swinging_up(tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess() as emu:                       # the rod hangs at rest
        r = hardware(emu.port, "--duration", "2", "--log", str(log))
    assert r.returncode == 0, r.stderr
    rows = read_csv(log)
    assert {row["mode"] for row in rows} == {"off"}
    assert all(float(row["u"]) == 0.0 for row in rows)
