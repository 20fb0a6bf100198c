"""The commissioning steps in virtual time, against the emulator's MCU and its twin."""

from __future__ import annotations

import math

import numpy as np

import pytest

from controller.params import Params
from hardware import commissioning as steps
from hardware.emulator import EmulatorSetup, Mcu, parse_faults
from hardware.serial_rig import SerialRig
from hardware.virtual import VirtualLink

P = Params()


def _rig(faults: str = "", init=(0.0, 0.0, math.pi, 0.0)) -> tuple[SerialRig, VirtualLink]:
    link = VirtualLink(Mcu(P, EmulatorSetup(init, faults=parse_faults(faults))))
    rig = SerialRig(link, P, clock=link)
    rig.connect()
    return rig, link


def test_the_hand_steps_pass_when_the_encoders_count_the_right_way():
    rig, link = _rig("push=0.5,tilt=2.0")
    asked: list[str] = []
    cart = steps.encoder_sign(rig, "x", asked.append, clock=link, wait=3.0)
    rod = steps.encoder_sign(rig, "theta", asked.append, clock=link, wait=3.0)
    assert cart.ok and rod.ok, (cart.line(), rod.line())
    assert "+X" in asked[0] and "tilt" in asked[1]
    rig.close()


def test_the_hand_counts_from_the_pcs_first_frame_so_a_late_pc_still_sees_it():
    """The emulator ran 20 s before the PC opened the port (a user who started it first):
    the push at 0.5 s and the tilt at 2 s still come while the hand steps listen."""
    link = VirtualLink(
        Mcu(P, EmulatorSetup((0.0, 0.0, math.pi, 0.0), faults=parse_faults("push=0.5,tilt=2.0")))
    )
    link.sleep_until(20.0)  # nothing heard yet: the twin hangs untouched
    assert link.mcu.rig.state()[0] == 0.0
    rig = SerialRig(link, P, clock=link)
    rig.connect()
    cart = steps.encoder_sign(rig, "x", lambda text: None, clock=link, wait=3.0)
    rod = steps.encoder_sign(rig, "theta", lambda text: None, clock=link, wait=3.0)
    assert cart.ok and rod.ok, (cart.line(), rod.line())
    rig.close()


def test_a_hand_step_without_motion_fails_with_what_to_do():
    rig, link = _rig()
    step = steps.encoder_sign(rig, "x", lambda text: None, clock=link, wait=1.0)
    assert not step.ok and "moved only 0 counts" in step.seen and "cable" in step.fix
    assert step.line().startswith("[FAIL] cart encoder")
    rig.close()


def test_the_motor_pulse_moves_the_cart_toward_plus_x_and_the_round_trip_is_measured():
    rig, link = _rig()
    motor = steps.motor_sign(rig, P, clock=link)
    assert motor.ok and motor.value == "3", motor.line()  # the first pulse moved it
    assert "did not move" not in motor.seen
    rig.close()
    rig, link = _rig()
    trip = steps.round_trip(rig, clock=link, n=20)
    assert trip.ok and "median" in trip.seen
    rig.close()


def test_no_port_that_answers_is_a_fail_with_the_fix():
    step = steps.find_port(["/dev/nonexistent-rig-port"], P)
    assert not step.ok and "/dev/nonexistent-rig-port" in step.seen and "firmware" in step.fix


def test_the_whole_procedure_in_virtual_time_fits_the_emulators_defaults_within_3_percent(
    tmp_path,
):
    """scripts/commission.py's steps in its order, on the emulator's MCU with its default
    parameters over the virtual line (deterministic, so the bar does not depend on the
    machine's load), the PC on the defaults as a user's first run: the hand steps, the round
    trip, the motor pulse, 3 chirps of 8 s (each after the rod hangs still: the emulated hinge
    has a bearing's damping), then the fit its step writes. C1, C2 and F_c come out within 3 %
    of the emulator's twin."""
    from controller.runlog import RunLog, read_log
    from hardware.emulator.mcu import emulated_params
    from twin.fitting.fit_report import choose, misfit
    from twin.fitting.identify import RigLog, fit_menu, split

    params, truth = P, emulated_params()
    mcu = Mcu(
        truth, EmulatorSetup((0.0, 0.0, math.pi, 0.0), faults=parse_faults("push=0.5,tilt=2.0"))
    )
    link = VirtualLink(mcu)

    def session() -> SerialRig:  # the script opens the port anew for each phase
        link.open()
        rig = SerialRig(link, params, clock=link)
        rig.connect()
        return rig

    said: list[str] = []
    with session() as rig:
        for step in (
            steps.encoder_sign(rig, "x", said.append, clock=link, wait=3.0),
            steps.encoder_sign(rig, "theta", said.append, clock=link, wait=3.0),
            steps.round_trip(rig, clock=link),
        ):
            assert step.ok, step.line()
    with session() as rig:
        step = steps.motor_sign(rig, params, clock=link)
        assert step.ok, step.line()
    paths = []
    # 8 s, not less: over chirp seeds 0-2, 3-5 and 6-8, 6 s chirps left the largest error of
    # C1, C2, F_c at 0.94, 0.19, 1.66 % (8 s: 0.16, 0.11, 0.73 %) and the chosen hinge
    # structure at 1.17, 1.65, 1.35 floors (8 s: 1.08, 1.09, 1.10), for about a fifth less time
    for k in range(3):
        path = tmp_path / f"emu-chirp{k}.csv"
        log = RunLog(path)
        with session() as rig:
            steps.excite(rig, params, 8.0, k, log, clock=link)
        log.close()
        paths.append(path)
    logs = [RigLog.from_arrays(p.name, read_log(p)) for p in paths]
    train, validation = split(logs)
    fits = fit_menu(train, validation, params)  # commission.py's fit step
    result = choose(fits)
    assert misfit(result) is None, [(f.structure, f.validation_rms) for f in fits]  # a PASS
    for name in ("motor_gain", "motor_damping", "cart_friction"):
        assert result.values[name] == pytest.approx(getattr(truth, name), rel=0.03), (
            name,
            result.structure,
            result.values,
        )


def _chirp_logs(tmp_path, truth, seconds: float) -> list[str]:
    from controller.runlog import RunLog
    from twin.scenarios import run_scenario

    paths = []
    for seed in (0, 1, 2):
        path = tmp_path / f"lab-chirp{seed}.csv"
        log = RunLog(path)
        run_scenario("chirp", truth, seed, duration=seconds, log=log)
        log.close()
        paths.append(str(path))
    return paths


#: A rack whose friction swings by +/-0.5 N every 2 cm (a 49-knot map): physics outside the
#: fit's menu, which the twin runs.
RIPPLED = tuple(0.5 * (-1) ** k for k in range(49))


@pytest.mark.parametrize(
    "rack, verdict, code",
    [((), "[PASS]", 0), (RIPPLED, "[FAIL]", 1)],
    ids=["in-menu", "out-of-menu"],
)
def test_the_fit_step_fails_a_fit_past_the_misfit_gate(tmp_path, rack, verdict, code):
    """commission.py --refit (step 7 alone) on chirp logs of a twin with hidden drive and
    friction: in-menu physics passes; a rippled rack, which no structure of the menu has,
    makes Coulomb miss, the menu is tried, and the best is still past the fail bar (147 floors
    against twin.fitting.fit_report.FAIL_FLOORS, 50): FAIL on
    screen, exit 1, and the TOML written to look at. (The menu is cut to Coulomb and direction
    to save the test time: each structure of it misses a ripple alike.)"""
    from tests.common import run_script

    truth = P.replace(motor_gain=0.58, motor_damping=3.1, cart_friction=0.95, latency=0.006)
    paths = _chirp_logs(tmp_path, truth.replace(rack_friction_map=rack), 6.0)
    r = run_script(
        "scripts/commission.py",
        "--name",
        "lab",
        "--rigs",
        str(tmp_path),
        "--structures",
        "coulomb",
        "direction",
        "--refit",
        *paths,
        timeout=600,
    )
    assert r.returncode == code, r.stdout + r.stderr
    assert r.stdout.count(verdict) == 1 and "[PASS]" not in r.stdout.replace(verdict, "")
    assert (tmp_path / "lab.toml").is_file()
    if code:
        assert "fitting the other structures" in r.stdout
        assert "quantisation floor" in r.stderr and "do not use it" in r.stderr


def test_a_rod_that_never_settles_is_a_fail_that_says_how_far_it_swings_and_what_to_do():
    """The emulator's hinge, as the twin's, has no friction by default: after one chirp the
    rod swings on for ever, and the second excitation gives up after 60 s with the swing it
    saw and the fix; with a bearing's damping, the same excitations follow one another."""
    from controller.runlog import RunLog

    def two_chirps(params) -> str:
        link = VirtualLink(Mcu(params, EmulatorSetup((0.0, 0.0, math.pi, 0.0))))
        for k in range(2):
            link.open()
            rig = SerialRig(link, params, clock=link)
            rig.connect()
            try:
                steps.excite(rig, params, 4.0, k, RunLog(None), clock=link)
            except RuntimeError as exc:
                return str(exc)
            finally:
                rig.close()
        return "both ran"

    said = two_chirps(P)
    assert "did not come to rest within 60 s" in said and "rod_damping=0" in said, said
    swing = int(said.split("swings by ")[1].split(" counts")[0])
    assert swing > 10, said  # counts over the last second: the chirp's swing, undamped
    assert two_chirps(P.replace(rod_damping=0.002)) == "both ran"


def test_a_slow_mcus_logs_fit_within_3_percent_for_the_first_command_is_0_volts():
    """An MCU whose replies come 7.6 ms late (``delay``): every command acts 10.3 ms after its
    sample, but the first one, which goes out with the ARM before the delay begins, acted after
    4.3 ms. The excitations command 0 V in that first period (controller.openloop.FromRest), so
    nothing moves early, and the chirp logs (6 s, noise-free counts) fit within 3 % with the
    latency on a grid point next to the 10.3 ms (10 or 11 ms: which one depends on how each
    chirp's rod came to rest), and the latency's interval holds it. (With the first period at
    the chirp's 3 V, Stribeck fits of such logs were 14-87 % off.)"""
    from controller.runlog import RunLog
    from twin.fitting.identify import RigLog, fit, split

    truth = P.replace(motor_gain=0.61, motor_damping=2.7, cart_friction=1.1, rod_damping=0.002)
    link = VirtualLink(
        Mcu(truth, EmulatorSetup((0.0, 0.0, math.pi, 0.0), faults=parse_faults("delay=0.0076")))
    )
    pc = P.replace(rod_damping=0.002)
    logs = []
    for k in range(3):
        link.open()
        rig = SerialRig(link, pc, reply_timeout=0.03, clock=link)
        rig.connect()
        log = steps.excite(rig, pc, 6.0, k, RunLog(None), clock=link)  # commission.py's chirp
        rig.close()
        assert log.arrays()["u"][0] == 0.0 and log.arrays()["u"][1] != 0.0
        logs.append(RigLog.from_arrays(f"chirp{k}", log.arrays()))
    result = fit(*split(logs), pc, "coulomb")
    for name in ("motor_gain", "motor_damping", "cart_friction"):
        assert result.values[name] == pytest.approx(getattr(truth, name), rel=0.03), name
    assert result.values["latency"] in (pytest.approx(0.010), pytest.approx(0.011))
    # and its interval holds the truth: a step each side of the profile's, here 11 +/- 1 ms
    assert abs(result.values["latency"] - 0.0103) <= result.intervals["latency"]


def test_a_swinging_rod_is_seen_at_every_phase_of_its_swing():
    """--still-timeout 0 records at once and must say whether the rod still swings. Two reads
    0.2 s apart straddle a turning point at some phase of the swing and read a swinging rod as
    still (a CI run recorded a swinging rod without the warning); watched for one whole period
    of the swing, the rod's swing is seen whatever the phase at which the watch begins."""
    from controller.runlog import RunLog

    params = P.replace(rod_damping=0.0)  # a frictionless hinge: the chirp's swing never ends
    link = VirtualLink(Mcu(params, EmulatorSetup((0.0, 0.0, math.pi, 0.0))))
    rig = SerialRig(link, params, clock=link)
    rig.connect()
    steps.excite(rig, params, 2.0, 0, RunLog(None), clock=link)  # the README's 2 s chirp
    window = params.hanging_period + steps.STILL_POLL_S
    two_reads, watched = [], []
    # 26 starts, each a period and about 0.3 s after the last: their phases walk through the
    # swing (the two reads found 0 counts at one of them)
    for _ in range(26):
        link.sleep_until(link.now() + steps.STILL_POLL_S)
        first = rig.read().theta_counts
        link.sleep_until(link.now() + 0.2)
        two_reads.append(abs(rig.read().theta_counts - first))
        watched.append(steps.rod_swing(rig, window, clock=link))
    rig.close()
    assert min(two_reads) <= 1, two_reads  # the blind phase that the two reads had
    assert min(watched) > 1, watched  # every watch sees the swing
    assert max(watched) - min(watched) <= 2, watched  # one period: the whole swing each time


def test_a_chirp_that_cannot_break_the_cart_away_runs_again_louder_and_moves_it():
    """An emulated rack whose breakaway is 2.2 N (F_c 1.9 N + F_s 0.3 N) against a drive of
    0.61 N/V: the default chirp (3 V, 0.8-1.2x by seed) leaves the cart stuck, a log that tells
    a fit nothing. commission.py runs such a chirp again 1.5x louder, until it moves the cart;
    at the excitation cap it stops with what to check."""
    from controller.runlog import RunLog
    from hardware.emulator.mcu import emulated_params

    truth = emulated_params().replace(motor_gain=0.61, cart_friction=1.9, stribeck_friction=0.3)
    link = VirtualLink(Mcu(truth, EmulatorSetup((0.0, 0.0, math.pi, 0.0))))
    params, played, logs = P.replace(rod_damping=truth.rod_damping), [], []
    for _ in range(4):
        link.open()
        rig = SerialRig(link, params, clock=link)
        rig.connect()
        logs.append(steps.excite(rig, params, 6.0, 0, RunLog(None), clock=link))
        rig.close()
        played.append(params.chirp_amplitude)
        louder = steps.louder_chirp(logs[-1], params)
        if louder is None:
            break
        params = louder
    travel = [float(np.ptp(log.column("x_meas"))) for log in logs]
    assert played == [3.0, 4.5], (played, travel)
    assert travel[0] < 0.005 <= travel[1], travel  # stuck at 3 V; it slides at 4.5 V
    with pytest.raises(RuntimeError, match="excitation cap of 6 V .*check that the motor"):
        steps.louder_chirp(logs[0], params.replace(chirp_amplitude=6.0))


def test_a_motor_pulse_the_rack_holds_is_given_again_louder_and_a_dead_motor_fails_at_the_cap():
    """The rack of 2.2 N breakaway holds the +3 V pulse (1.8 N of drive): the step gives it
    again at 4.5 V, which moves the cart toward +X, and says so; its value, 4.5 V, is where
    commission.py starts the chirps. Each pulse is a run of its own: armed, then disarmed. A
    rig whose cart nothing moves fails only at the excitation cap (6 V), naming the pulses."""
    from hardware.emulator.mcu import emulated_params

    events = []
    truth = emulated_params().replace(motor_gain=0.61, cart_friction=1.9, stribeck_friction=0.3)
    mcu = Mcu(
        truth, EmulatorSetup((0.0, 0.0, math.pi, 0.0)), on_event=lambda t, e: events.append(e)
    )
    link = VirtualLink(mcu)
    rig = SerialRig(link, P, clock=link)
    rig.connect()
    motor = steps.motor_sign(rig, P, clock=link)
    rig.close()
    assert motor.ok and motor.value == "4.5", motor.line()
    assert "(3 V did not move it)" in motor.seen, motor.seen
    arming = [e for e in events if e.startswith(("armed", "disarmed"))]
    assert arming == ["armed", "disarmed"] * 2, arming
    assert not mcu.firmware.armed and not mcu.firmware.faults
    stuck = emulated_params().replace(cart_friction=20.0)
    link = VirtualLink(Mcu(stuck, EmulatorSetup((0.0, 0.0, math.pi, 0.0))))
    rig = SerialRig(link, P, clock=link)
    rig.connect()
    dead = steps.motor_sign(rig, P, clock=link)
    rig.close()
    assert not dead.ok and "+6 V for 0.3 s moved the cart 0 counts" in dead.seen, dead.line()
    assert "(3, 4.5 V did not move it)" in dead.seen and "supply and wiring" in dead.fix
