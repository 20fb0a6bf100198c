"""SerialRig against the MCU emulator in virtual time: the protocol, arming, the watchdog, every
injected fault and its safe stop, MCU resets. The PC side (SerialRig, the loop, the pacer) and
the MCU side (hardware.emulator.Mcu) are the production code; only the wire and the clock are
virtual (hardware/virtual.py), so these tests are deterministic and do not depend on how busy
the machine is. tests/test_hardware_realtime.py runs the few real-time end-to-end checks."""

from __future__ import annotations

import re

import pytest

from controller.loop import RunAborted, run
from controller.pacing import RealTimePacer
from controller.params import Params
from controller.rig import quantise_volts
from controller.runlog import RunLog
from controller.supervisor import Supervisor
from hardware.emulator import HANDLING_S, EmulatorSetup, Mcu, avr, parse_faults
from hardware.firmware import PAST_WATCHDOG_S, WATCHDOG_S
from hardware import protocol as P_
from hardware.protocol import Fault, MsgType
from hardware.serial_rig import REPLY_TIMEOUT, RigFault, SerialRig
from hardware.virtual import TICK_S, VirtualLink
from tests.fw_targets import make

P = Params()
PERIOD = P.control_period
NEAR_UPRIGHT = (0.0, 0.0, 0.02, 0.0)


class Bench:
    """An MCU on a virtual line, SerialRig on its far end, the emulator's events collected."""

    def __init__(
        self,
        faults: str = "",
        init=NEAR_UPRIGHT,
        seed: int = 0,
        params: Params = P,
        target: str = "emulator",
    ) -> None:
        self.events: list[tuple[float, str]] = []
        self.firmware = target == "firmware"
        setup = EmulatorSetup(init=init, seed=seed, faults=parse_faults(faults), trace=True)
        if self.firmware:  # the C firmware's ELF under simavr
            make(["all", "sim"])
            from hardware.emulator.avr import AvrMcu

            self.mcu = AvrMcu(params, setup, on_event=lambda t, text: self.events.append((t, text)))
        else:
            self.mcu = Mcu(params, setup, on_event=lambda t, text: self.events.append((t, text)))
        self.link = VirtualLink(self.mcu)
        self.rig = SerialRig(self.link, params, clock=self.link)
        self.params = params

    def run(self, duration: float, controller=None) -> tuple[RunLog, BaseException | None]:
        """The loop for ``duration`` s on the pacer's virtual clock; the log and the error."""
        log = RunLog()
        pacer = RealTimePacer(self.params.control_period, clock=self.link)
        try:
            with self.rig:
                run(
                    self.rig,
                    controller or Supervisor(self.params),
                    duration,
                    self.params,
                    log,
                    pacer=pacer,
                )
        except RunAborted as exc:
            return log, exc
        return log, None

    def times(self, pattern: str) -> list[float]:
        return [t for t, text in self.events if re.search(pattern, text)]

    def applied(self) -> list[tuple[int, int]]:
        """(asked, applied) duty of every motor command the MCU received."""
        out = []
        for _, text in self.events:
            m = re.match(r"command seq=\d+ duty=(-?\d+) applied=(-?\d+)", text)
            if m:
                out.append((int(m.group(1)), int(m.group(2))))
        return out

    def after_first_stop(self, pattern: str) -> list[float]:
        """Times of ``pattern`` events after the first fault or disarm of the run."""
        stops = self.times(r"^fault |^disarmed|^reboot")
        return [t for t in self.times(pattern) if stops and t > stops[0]]


def test_a_run_reads_writes_and_ends_disarmed():
    bench = Bench()
    log, exc = bench.run(2.0)
    assert exc is None
    assert len(log) == 100
    assert bench.times("^armed$") and len(bench.times("^armed")) == 1
    arming = [text for _, text in bench.events if text in ("armed", "disarmed")]
    assert arming == ["armed", "disarmed"], arming
    asked = {quantise_volts(u, P.voltage_limit, P.pwm_levels)[1] for u in log.column("u_cmd")}
    assert {a for a, _ in bench.applied()} <= asked | {0}
    assert all(a == b for a, b in bench.applied()), "armed: every duty applied as asked"


@pytest.mark.parametrize("target", ["emulator", "firmware"])
def test_a_run_disarms_as_it_ends_so_the_work_after_it_latches_nothing(target):
    """The loop stops the rig when its last period is done: 0 V, then DISARM, at once. The PC
    then takes its time before it closes the port (0.5 s here: writing a log, a plot), and
    the MCU's watchdog, which trips WATCHDOG_S after the last command of an armed MCU, latches
    nothing. Before, the MCU sat armed until the port closed: commissioning's next chirp met a
    latched WATCHDOG."""
    bench = Bench(target=target)
    rig, link = bench.rig, bench.link
    rig.connect()
    log = run(rig, Supervisor(P), 1.0, P, RunLog(), pacer=RealTimePacer(PERIOD, clock=link))
    ended = link.now()
    link.sleep_until(ended + 0.5)
    state = rig.read()  # the MCU's own word, before the close sends anything
    rig.close()
    assert len(log) == 50
    assert not bench.times("^fault"), bench.events
    assert state.flags == 0, f"status and faults {state.flags:#06x}: disarmed, nothing latched"
    (t_disarm,) = bench.times("^disarmed$")
    last_sample = log.column("mcu_time_us")[-1] * 1e-6
    assert t_disarm - last_sample <= PERIOD + 0.005  # within the last period
    assert [d for _, d in bench.applied()][-1] == 0


class _Watched(VirtualLink):
    """The virtual line, calling ``on_frame(frame)`` as each of the PC's frames is written:
    a signal (a Ctrl-C) or a fault can then land at a chosen frame."""

    on_frame = staticmethod(lambda frame: None)
    armed = False  # the PC has sent its ARM

    def write(self, data: bytes) -> int:
        for frame in P_.StreamDecoder().feed(bytes(data)):
            self.armed = self.armed or frame.type == MsgType.ARM
            self.on_frame(frame)
        return super().write(data)


def _watched_bench() -> tuple[Bench, _Watched]:
    bench = Bench()
    link = _Watched(bench.mcu)
    bench.link, bench.rig = link, SerialRig(link, P, clock=link)
    return bench, link


def _stopped(bench: Bench) -> bool:
    """Past the watchdog after the run: the MCU disarmed at 0 V, with no fault latched since."""
    bench.link.sleep_until(bench.link.now() + PAST_WATCHDOG_S)
    fw = bench.mcu.firmware
    return not fw.armed and fw.duty == 0 and not bench.times("^fault WATCHDOG")


def test_a_ctrl_c_as_the_run_sends_its_closing_disarm_still_disarms_the_mcu():
    """Ctrl-C lands as the run's closing DISARM is written: the stop is sent again (the rig
    counts as armed until the DISARM's ACK), and the MCU is disarmed, not armed and silent."""
    bench, link = _watched_bench()

    def on_frame(frame):
        if frame.type == MsgType.DISARM and link.armed and not hasattr(link, "hit"):
            link.hit = True
            raise KeyboardInterrupt

    link.on_frame = on_frame
    bench.rig.connect()
    with pytest.raises(RunAborted) as info:
        run(bench.rig, Supervisor(P), 0.3, P, RunLog(), pacer=RealTimePacer(PERIOD, clock=link))
    assert info.value.interrupted and getattr(link, "hit", False)
    assert _stopped(bench), bench.events[-5:]


def test_a_second_ctrl_c_while_the_run_stops_still_stops_the_motor():
    """A Ctrl-C mid-run at 5 V, then another at every motor command the stop sends: the run
    still ends in RunAborted with its log, the DISARM still reaches the MCU, and the motor
    is off at once, not after the watchdog's WATCHDOG_S."""
    bench, link = _watched_bench()
    periods = []

    def controller_obs(obs):
        periods.append(obs)
        if len(periods) == 10:
            raise KeyboardInterrupt
        return 5.0, "push"

    stopping = []

    def on_frame(frame):
        if len(periods) >= 10 and frame.type == MsgType.MOTOR_COMMAND:
            stopping.append(frame)
            raise KeyboardInterrupt

    link.on_frame = on_frame
    bench.rig.connect()
    log = RunLog()

    class Pushing:  # 5 V until the Ctrl-C at period 10
        def reset(self):
            pass

        __call__ = staticmethod(controller_obs)

    with pytest.raises(RunAborted) as info:
        run(bench.rig, Pushing(), 1.0, P, log, pacer=RealTimePacer(PERIOD, clock=link))
    assert info.value.interrupted and stopping
    assert len(log) == 9
    t_stop = link.now()
    assert _stopped(bench), bench.events[-5:]
    (t_disarm,) = bench.times("^disarmed")
    assert t_disarm - t_stop <= 0.005, "the DISARM went at once"


def test_a_fault_in_the_ack_of_the_runs_closing_disarm_is_raised():
    """The driver's fault line drops between the closing 0 V and the DISARM: the DISARM's ACK
    reports DRIVER, and the run says so (RunAborted from a RigFault naming it), rather than
    end as if clean and leave the next run to call it an earlier run's."""
    bench, link = _watched_bench()

    def on_frame(frame):
        if frame.type == MsgType.DISARM and link.armed:
            bench.mcu.driver_ok = False
            link.sleep_until(link.now() + 0.001)

    link.on_frame = on_frame
    bench.rig.connect()
    with pytest.raises(RunAborted, match="DRIVER") as info:
        run(bench.rig, Supervisor(P), 0.3, P, RunLog(), pacer=RealTimePacer(PERIOD, clock=link))
    assert isinstance(info.value.cause, RigFault)


class _Garbled(_Watched):
    """The watched line, with one bit flipped in the MCU's reply to each of the PC's frames
    that ``spoil(frame)`` picks (a line error on the way back)."""

    spoil = staticmethod(lambda frame: False)
    pending = 0
    flipped = 0

    def write(self, data: bytes) -> int:
        for frame in P_.StreamDecoder().feed(bytes(data)):
            self.pending += bool(self.spoil(frame))
        return super().write(data)

    def read(self, size: int = 1) -> bytes:
        out = bytearray(super().read(size))
        if self.pending and len(out) > 2:
            out[len(out) // 2] ^= 0x10
            self.pending -= 1
            self.flipped += 1
        return bytes(out)


def _closing_frames(link: _Garbled, periods: int):
    """``spoil`` for the run's closing frames: the MOTOR_COMMAND after its ``periods``, and
    every DISARM once armed."""
    commands = []

    def spoil(frame) -> bool:
        if frame.type == MsgType.MOTOR_COMMAND and link.armed:
            commands.append(frame)
            return len(commands) > periods
        return frame.type == MsgType.DISARM and link.armed

    return spoil


def test_line_errors_on_the_closing_acks_are_misses_and_the_run_still_ends_disarmed():
    """A bit flipped in the reply to the run's closing 0 V and in the reply to its DISARM:
    each is a miss (P4), sent again with a new seq, and the run ends as a clean one ends:
    its log whole, the MCU disarmed at 0 V, nothing latched."""
    bench = Bench()
    link = _Garbled(bench.mcu)
    bench.link, bench.rig = link, SerialRig(link, P, clock=link)
    sent = []
    spoil = _closing_frames(link, 15)

    def spoil_once(frame) -> bool:
        if frame.type in (MsgType.MOTOR_COMMAND, MsgType.DISARM) and link.armed:
            sent.append(frame.type)
        hit = spoil(frame)
        return hit and sent.count(frame.type) <= (16 if frame.type == MsgType.MOTOR_COMMAND else 1)

    link.spoil = spoil_once
    bench.rig.connect()
    log = run(bench.rig, Supervisor(P), 0.3, P, RunLog(), pacer=RealTimePacer(PERIOD, clock=link))
    assert len(log) == 15 and link.flipped == 2
    assert sent.count(MsgType.MOTOR_COMMAND) == 17 and sent.count(MsgType.DISARM) == 2, sent
    assert _stopped(bench), bench.events[-5:]
    bench.rig.close()


def test_a_reply_line_that_dies_as_the_run_ends_still_leaves_the_mcu_disarmed():
    """Every reply lost from the run's closing 0 V on (the MCU's TX line dead): the stop
    misses 3 times, the safe stop sends 0 V and DISARM blind, and the run says what failed
    (RunAborted from a RigFault); the MCU, which still hears the PC, is disarmed at 0 V
    with no WATCHDOG latched."""
    bench = Bench()
    link = _Garbled(bench.mcu)
    bench.link, bench.rig = link, SerialRig(link, P, clock=link)
    spoil = _closing_frames(link, 15)
    dead = [False]

    def spoil_from_then(frame) -> bool:
        dead[0] = dead[0] or spoil(frame)
        return dead[0]

    link.spoil = spoil_from_then
    bench.rig.connect()
    log = RunLog()
    with pytest.raises(RunAborted) as info:
        run(bench.rig, Supervisor(P), 0.3, P, log, pacer=RealTimePacer(PERIOD, clock=link))
    assert isinstance(info.value.cause, RigFault), info.value
    said = str(info.value)
    assert "no valid reply" in said and "as it ended, after its 15 periods" in said, said
    assert len(log) == 15
    assert _stopped(bench), bench.events[-5:]


def test_a_fault_latched_by_an_earlier_run_is_named_and_the_next_run_clears_it():
    """A session that left the MCU with a latched WATCHDOG (armed, then silent: a PC that
    froze). The next session reads the fault before its ARM: it warns with the fault's name
    and runs; its ARM clears the fault (PROTOCOL.md D3), and the run holds the rod."""
    from hardware.serial_rig import FaultBeforeRunWarning

    bench = Bench()
    rig, link = bench.rig, bench.link
    rig.connect()
    rig.write(1.0)
    link.sleep_until(link.now() + 0.3)  # the PC freezes armed: the watchdog trips
    rig.close()
    assert bench.times("^fault WATCHDOG")
    assert bench.mcu.firmware.faults == Fault.WATCHDOG
    link.open()  # the next session
    with pytest.warns(FaultBeforeRunWarning, match="WATCHDOG latched from before this run"):
        log, exc = bench.run(2.0)
    assert exc is None, exc
    assert len(log) == 100 and bench.mcu.firmware.faults == Fault(0)
    assert [text for _, text in bench.events if text.startswith("armed")] == [
        "armed",
        "armed (cleared WATCHDOG)",
    ]
    theta = log.column("theta_meas")  # the first session's push leaned it: it is caught
    assert max(abs(th) for th in theta) < 0.2 and abs(theta[-1]) < 0.02
    # a fault of this run still stops it: the warning is only for what came before
    assert bench.rig.faults_before_run == Fault.WATCHDOG


def test_first_read_before_arming_is_the_state_at_rest():
    bench = Bench(init=(0.1, 0.0, 0.5, 0.0))
    with bench.rig as rig:
        r = rig.read()
        assert r.x_counts == round(0.1 / P.x_resolution)
        assert r.theta_counts == round((0.5 - 3.141592653589793) / P.theta_resolution)
        assert not bench.times("armed"), "reading does not arm"
        assert rig.write(2.0) == pytest.approx(quantise_volts(2.0, 24, 255)[0])
        assert len(bench.times("^armed")) == 1


def test_the_watchdog_stops_the_motor_its_time_after_the_last_command():
    bench = Bench(init=(0.0, 0.0, 3.14159, 0.0))
    rig, link = bench.rig, bench.link
    rig.connect()
    rig.write(3.0)
    link.sleep_until(link.now() + 0.4)  # the PC goes silent
    with pytest.raises(RigFault, match="WATCHDOG") as info:
        rig.read()
    rig.close()
    (t_cmd,) = bench.times(r"^command .* applied=32$")
    (t_off,) = bench.times("fault WATCHDOG")
    assert WATCHDOG_S - 1e-9 <= t_off - t_cmd <= WATCHDOG_S + TICK_S + 1e-9
    # The message says what the PC measured, not what it assumes.
    text = str(info.value)
    last_cmd_ms = float(re.search(r"last motor command ([\d.]+) ms ago", text).group(1))
    assert 400.0 <= last_cmd_ms <= 405.0
    assert "last reply" in text
    assert not bench.after_first_stop("^armed"), "the stop must not re-arm"


def _check_safe_stop(bench: Bench, log: RunLog, exc: RunAborted) -> None:
    """The run ended in a safe stop right after the fault, with the whole log, and the MCU
    was left disarmed: nothing re-armed it after the fault."""
    assert isinstance(exc.cause, RigFault), exc.cause
    assert "0 V" in str(exc)
    periods = [int(p) for p in log.column("period")]
    assert periods == list(range(len(periods)))
    stopped = int(re.search(r"\(period (\d+)\)", str(exc)).group(1))
    assert len(log) in (stopped, stopped + 1)
    bench.link.sleep_until(bench.link.now() + 0.2)  # the MCU runs on after the PC stops
    assert not bench.mcu.firmware.armed and bench.mcu.firmware.duty == 0
    assert not bench.after_first_stop("^armed"), bench.events
    if bench.times("unplug"):  # the PC cannot reach the MCU: its watchdog stops it
        (t_unplug,) = bench.times("unplug")
        (t_fault,) = bench.times("fault WATCHDOG")
        # The Python MCU checks every TICK_S; the firmware every SAFETY_TICK_S, and its
        # events are seen at the end of the CHUNK_S of AVR time they happened in.
        late = avr.SAFETY_TICK_S + avr.CHUNK_S if bench.firmware else TICK_S
        assert t_fault - t_unplug <= WATCHDOG_S + late + 1e-9
    elif not bench.times("^reboot"):  # (a reset's timing has its own test)
        # Last good sample -> (at most one more period) -> 3 reply timeouts to detect the
        # fault -> the safe stop in the same call, so DISARM reaches the MCU within:
        t_stop = bench.times("disarmed")[-1]
        last_sample = log.column("mcu_time_us")[-1] * 1e-6
        assert t_stop - last_sample <= 2 * PERIOD + 3 * REPLY_TIMEOUT + 0.005


@pytest.mark.parametrize(
    "faults, stops, words",
    [
        # 1 % of bytes lost or corrupted: a reply is lost about one time in five, so within 3 s
        # three in a row are (or the corrupt frames trip the MCU's FRAMING_STORM): a safe stop
        ("drop=0.01,start=1", True, "RigFault"),
        ("flip=0.01,start=1", True, "RigFault"),
        ("drop=0.05,start=1", True, "no valid reply"),
        ("delay=0.03,start=1", True, "no valid reply"),
        ("dup,start=1", False, ""),
        ("mute=1", True, "no valid reply"),
        ("close=1", True, "vanished"),
        ("latch=1", True, "END_OF_TRAVEL"),
        ("reboot=1", True, "MCU reset"),
    ],
)
@pytest.mark.parametrize("seed", [0, 1])
def test_fault_injection(faults, stops, words, seed):
    _fault_run(Bench(faults, seed=seed), stops, words)


@pytest.mark.parametrize(
    "faults, stops, words",
    [
        ("flip=0.01,start=1", None, ""),
        ("delay=0.03,start=1", True, "no valid reply"),
        ("mute=1", True, "no valid reply"),
        ("close=1", True, "vanished"),
        ("reboot=1", True, "MCU reset"),
    ],
)
def test_fault_injection_against_the_firmware_under_simavr(faults, stops, words):
    _fault_run(Bench(faults, target="firmware"), stops, words, duration=2.5)


def test_the_firmware_under_simavr_swings_up_over_the_line():
    bench = Bench(init=(0.0, 0.0, 3.141592653589793, 0.0), target="firmware")
    controller = Supervisor(P)
    log, exc = bench.run(14.0, controller)
    assert exc is None, exc
    from controller.metrics import compute_metrics

    m = compute_metrics(log.arrays(), P, controller.K)
    assert m["caught_at"] is not None and m["caught_at"] <= 9.0, m
    assert not m["fell"] and m["endstop_hits"] == 0 and m["theta_late_max"] < 0.05


def test_the_watchdog_of_the_firmware_under_simavr():
    bench = Bench(init=(0.0, 0.0, 3.14159, 0.0), target="firmware")
    rig, link = bench.rig, bench.link
    rig.connect()
    rig.write(3.0)
    link.sleep_until(link.now() + 0.4)
    with pytest.raises(RigFault, match="WATCHDOG"):
        rig.read()
    rig.close()
    (t_cmd,) = bench.times(r"^command .* applied=32$")
    (t_off,) = bench.times("fault WATCHDOG")
    # t_cmd is when the ACK came out, ~1.3 ms after the command was in.
    assert WATCHDOG_S - 0.003 <= t_off - t_cmd <= WATCHDOG_S + 0.001
    assert not bench.after_first_stop("^armed")


@pytest.mark.parametrize("boots_at", [0.05, 0.35, 2.5])
def test_connect_waits_for_an_mcu_that_the_port_opening_reset(boots_at):
    """Opening the port resets many boards (an Arduino's DTR line): the firmware answers only
    after its bootloader, 0.5-2 s later; an emulator process still starting answers late too.
    Three DISARMs 10 ms apart called such a port silent (a CI run failed so)."""
    bench = Bench()
    handle = bench.mcu.firmware.handle
    heard = []
    bench.mcu.firmware.handle = lambda frame, now, us: (
        heard.append(now) if now < boots_at else handle(frame, now, us)
    )
    bench.rig.connect()
    assert bench.rig.version is not None
    assert boots_at <= bench.link.now() <= boots_at + 0.11, bench.link.now()
    # It asks no faster than every 0.1 s meanwhile (a bootloader is not flooded).
    assert len(heard) <= boots_at / 0.1 + 1, heard
    log, exc = bench.run(0.5)
    assert exc is None, exc
    assert len(log.arrays()["t"]) == 25


def test_a_port_where_nothing_answers_says_so_after_the_connect_timeout():
    bench = Bench()
    bench.mcu.firmware.handle = lambda frame, now, us: None
    rig = SerialRig(bench.link, P, clock=bench.link, connect_timeout=1.0)
    with pytest.raises(RigFault) as err:
        rig.connect()
    said = str(err.value)
    assert "nothing on 'virtual://mcu' answered" in said and "list_ports" in said, said
    assert "baud" in said and "firmware" in said, said
    assert 1.0 <= bench.link.now() <= 1.11, bench.link.now()
    assert not [t for t, e in bench.events if "armed" in e and "disarmed" not in e]


def test_a_pre_v1_1_mcu_is_named_at_connect():
    bench = Bench()
    handle = bench.mcu.firmware.handle
    bench.mcu.firmware.handle = lambda frame, now, us: (
        None if frame.type == 0x05 else handle(frame, now, us)
    )
    with pytest.raises(RigFault, match="predates protocol v1.1"):
        bench.rig.connect()


def test_a_pwm_range_mismatch_is_named_at_connect():
    bench = Bench()
    rig = SerialRig(bench.link, P.replace(pwm_levels=1023), clock=bench.link)
    with pytest.raises(RigFault, match="pwm_levels=255"):
        rig.connect()


def _fault_run(bench: Bench, stops, words, duration: float = 4.0) -> None:
    log, exc = bench.run(duration)
    periods = round(duration * P.control_rate)
    assert len(log) >= 50, "the run went on for the fault-free second"
    asked = {quantise_volts(u, P.voltage_limit, P.pwm_levels)[1] for u in log.column("u_cmd")}
    assert {a for a, _ in bench.applied()} <= asked | {0}, "applied a duty the PC never sent"
    if stops is None:
        stops = exc is not None
        assert stops or len(log) == periods
    if stops:
        assert exc is not None, "the fault must stop the run"
        assert words in str(exc)
        _check_safe_stop(bench, log, exc)
    else:
        assert exc is None, exc
        assert len(log) == periods


def test_a_reset_ends_the_run_within_two_periods_and_says_so():
    bench = Bench("reboot=1")
    log, exc = bench.run(4.0)
    t_end = bench.link.now()  # the run returned after its safe stop
    (t_reboot,) = bench.times("^reboot")
    assert "MCU reset" in str(exc) and "re-centre" in str(exc)
    assert t_end - t_reboot <= 2 * PERIOD
    assert not bench.after_first_stop("^armed")
    assert not bench.mcu.firmware.armed


def test_a_reset_before_any_command_is_seen_from_the_clock():
    """Before the first command nothing is armed, so only the MCU clock shows a reset."""
    bench = Bench()
    rig, link = bench.rig, bench.link
    rig.connect()
    rig.read()
    link.sleep_until(link.now() + 0.5)
    rig.read()
    bench.mcu._reboot(link.now())  # as a reset button would
    with pytest.raises(RigFault, match="clock went back"):
        rig.read()


def test_after_a_fault_writes_never_arm_again():
    bench = Bench("latch=0.5")
    rig, link = bench.rig, bench.link
    rig.connect()
    with pytest.raises(RigFault, match="END_OF_TRAVEL"):
        for _ in range(100):
            rig.write(1.0)
            link.sleep_until(link.now() + PERIOD)
    assert rig.write(0.0) == 0.0  # the loop's final zero: a no-op
    with pytest.raises(RigFault, match="disarmed after a stop"):
        rig.write(2.0)
    rig.close()
    assert len(bench.times("^armed")) == 1
    assert bench.mcu.firmware.faults == Fault.END_OF_TRAVEL, "the fault stays latched"


def test_a_refused_arm_is_a_clear_error():
    bench = Bench()
    rig = bench.rig
    rig.connect()
    bench.mcu.firmware.x_limit_counts = -1  # the cart reads as beyond the rail
    with pytest.raises(RigFault, match="refused to arm"):
        rig.write(1.0)
    assert not bench.mcu.firmware.armed


def test_same_seed_same_faulty_run():
    a_log, a_exc = Bench("drop=0.02,flip=0.01,start=0.5", seed=3).run(3.0)
    b_log, b_exc = Bench("drop=0.02,flip=0.01,start=0.5", seed=3).run(3.0)
    assert a_log.rows == b_log.rows
    assert str(a_exc) == str(b_exc)


def test_the_reply_time_is_the_wire_time_plus_handling():
    bench = Bench()
    log, _ = bench.run(0.5)
    wire = (7 + 21) * 10 / P_.BAUD  # STATE_REQUEST + STATE_REPLY, 8N1
    assert log.column("rtt_ms")[1:] == pytest.approx((wire + HANDLING_S) * 1e3, rel=1e-6)


def test_a_line_that_does_not_take_the_bytes_is_named_so_not_a_vanished_port():
    """A real pty whose other end never reads (an MCU that hangs, an adapter that stalls):
    the output buffer fills, pyserial's write times out, and the message says the port is
    open but the line did not take the bytes, with how long the write took, not that the
    port vanished."""
    import os

    import serial

    master, slave = os.openpty()
    try:
        port = serial.Serial(os.ttyname(slave), P_.BAUD, timeout=0.001, write_timeout=0.05)
        rig = SerialRig(port, Params())
        rig.ser = port  # as connect() leaves it; no MCU answers here
        with pytest.raises(RigFault) as caught:
            for _ in range(64):
                rig._send(b"\x55" * 4096)
        text = str(caught.value)
        assert "the port is open, but the line did not take them" in text, text
        assert "vanished" not in text and re.search(
            r"took \d+\.\d ms, past its write timeout", text
        )
        port.close()
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("latch", [False, True], ids=["nothing-latched", "a-fault-latched"])
def test_a_lost_arm_ack_is_asked_about_never_answered_with_a_second_arm(latch):
    """The reply to the run's ARM is corrupted on the way back. Sending the ARM again would be
    a second ARM in one run, and it would clear (D3), unreported, a fault the MCU latched
    since the first: END_OF_TRAVEL 2 ms after it, here. The PC asks for the state instead:
    armed, the run goes on; with the fault, it stops and names it."""
    bench = Bench(faults="latch=0.002" if latch else "")
    link = _Garbled(bench.mcu)
    bench.link, bench.rig = link, SerialRig(link, P, clock=link)
    arms = []

    def spoil(frame) -> bool:
        if frame.type == MsgType.ARM:
            arms.append(frame)
            return len(arms) == 1
        return False

    link.spoil = spoil
    bench.rig.connect()
    log = RunLog()
    pacer = RealTimePacer(PERIOD, clock=link)
    if latch:
        with pytest.raises(RunAborted, match="END_OF_TRAVEL"):
            run(bench.rig, Supervisor(P), 0.3, P, log, pacer=pacer)
    else:
        run(bench.rig, Supervisor(P), 0.3, P, log, pacer=pacer)
        assert len(log) == 15
    assert len(arms) == 1 and link.flipped == 1, arms
    assert not any("cleared" in text for _, text in bench.events), bench.events
    assert _stopped(bench) or latch, bench.events[-5:]
    assert not bench.mcu.firmware.armed


def test_a_ctrl_c_while_the_arm_is_awaited_still_disarms_the_mcu():
    """Ctrl-C lands after the ARM has gone out and before its ACK is read: the rig counts as
    armed from the ARM's sending, so the run's stop sends 0 V and DISARM (it sent nothing,
    and the MCU stayed armed and silent until its watchdog tripped)."""

    class Interrupting(_Watched):
        def read(self, size: int = 1) -> bytes:
            if self.armed and not getattr(self, "hit", False):
                self.hit = True
                self.sleep_until(self.now() + 0.001)  # the ARM reaches the MCU
                raise KeyboardInterrupt
            return super().read(size)

    bench = Bench()
    link = Interrupting(bench.mcu)
    bench.link, bench.rig = link, SerialRig(link, P, clock=link)
    bench.rig.connect()
    with pytest.raises(RunAborted) as info:
        run(bench.rig, Supervisor(P), 0.3, P, RunLog(), pacer=RealTimePacer(PERIOD, clock=link))
    assert info.value.interrupted and link.hit
    assert bench.times("^armed"), bench.events
    assert _stopped(bench), bench.events[-5:]
