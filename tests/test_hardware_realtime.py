"""The few real-time end-to-end checks: scripts/hardware.py against scripts/emulate_rig.py over
a real pty or TCP socket, as a user runs them. Their assertions do not depend on the machine
being idle: counts of periods have wide margins, and the timing of the MCU's own duties is
tested in virtual time (tests/test_serial_rig.py)."""

from __future__ import annotations

import csv
import itertools
import json
import math
import signal
import subprocess
import sys
import time
import warnings

import pytest

from controller.params import Params
from controller.rig import quantise_volts
from hardware.serial_rig import LatencyTimerWarning, SerialRig, latency_warning
from tests.common import ROOT, run_script
from tests.emulator_process import EmulatorProcess, excuse_miss, excuse_stop

P = Params()
pytestmark = pytest.mark.xdist_group("realtime")


def hardware(port: str, *args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return run_script("scripts/hardware.py", "--port", port, *args, timeout=timeout)


def wait_until(condition, timeout: float) -> bool:
    """Poll ``condition`` until it holds (True) or ``timeout`` s pass (False)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.quiet  # its client runs in the test's process
def test_a_real_time_test_runs_alone_and_a_quiet_one_as_a_real_time_client(runs_alone, yielder):
    """tests/conftest.py: while a real-time test runs, every thread of the other workers'
    processes and their children is under SCHED_IDLE (tests/yielding.py), and this worker's
    yielder is not; a quiet one runs under SCHED_FIFO at the loop's priority, as
    hardware.py's loop, where the machine allows."""
    import os

    from controller.pacing import LOOP_PRIORITY
    from tests.yielding import can_yield, policy_of, tree_threads

    shared = yielder.shared
    others = [
        int(path.read_text())
        for path in shared.glob("yielder.*")
        if path.name != f"yielder.{yielder.worker}"
    ]
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    for k in range(workers if os.environ.get("PYTEST_XDIST_WORKER") else 0):
        name = f"gw{k}"  # every other worker yields, or has ended its session
        if name != yielder.worker and not (shared / f"yielder.{name}").exists():
            assert (shared / f"stopped.{name}").exists(), f"{name} has no yielder"
    for pid in others:
        answer = (shared / f"yielded.{path_worker(shared, pid)}").read_text().split("\n")
        assert answer[0] == runs_alone
        if answer[1] != "idle":  # the OS would not let it back out: it says so, and why
            assert answer[1] == f"refused: {can_yield()}", answer
            continue
        policies = [policy_of(tid) for tid in tree_threads(pid)]
        busy = [p for p in policies if p is not None and p[0] & 0xFF != os.SCHED_IDLE]
        assert len(busy) <= 1, busy  # only the other worker's yielder thread itself
    assert yielder.token is None  # this worker does not yield to its own test
    if os.sched_getscheduler(0) != os.SCHED_FIFO:  # then the machine refuses it to anyone
        with pytest.raises(PermissionError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(LOOP_PRIORITY))
        return
    assert os.sched_getparam(0).sched_priority == LOOP_PRIORITY


def path_worker(shared, pid: int) -> str:
    """The worker name whose yielder file holds ``pid``."""
    for path in shared.glob("yielder.*"):
        if path.read_text() == str(pid):
            return path.name.split(".", 1)[1]
    raise AssertionError(f"no yielder file holds pid {pid}")


@pytest.mark.quiet  # its client runs in the test's process
def test_serial_rig_over_tcp_reads_and_writes():
    with EmulatorProcess("--tcp", "0", "--init", "0.1,0,0.5,0", "--trace") as emu:
        assert emu.port.startswith("socket://127.0.0.1:")
        with SerialRig(emu.port, P, reply_timeout=0.02) as rig:
            r = rig.read()
            assert r.x_counts == round(0.1 / P.x_resolution)
            assert r.theta_counts == round((0.5 - 3.141592653589793) / P.theta_resolution)
            assert rig.write(2.0) == pytest.approx(quantise_volts(2.0, 24, 255)[0])
        assert emu.wait_for("disarmed")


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


def test_a_run_over_a_pty_holds_and_leaves_the_mcu_disarmed(tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess("--init", "0,0,0.02,0", "--trace") as emu:
        r = hardware(emu.port, "--duration", "2", "--log", str(log), "--json")
        settled = emu.settle()
    if r.returncode != 0:
        excuse_stop(r, emu)
    assert settled and emu.events("disarmed"), emu.lines
    rows = read_csv(log)
    assert len(rows) == 100
    assert [int(row["period"]) for row in rows] == list(range(100))
    assert len(emu.events("^armed")) == 1
    assert '"realtime":' in r.stdout


def _faulty_run(tmp_path, faults: str, event: str, words: str):
    """hardware.py for 4 s against an emulator injecting ``faults``: it must stop with
    ``words`` in one clear error, and the emulator must report ``event``."""
    log = tmp_path / "run.csv"
    with EmulatorProcess("--init", "0,0,0.02,0", "--trace", "--faults", faults) as emu:
        r = hardware(emu.port, "--duration", "4", "--log", str(log))
        seen = emu.wait_for(event, timeout=10)
        emu.settle()
    if words not in r.stderr:
        excuse_stop(r, emu)
    assert seen, emu.lines
    assert r.returncode == 1 and words in r.stderr and "Traceback" not in r.stderr
    return emu, r, read_csv(log)


def test_a_latched_fault_stops_safely_and_nothing_re_arms(tmp_path):
    emu, r, rows = _faulty_run(tmp_path, "latch=1", "disarmed by fault", "END_OF_TRAVEL")
    assert "0 V" in r.stderr and "disarmed" in r.stderr
    ((t_fault, _),) = emu.events("^fault ")
    assert not [t for t, _ in emu.events("^armed") if t > t_fault], emu.lines
    assert 40 <= len(rows) <= 60


def test_an_unplug_is_a_clear_error_and_the_mcu_watchdog_stops_the_motor(tmp_path):
    emu, r, rows = _faulty_run(tmp_path, "close=1", "fault WATCHDOG", "vanished")
    assert [int(row["period"]) for row in rows] == list(range(len(rows)))
    assert 40 <= len(rows) <= 60


def test_ctrl_c_stops_safely(tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess("--init", "0,0,0.02,0", "--trace") as emu:
        proc = subprocess.Popen(
            [
                sys.executable,
                "scripts/hardware.py",
                "--port",
                emu.port,
                "--duration",
                "30",
                "--log",
                str(log),
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert emu.wait_for("armed", timeout=60)
        assert emu.wait_for(r"^EVENT t=\S+ command seq=\d+ ", timeout=10)
        if not wait_until(lambda: len(emu.applied_duties()) >= 50, 60):  # 1 s of commands
            out, err = proc.communicate(timeout=60)
            ended = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
            if ended.returncode not in (0, 130):
                excuse_stop(ended, emu)
            raise AssertionError(f"the run ended before 1 s of commands: {err}")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        settled = emu.settle()
    assert settled and emu.events("disarmed"), emu.lines
    assert proc.returncode == 130
    assert "Ctrl-C" in err and "0 V" in err and "Traceback" not in err
    rows = read_csv(log)
    # 50 commands reached the MCU before the Ctrl-C; on a loaded machine a few of them are
    # resends of a command whose reply was lost, so the log has at least 40 periods.
    assert len(rows) >= 40
    assert emu.applied_duties()[-1][2] == 0
    assert len(emu.events("^armed")) == 1


def test_a_controller_error_stops_safely(tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess("--init", "0,0,0.02,0", "--trace") as emu:
        r = hardware(emu.port, "--duration", "10", "--log", str(log), "--drill-fault-at", "1")
        settled = emu.settle()
    if "drill" not in r.stderr:
        excuse_stop(r, emu)
    assert settled and emu.events("disarmed"), emu.lines
    assert r.returncode == 1 and "drill: controller error" in r.stderr
    assert "Traceback" not in r.stderr
    rows = read_csv(log)
    if not 45 <= len(rows) <= 52:  # the pacer skips the periods a freeze ate
        excuse_miss(emu, f"{len(rows)} periods in the 1 s before the drill")
    assert 45 <= len(rows) <= 52 and float(rows[-1]["t"]) < 1.0  # every cycle before it
    assert [int(row["period"]) for row in rows] == list(range(len(rows)))
    assert emu.applied_duties()[-1][2] == 0


def test_hardware_py_runs_unchanged_against_the_firmware_under_simavr(tmp_path):
    """emulate_rig.py --firmware: the C firmware's ELF on simavr, in real time over a pty."""
    from tests.fw_targets import BUILD, make

    make(["all", "sim"])
    log = tmp_path / "run.csv"
    with EmulatorProcess(
        "--firmware", f"{BUILD}/rig.elf", "--init", "0,0,0.02,0", "--trace"
    ) as emu:
        r = hardware(
            emu.port, "--duration", "3", "--log", str(log), "--reply-timeout", "0.02", "--json"
        )
        emu.settle()
    rows = read_csv(log)
    assert len(emu.events("^armed")) <= 1, "nothing re-armed the MCU"
    if r.returncode != 0:
        # simavr needs about 60 % of a core to keep real time: a witnessed freeze excuses a
        # stop, which must be the safe one (excuse_stop checks the MCU was disarmed).
        assert {row["mode"] for row in rows} <= {"lqr", "brake"}
        excuse_stop(r, emu)
    assert len(emu.events("^armed")) == 1
    assert emu.applied_duties()[-1][2] == 0
    assert len(rows) == 150 and {row["mode"] for row in rows} <= {"lqr", "brake"}
    worst = max(abs(float(row["theta_meas"])) for row in rows[50:])
    if worst >= 0.2:  # the run finished, but a freeze may have held a command
        excuse_miss(emu, f"|theta| reached {worst:.2f} rad on the firmware's run")
    assert worst < 0.2, "the rod stays up"


def test_hardware_hold_waits_for_the_rod_instead_of_swinging_up(tmp_path):
    log = tmp_path / "run.csv"
    with EmulatorProcess() as emu:  # the rod hangs at rest
        r = hardware(emu.port, "--duration", "2", "--log", str(log))
        emu.settle()
    if r.returncode != 0:
        excuse_stop(r, emu)
    rows = read_csv(log)
    assert {row["mode"] for row in rows} == {"off"}
    assert all(float(row["u"]) == 0.0 for row in rows)


def test_the_excitations_run_on_the_rig_with_the_twins_columns(tmp_path):
    """hardware.py --scenario chirp --seed 3: the open-loop excitation over the line, inside
    the cap, with the columns a twin's chirp log has (then the rig's own); the seed reaches
    the chirp, and the chirp spans the run's 3 s, as on the twin, from 0 V in its first
    period."""
    from controller.estimator import Observation
    from controller.openloop import Chirp
    from controller.runlog import BASE_COLUMNS

    log = tmp_path / "rig.csv"
    with EmulatorProcess() as emu:  # the rod hangs at rest
        r = hardware(
            *(emu.port, "--scenario", "chirp", "--seed", "3", "--duration", "3"),
            *("--log", str(log), "--plot", str(tmp_path / "rig.png")),
        )
        emu.settle()
    if r.returncode != 0:
        excuse_stop(r, emu)
    assert "the rod hangs still: the excitation starts" in r.stdout
    rows = read_csv(log)
    assert tuple(rows[0])[: len(BASE_COLUMNS)] == BASE_COLUMNS
    assert len(rows) == 150 and {row["mode"] for row in rows} == {"chirp"}
    volts = [abs(float(row["u"])) for row in rows]
    assert 1.0 < max(volts) <= Params().excitation_voltage

    def chirp(seed, row):  # the volts the chirp asks at the row's t
        return Chirp(duration=3.0, seed=seed)(Observation(float(row["t"]), 0, 0, 0, 0))[0]

    assert float(rows[0]["u_cmd"]) == 0.0  # the first period, whose command arms: 0 V
    head = rows[1:20]  # the cart is mid-rack: no braking
    assert all(float(row["u_cmd"]) == pytest.approx(chirp(3, row), abs=1e-9) for row in head)
    assert max(abs(float(row["u_cmd"]) - chirp(0, row)) for row in head) > 0.5
    # the log's context, beside the CSV and inside the MCAP: the rig's firmware and PWM range
    from hardware.protocol import MINOR, VERSION
    from controller.runlog import read_log

    context = read_log(tmp_path / "rig.mcap").context
    assert context == json.loads((tmp_path / "rig.context.json").read_text())
    assert context["firmware_version"] == f"{VERSION}.{MINOR}" and context["port"] == emu.port
    assert context["pwm_levels"] == Params().pwm_levels and context["loop"] == "pc"
    assert context["scenario"] == "chirp" and context["seed"] == 3
    assert len(read_log(tmp_path / "rig.mcap")["t"]) == 150
    # the run plot, and beside it the timing histograms
    for png in ("rig.png", "rig-timing.png"):
        assert (tmp_path / png).read_bytes()[:4] == b"\x89PNG" and f"{tmp_path / png}" in r.stdout


def test_an_excitation_waits_for_the_rod_to_hang_still_or_says_it_did_not(tmp_path):
    """Back-to-back recordings, as the README's loop makes them: the first chirp leaves the
    emulated rod swinging (a frictionless hinge, --set rod_damping=0, so it never stops: with
    the emulator's default bearing the rod calms within seconds, and under load the third run
    found it still). The next chirp waits
    for the rod to come to rest, and after --still-timeout gives up with one clear line,
    never arming the MCU; with --still-timeout 0 it records and warns that the log starts
    with the rod swinging."""

    def chirp(timeout: str):
        return hardware(
            emu.port,
            "--scenario",
            "chirp",
            "--duration",
            "2",
            "--still-timeout",
            timeout,
            "--log",
            str(tmp_path / f"chirp{timeout}.csv"),
        )

    # held at rest until the first ARM, then free
    with EmulatorProcess("--set", "rod_damping=0") as emu:
        first = chirp("5")
        if first.returncode != 0:
            excuse_stop(first, emu)
        assert "the rod hangs still" in first.stdout
        waited = chirp("2")
        assert waited.returncode == 1, waited.stdout + waited.stderr
        assert "did not come to rest within 2 s" in waited.stderr
        assert "--still-timeout 0" in waited.stderr and "Traceback" not in waited.stderr
        assert len(emu.events("^armed")) == 1  # the refused run never armed the MCU
        anyway = chirp("0")
        emu.settle()
    if anyway.returncode != 0:
        excuse_stop(anyway, emu)
    assert "starts with it swinging" in anyway.stderr


def test_hardware_shadow_reports_its_prediction_error(tmp_path):
    """hardware.py --shadow (no viewer): the re-anchored twin's error is in the metrics."""
    import json

    with EmulatorProcess("--init", "0,0,0.02,0") as emu:
        r = hardware(emu.port, "--duration", "4", "--shadow", "--json")
        emu.settle()
    if r.returncode != 0:
        excuse_stop(r, emu)
    metrics = json.loads(r.stdout.strip().splitlines()[-1])
    x_error, theta_error = metrics["shadow_x_error"], metrics["shadow_theta_error"]
    assert x_error is not None and math.isfinite(x_error)
    # The emulator's twin has the same parameters, but real time moves its periods and the
    # command's latency by a millisecond or more: the shadow predicts it to some mm (0.5-1.3
    # mm on calm runs here, 4.7 mm on a loaded one, 1-3 mm in virtual time); an open-loop
    # shadow would fall away. A long stall desynchronises the emulator's twin from the PC's
    # commands: only a measured one excuses a miss (test_shadow.py checks it in virtual time).
    within = x_error < 0.02 and theta_error < 1.0  # 0.36 rad on a loaded run; fallen: ~pi
    # The shadow's model is compiled before the rig arms: the periods after ARM keep their
    # deadline (compiling it at the first period held the second command past the watchdog's
    # hardware.firmware.WATCHDOG_S on a busy PC).
    on_time = metrics["period_err_ms_first10"] < 20.0
    if not (within and on_time):
        excuse_miss(emu, f"shadow x error {x_error:.3f} m, {metrics['period_err_ms_first10']} ms")
    assert within and on_time, metrics


def test_commission_runs_end_to_end_against_the_emulator(tmp_path):
    """commission.py over a pty: the emulator's hand pushes the cart and tilts the rod when
    asked; every step passes, and the fit it writes matches the emulator's twin."""
    from controller.overrides import load_params

    # A bearing that lets the rod come to rest within a few s between runs (0.002 took 30 s a
    # chirp: 110 s of a test that checks the same steps and fit in 45 s).
    damping = "rod_damping=0.02"
    with EmulatorProcess("--faults", "push=1.0,tilt=3.5", "--set", damping) as emu:
        r = run_script(
            "scripts/commission.py",
            "--port",
            emu.port,
            "--name",
            "emu",
            "--rigs",
            str(tmp_path),
            "--chirps",
            "3",
            "--chirp-seconds",
            "8",
            "--wait",
            "8",
            "--set",
            damping,
            timeout=600,
        )
        emu.settle()
    if r.returncode != 0:
        excuse_stop(r, emu)
    assert r.stdout.count("[PASS]") == 9 and "[FAIL]" not in r.stdout, r.stdout
    # The 5 % bar is tests/test_commissioning.py's, in virtual time. Here the PC's and the
    # emulator's timing jitter enters the chirp logs (the fit holds the latency constant): calm
    # runs fit within 3.2 %, runs beside two busy processes (tools/under-load 2) within 6.4 %
    # and 8.3 %, with no freeze witnessed. So real time gets 10 %.
    fitted, truth = load_params(tmp_path / "emu.toml"), Params()
    off = [
        f"{name} {getattr(fitted, name):.4g} (emulator {getattr(truth, name):.4g})"
        for name in ("motor_gain", "motor_damping", "cart_friction")
        if getattr(fitted, name) != pytest.approx(getattr(truth, name), rel=0.10)
    ]
    if off:  # a freeze mid-chirp holds a command longer than its log says
        excuse_miss(emu, f"the fit missed on {off}")
    assert not off, off


def test_a_full_voltage_policy_is_stopped_by_the_shield_on_the_emulator(tmp_path):
    """hardware.py --policy: a policy that commands +24 V at all times runs at the cap until
    the rail braking takes over; the cart stops short of the end stop (no END_OF_TRAVEL)."""
    policy = tmp_path / "full.py"
    policy.write_text("def policy(obs):\n    return 24.0\n")
    log = tmp_path / "run.csv"
    with EmulatorProcess("--trace") as emu:  # the rod hangs at rest
        r = hardware(emu.port, "--policy", f"{policy}:policy", "--duration", "4", "--log", str(log))
        emu.settle()
    if r.returncode != 0:
        excuse_stop(r, emu)
    assert r.returncode == 0, r.stderr
    rows = read_csv(log)
    assert {row["mode"] for row in rows} == {"policy", "brake"}
    assert max(float(row["u"]) for row in rows) == P.voltage_limit * 255 / 256  # largest duty
    assert max(float(row["x_meas"]) for row in rows) < P.x_limit
    assert not emu.events("END_OF_TRAVEL"), emu.lines


@pytest.mark.quiet  # its client runs in the test's process
def test_the_real_time_env_resets_the_emulated_rig_and_runs_episodes():
    """twin/envs/realtime.py over a pty: reset re-centres the cart (0.1 m off) and waits for the
    rod to hang still; an episode of 0.5 s at 2 V is truncated at its limit; a second reset
    re-centres again. The MCU ends at 0 V."""
    from twin.envs.realtime import RealTimeRigEnv
    from hardware.serial_rig import RigFault

    params = P.replace(rod_damping=0.02)  # the emulator's bearing, below
    with EmulatorProcess(
        "--init", "0.1,0,3.14159,0", "--set", "rod_damping=0.02", "--trace"
    ) as emu:
        try:
            with SerialRig(emu.port, params, reply_timeout=0.01) as rig:
                env = RealTimeRigEnv(rig, params, time_limit=0.5, settle_timeout=30.0)
                firsts, ends = [], []
                for _ in range(2):
                    obs, _ = env.reset()
                    firsts.append(obs)
                    for _ in range(25):
                        obs, reward, terminated, truncated, info = env.step([2.0])
                        assert not terminated and 0.0 <= reward <= 1.0
                    ends.append((obs, truncated))
                env.close()
        except RigFault as exc:
            emu.settle()
            excuse_stop(subprocess.CompletedProcess([], 1, "", str(exc)), emu)
        emu.settle()
    for obs in firsts:
        assert abs(obs[0]) < 0.01 and obs[1] == 0.0 and obs[3] == 0.0  # centred, at rest
        assert abs(abs(obs[2]) - math.pi) < 0.05  # the rod hangs
    for obs, truncated in ends:
        assert truncated and obs[0] > firsts[0][0]  # 2 V moved the cart toward +X
    assert emu.applied_duties()[-1][2] == 0


@pytest.mark.quiet  # its client runs in the test's process
def test_the_firmware_stops_the_motor_on_time_after_the_last_command_with_4_requests_in_flight():
    """A client of the test's own over the pty, against emulate_rig.py --firmware in real time:
    a MOTOR_COMMAND, then 4 STATE_REQUESTs kept in flight and no more commands (D4, D7). The
    motor is off WATCHDOG_S -5/+15 ms after the command left the PC, by the PC's clock, and the
    MCU's own clock puts the trip WATCHDOG_S -1/+1 ms after the command (to the spacing of its
    replies)."""
    import serial

    from hardware import protocol as P
    from hardware.firmware import WATCHDOG_S
    from hardware.protocol import Fault, MsgType, Status
    from tests.fw_targets import BUILD, make

    make(["all", "sim"])
    with EmulatorProcess("--firmware", f"{BUILD}/rig.elf") as emu:
        port = serial.Serial(emu.port, P.BAUD, timeout=0.5, write_timeout=1)
        decoder, seqs = P.StreamDecoder(), itertools.count(1)

        def replies(timeout: float) -> list[tuple[float, P.Frame]]:
            """The frames that arrive within ``timeout`` s, each with when it was read."""
            deadline, out = time.monotonic() + timeout, []
            while not out and time.monotonic() < deadline:
                data = port.read(max(1, port.in_waiting))
                out += [(time.monotonic(), f) for f in decoder.feed(data)]
            return out

        port.write(P.arm(next(seqs)))
        assert any(f.fields()[0] & Status.ARMED for _, f in replies(0.5) if f.type == MsgType.ACK)
        port.timeout = 0.005
        port.write(P.motor_command(200, 60) + P.state_request(201))
        t_cmd = time.monotonic()
        in_flight, seen = 1, []
        while time.monotonic() < t_cmd + 1.0:
            while in_flight < 4:
                port.write(P.state_request(next(seqs) % 200))
                in_flight += 1
            got = [(t, f) for t, f in replies(0.05) if f.type == MsgType.STATE_REPLY]
            in_flight -= len(got)
            seen += got
            if got and got[-1][1].fields()[4] & Fault.WATCHDOG:
                break
        port.close()
    stamped = [f.fields()[2] for _, f in seen if f.seq == 201]
    assert stamped, "no reply to the request sent with the command"
    off = [(t, f) for t, f in seen if f.fields()[4] & Fault.WATCHDOG]
    assert off, "the motor still ran 1 s after the last command"
    on = [f for _, f in seen if f.fields()[3] & Status.MOTOR_ON]
    assert on and max(f.fields()[2] for f in on) < off[0][1].fields()[2]
    wall = off[0][0] - t_cmd
    mcu = (off[0][1].fields()[2] - stamped[0]) / 1e6
    print(f"motor off {1e3 * wall:.1f} ms (PC clock), WATCHDOG {1e3 * mcu:.1f} ms (MCU clock)")
    assert WATCHDOG_S - 0.005 <= wall <= WATCHDOG_S + 0.015, (
        f"motor off {1e3 * wall:.1f} ms after the command (PC clock)"
    )
    assert WATCHDOG_S - 0.001 <= mcu <= WATCHDOG_S + 0.001 + 0.006, (
        f"WATCHDOG {1e3 * mcu:.1f} ms after it (MCU clock)"
    )


def _state(line: str) -> dict[str, float]:
    """The twin's state an emulator's loop event carries: x (m), x_dot (m/s), theta (rad)."""
    import re

    return {k: float(v) for k, v in re.findall(r"(x|x_dot|theta) ([+-][\d.]+)", line)}


def test_sigkill_of_hardware_py_mid_balance_leaves_the_rod_to_the_mcu_under_simavr():
    """hardware.py --loop mcu against emulate_rig.py --firmware, in real time; SIGKILL of
    hardware.py while the MCU's law balances. The firmware, alone, reports each step in the
    emulator's trace: the PC lost, the rod held (still up at the end of the hold, which lasted
    mcu_hold_time: a rod that left the switch angle would have ended it at once), the cart
    braked to rest inside the rail, the MCU disarmed. The MCU balances by itself, so nothing
    here depends on the PC's timing after the ARM."""
    from tests.fw_targets import BUILD, make

    make(["all", "sim"])
    with EmulatorProcess(
        "--firmware", f"{BUILD}/rig.elf", "--init", "0,0,0.03,0", "--trace"
    ) as emu:
        pc = subprocess.Popen(
            [sys.executable, "scripts/hardware.py", "--port", emu.port, "--loop", "mcu"]
            + ["--duration", "60", "--reply-timeout", "0.02", "--no-realtime"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            on = emu.wait_for("mcu loop: the MCU's law closes the loop", timeout=30)
            assert on, f"the MCU's loop never started: {pc.stderr.read() if pc.poll() else ''}"
            time.sleep(1.5)  # balancing
            assert pc.poll() is None, pc.stderr.read()
            pc.send_signal(signal.SIGKILL)
            pc.wait(timeout=10)
            rested = emu.wait_for("rested: the MCU disarms", timeout=15)
            emu.settle()
        finally:
            if pc.poll() is None:
                pc.kill()
    assert rested, "\n".join(emu.lines[-20:])
    (t_lost, lost), (t_rest, rest), (t_end, end) = (
        emu.events(f"^{step}")[0] for step in ("pc lost", "resting", "rested")
    )
    assert t_rest - t_lost == pytest.approx(P.mcu_hold_time, abs=0.005), "the whole hold"
    for text in (lost, rest):
        assert abs(_state(text)["theta"]) < 0.1, f"the rod is up: {text}"
    at_rest = _state(end)
    assert abs(at_rest["x"]) < P.x_limit - P.brake_zone and abs(at_rest["x_dot"]) < 0.01, end
    assert 0 < t_end - t_rest <= P.mcu_rest_time
    faults = emu.events("^fault")
    assert [text for _, text in faults] == ["fault WATCHDOG"] and faults[0][0] == t_end
    assert len(emu.events("^armed")) == 1 and emu.events("^disarmed by fault")
