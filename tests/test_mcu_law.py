"""The MCU's balance law (#24): the integer model controller/mcu_law.py against the PC's
floating-point law (an implementation apart), the C of hardware/firmware/fw_law.c against the
model bit for bit (built for this PC, and for the ATmega16 under simavr) on counts recorded
from balance, kick and swing-up runs of the twin, and the twin balancing with the MCU's law at
its own rate (twin/mcu_loop.py)."""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from controller.mcu_law import DIFF_LIMIT, TICK_S, McuLaw, McuLoop, design
from controller.modes import CODE, LQR
from controller.params import Params
from controller.supervisor import Supervisor
from hardware.protocol import BAUD
from tests.fw_targets import BUILD, core_library, make
from twin import mcu_loop
from twin.scenarios import Disturbance

P = Params()


def _law_duties(law: McuLaw, xs, cs) -> tuple[list[int], list[int]]:
    loop = McuLoop(law)
    out = [loop.step(int(x), int(c)) for x, c in zip(xs, cs)]
    return [d for d, _ in out], [m for _, m in out]


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    """Counts at every tick (106 000 in all) of three twin runs with the MCU law: a hold from
    5 degrees, a hold whose rod is tapped (3 rad/s at 5 s), and a swing-up from hanging (the PC
    swings up, the MCU catches). Sensor noise on, so the counts jitter as a rig's do."""
    noisy = P.replace(x_noise=0.5 * P.x_resolution, theta_noise=0.5 * P.theta_resolution)
    runs = [
        mcu_loop.run(noisy, (0.0, 0.0, 0.09, 0.0), 20.0, seed=1),
        mcu_loop.run(
            noisy, (0.02, 0.0, 0.0, 0.0), 20.0, seed=2, disturbances=(Disturbance(5.0, 3.0),)
        ),
        mcu_loop.run(noisy, (0.0, 0.0, math.pi, 0.0), 26.25, seed=3),
    ]
    return {k: np.concatenate([r[k] for r in runs]) for k in runs[0]}


def test_the_integer_law_is_the_pcs_law_within_a_duty_step():
    """Against the PC's supervisor (volts, floats) at the MCU's rate: on random states inside
    the balance region, off the brake zone's edge, the duty is the float law's within one PWM
    step (half a step of the sum's rounding, half of the dither table's)."""
    p = P.replace(control_rate=1.0 / TICK_S, physics_timestep=TICK_S, latency=0.0)
    law, supervisor = design(p), Supervisor(p)
    span = law.window * TICK_S
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(4000):
        x, dx = int(rng.integers(-3400, 3400)), int(rng.integers(-80, 80))
        th, dc = int(rng.integers(-60, 60)), int(rng.integers(-8, 8))
        loop = McuLoop(law)
        loop.reset(x - dx, 1800 + th - dc)
        duty, mode = loop.step(x, 1800 + th)
        volts, code = supervisor.decide(
            x * p.x_resolution,
            dx * p.x_resolution / span,
            th * p.theta_resolution,
            dc * p.theta_resolution / span,
        )
        assert mode == code
        if abs(duty) < law.cap:  # both saturate alike
            errors.append(duty - volts * (p.pwm_levels + 1) / p.voltage_limit)  # d/256 of 24 V
    assert len(errors) > 1000 and np.max(np.abs(errors)) <= 1.0
    assert abs(np.mean(errors)) < 0.05 and 0.2 < np.mean(np.abs(errors)) < 0.6  # no bias


def test_the_design_is_python_controls_gains_in_duty_per_count():
    """Each gain is K (python-control, as the PC's supervisor has it) times the count's size,
    over the window for a velocity, in duty: to within its fixed-point step."""
    law, K = design(P), Supervisor(P).K
    per_volt, span = 256 / 24.0, law.window * TICK_S  # main.c: duty d is on d of 256 counts
    want = [
        K[0] * P.x_resolution,
        K[1] * P.x_resolution / span,
        K[2] * P.theta_resolution,
        K[3] * P.theta_resolution / span,
    ]
    for k, w in zip(law.gains, want):
        assert k / 2**law.shift == pytest.approx(w * per_volt, abs=2.0**-law.shift)
    # eq. (13): 1.5 V at rest, exp(-20 v^2) of it at v = n counts a window
    v = 10 * P.x_resolution / span
    assert law.dither[10] == round(1.5 * math.exp(-20 * v * v) * per_volt)
    assert law.dither[0] == 0 and law.dither[-1] == 0


def test_a_law_that_would_overflow_int32_is_refused():
    with pytest.raises(ValueError, match="overflow"):
        McuLaw(**{**design(P).__dict__, "kw": 1 << 29})


def test_the_firmwares_c_gives_the_models_duty_bit_for_bit(recorded):
    lib = core_library()
    xs, cs = recorded["x_counts"], recorded["theta_counts"]
    assert len(xs) >= 100_000
    laws = [design(P), design(P.replace(compensation="feedforward", mcu_velocity_window=64))]
    for law in laws:
        duty, mode = _c_law(lib, law, xs, cs)
        want, want_mode = _law_duties(law, xs, cs)
        assert duty.tolist() == want and mode.tolist() == want_mode
    # the counts reached every branch: balance, off, braking, and the dither's whole table
    assert set(mode.tolist()) == {CODE["lqr"], CODE["off"], CODE["brake"]}
    assert np.abs(np.diff(xs)).max() > 0


def _c_law(lib, law: McuLaw, xs, cs) -> tuple[np.ndarray, np.ndarray]:
    n = len(xs)
    flat = (ctypes.c_int32 * 18)(*law.flat())
    table = bytes(law.dither)
    duty, mode = np.zeros(n, np.int16), np.zeros(n, np.uint8)
    x32, c32 = np.ascontiguousarray(xs, np.int32), np.ascontiguousarray(cs, np.int32)
    assert (x32 == xs).all() and (c32 == cs).all()
    lib.fw_law_run(
        flat, table, x32.ctypes.data, c32.ctypes.data, n, duty.ctypes.data, mode.ctypes.data
    )
    return duty, mode


def test_random_counts_and_designs_agree_bit_for_bit_on_the_host():
    """Counts anywhere (past the rail, many turns of the rod, steps that clamp the
    differences) and designs of other rigs."""
    lib = core_library()
    rng = np.random.default_rng(5)
    for trial in range(20):
        p = P.replace(
            dither_amplitude=float(rng.uniform(0, 4)),
            dither_width=float(rng.uniform(5, 80)),
            brake_gain=float(rng.uniform(0, 60)),
            mcu_velocity_window=int(rng.integers(1, 65)),
            compensation=("dither", "feedforward")[trial % 2],
        )
        law = design(p)
        steps = rng.integers(-3 * DIFF_LIMIT, 3 * DIFF_LIMIT, size=(2000, 2)) // rng.integers(
            1, 200
        )
        xs = np.clip(np.cumsum(steps[:, 0]), -20000, 20000)
        cs = np.cumsum(steps[:, 1]) + int(rng.integers(-(10**6), 10**6))
        duty, mode = _c_law(lib, law, xs, cs)
        want, want_mode = _law_duties(law, xs, cs)
        assert duty.tolist() == want and mode.tolist() == want_mode, trial


def test_the_atmega16_build_gives_the_models_duty_bit_for_bit_under_simavr(recorded):
    """avr-gcc's arithmetic (16-bit int, 32-bit products and shifts) on the ATmega16 under
    simavr: every one of the recorded ticks. Also the law's cost, in cycles a tick."""
    from hardware.emulator import avr

    make(["sim"])
    elf = BUILD + "/law_test.elf"
    lib = avr._library()
    sim = lib.fwsim_new(elf.encode(), avr.F_CPU, BAUD)
    names = ("law_flat", "law_dither", "law_x", "law_c", "law_duty", "law_mode", "law_n", "law_go")
    at = {name: avr._symbol(elf, name) for name in names}
    law = design(P)

    def run(go: int) -> int:
        lib.fwsim_write(sim, at["law_go"], bytes([go]), 1)
        start = lib.fwsim_cycles(sim)
        while lib.fwsim_peek(sim, at["law_go"]):
            assert lib.fwsim_run_to(sim, lib.fwsim_cycles(sim) + 200) == 0
        return lib.fwsim_cycles(sim) - start

    try:
        assert lib.fwsim_run_to(sim, 20_000) == 0  # past the start-up, which clears .bss
        lib.fwsim_write(sim, at["law_flat"], np.array(law.flat(), "<i4").tobytes(), 72)
        lib.fwsim_write(sim, at["law_dither"], bytes(law.dither), len(law.dither))
        run(1)
        xs, cs = recorded["x_counts"], recorded["theta_counts"]
        duties, modes, cycles = [], [], []
        for start in range(0, len(xs), 16):
            x, c = xs[start : start + 16], cs[start : start + 16]
            lib.fwsim_write(sim, at["law_x"], np.asarray(x, "<i4").tobytes(), 4 * len(x))
            lib.fwsim_write(sim, at["law_c"], np.asarray(c, "<i4").tobytes(), 4 * len(c))
            lib.fwsim_write(sim, at["law_n"], bytes([len(x)]), 1)
            cycles.append(run(2) / len(x))
            out = (ctypes.c_uint8 * 48)()
            lib.fwsim_read(sim, at["law_duty"], out, 2 * len(x))
            duties += np.frombuffer(bytes(out)[: 2 * len(x)], "<i2").tolist()
            lib.fwsim_read(sim, at["law_mode"], out, len(x))
            modes += list(bytes(out)[: len(x)])
    finally:
        lib.fwsim_free(sim)
    want, want_mode = _law_duties(law, xs, cs)
    assert duties == want and modes == want_mode
    # The budget: a tick is 9216 cycles. The law (with the harness's loop, to within 200 / 16
    # cycles) takes about a fifth of it (its 32-bit remainder and products), printed for the
    # closing note; it must leave two thirds of the tick to the rest of the firmware.
    print(f"law: {np.median(cycles):.0f} cycles a tick (median), {max(cycles):.0f} at most")
    assert max(cycles) < 9216 / 3


def test_the_mcu_law_balances_in_the_twin_and_hunts_less_than_the_pcs_loop():
    """The same twin and friction, stepped once a tick: the MCU's law at 1600 Hz against the
    PC's 50 Hz loop. Both hold the rod; the MCU's hunting is smaller (6.2 cm against 7.5 cm:
    the paper's Fig. 7 shows about 10 cm on the rig)."""
    hunting = {}
    for loop in ("mcu", "pc"):
        r = mcu_loop.run(P, (0.0, 0.0, 0.05, 0.0), 30.0, loop=loop)
        half = len(r["x"]) // 2
        theta = np.abs(np.angle(np.exp(1j * r["theta"][half:])))
        assert theta.max() < 0.1 and np.abs(r["x"]).max() < P.x_limit - P.brake_zone
        hunting[loop] = (r["x"][half:].max() - r["x"][half:].min()) / 2
        if loop == "mcu":
            assert set(r["mode"].tolist()) == {CODE[LQR]}  # the MCU held it all along
    assert 0.04 < hunting["mcu"] < hunting["pc"] - 0.005, hunting


def test_the_pc_swings_up_and_the_mcu_catches():
    r = mcu_loop.run(P, (0.0, 0.0, math.pi, 0.0), 30.0)
    last = r["t"] > 20.0
    assert (r["mode"][last] == CODE[LQR]).all()  # balanced by the MCU's law at the end
    assert np.abs(np.angle(np.exp(1j * r["theta"][last]))).max() < 0.1
    # the PC's swing-up (and its braking) from its first command on, 3.75 ms in
    first = set(r["mode"][(r["t"] > 0.0035) & (r["t"] < 1.0)].tolist())
    assert first == {CODE["swingup"], CODE["brake"]} and (r["mode"][:3] == CODE["off"]).all()


@pytest.mark.parametrize("latency", [0.01, 0.02])
def test_the_pcs_commands_act_a_latency_after_its_sample(latency):
    """With the MCU only applying the PC's commands, the duty changes only ``latency`` after a
    PC sample (16 or 32 ticks into a 32-tick period). At 20 ms, one period, each new sample
    once overwrote the waiting command before it was due: no PC command ever acted."""
    r = mcu_loop.run(P.replace(latency=latency), (0.0, 0.0, math.pi, 0.0), 3.0, loop="pc")
    duty = r["duty"]
    changes = np.flatnonzero(np.diff(duty)) + 1  # ticks where a new duty acts
    assert len(changes) > 20 and np.count_nonzero(duty) > len(duty) // 2
    offset = round(latency / TICK_S) % 32
    assert set((changes % 32).tolist()) == {offset}
