"""The firmware's numbers come from controller/params.py through the generated fw_params.h,
and the protocol's from hardware/protocol.py through the generated fw_protocol.h
(hardware/fw_header.py): the headers the build holds say what the Python says, the C types
none of them again, and a rig of another rail length gets an ELF whose travel limit, under
simavr, is that rail's."""

from __future__ import annotations

import math
import re
import subprocess
from pathlib import Path

from controller import mcu_law
from controller.mcu_law import design
from controller.modes import CODE
from controller.params import Params
from hardware import firmware
from hardware import protocol as P
from hardware.firmware import STORM_FRAMES, STORM_WINDOW_S, WATCHDOG_S
from hardware.fw_header import clock_constants, clock_fraction, header, protocol_header
from hardware.protocol import Fault, Status
import pytest

from tests.fw_targets import BUILD, FIRMWARE, AvrTarget, make


def _defines(text: str) -> dict[str, int]:
    """Each ``#define NAME number`` (decimal or hex, UL or not) of a header."""
    found = re.finditer(r"^#define ([A-Z]\w*) (0x[0-9a-f]+|\d+)(?:UL)?\b", text, re.M)
    return {m[1]: int(m[2], 0) for m in found}


def _limit(params: Params) -> int:
    """hardware/PROTOCOL.md D9: the half travel in counts, rounded up, plus 20."""
    return math.ceil((params.rail_length - params.cart_length) / 2 / params.x_resolution) + 20


def test_the_built_header_says_what_the_parameters_say():
    make(["all"])
    built = _defines((Path(BUILD) / "fw_params.h").read_text())
    assert built == _defines(header(Params()))
    assert built == {
        "FW_X_LIMIT_COUNTS": 4475,  # the number PROTOCOL.md gives
        "FW_PWM_LEVELS": Params().pwm_levels,
        **{name: value for name, (value, _) in clock_constants().items()},
        "FW_WATCHDOG_US": round(WATCHDOG_S * 1e6),
        "FW_STORM_FRAMES": STORM_FRAMES,
        "FW_STORM_WINDOW_US": round(STORM_WINDOW_S * 1e6),
        # The MCU law's numbers (its tables are checked bit for bit in test_mcu_law.py and by
        # LOOP_SELECT's identity in test_conformance_loop.py): in ticks of TICK_S.
        "FW_LAW_WINDOW": Params().mcu_velocity_window,
        "FW_LAW_DITHER_LEN": len(design(Params()).dither),
        "FW_MCU_HOLD_TICKS": round(Params().mcu_hold_time / mcu_law.TICK_S),  # 3 s: 4800
        "FW_MCU_REST_TICKS": round(Params().mcu_rest_time / mcu_law.TICK_S),
        "FW_MCU_STILL_TICKS": round(mcu_law.STILL_S / mcu_law.TICK_S),  # without a count
        "FW_LAW_FLAT_LEN": len(design(Params()).flat()),
        "FW_LAW_DIFF_LIMIT": mcu_law.DIFF_LIMIT,
        "FW_LAW_X_CLAMP": mcu_law.X_CLAMP,
        "FW_LAW_MAX_WINDOW": mcu_law.MAX_WINDOW,
        "FW_LAW_MAX_TABLE": mcu_law.MAX_TABLE,
        "FW_MODE_LQR": CODE["lqr"],
        "FW_MODE_BRAKE": CODE["brake"],
        "FW_MODE_OFF": CODE["off"],
        "PHASE_LINKED": firmware.LINKED,
        "PHASE_HOLD": firmware.HOLD,
        "PHASE_REST": firmware.REST,
    }
    assert built["FW_MCU_HOLD_TICKS"] == 4800
    other = Params().replace(rail_length=0.6, pwm_levels=200)
    assert _defines(header(other))["FW_X_LIMIT_COUNTS"] == _limit(other) == 2770
    assert _defines(header(other))["FW_PWM_LEVELS"] == 200


def _protocol() -> dict[str, int]:
    """What fw_protocol.h must define, read from hardware/protocol.py here."""
    want = {
        "FW_BAUD": P.BAUD,
        "FW_VERSION_BYTE": P.VERSION,
        "FW_PROTOCOL_MAJOR": P.VERSION,
        "FW_PROTOCOL_MINOR": P.MINOR,
        "FW_MAX_DECODED": P.MAX_FRAME,
        "FW_MAX_ENCODED": P.MAX_ENCODED,
        "FW_MAX_REPLY": P.MAX_ENCODED + 1,  # with the 0x00
    }
    for codes, prefix in ((P.MsgType, "MSG_"), (Status, "ST_"), (Fault, "F_"), (P.Loop, "LOOP_")):
        want |= {prefix + code.name: int(code) for code in codes}
    return want | {f"MSG_{t.name}_LEN": P.PAYLOAD[t].size for t in P.MsgType}


def test_the_built_protocol_header_says_what_protocol_py_says():
    make(["host"])
    built = _defines((Path(BUILD) / "fw_protocol.h").read_text())
    assert built == _defines(protocol_header()) == _protocol()
    assert built["MSG_ACK"] == 0x82 and built["F_DRIVER"] == 0x08 and built["MSG_ACK_LEN"] == 4


def test_the_c_types_none_of_the_generated_numbers_again():
    """No source of the firmware defines a name the headers generate (as a #define or an enum
    member), nor a payload's length or size of its own: one home, in Python."""
    generated = set(_defines(header(Params()))) | set(_defines(protocol_header()))
    sources = [*Path(FIRMWARE).glob("*.[ch]"), *Path(FIRMWARE).glob("sim/*.[ch]")]
    assert len(sources) >= 6
    for source in sources:
        text = source.read_text()
        for name in generated:
            assert not re.search(rf"#define {name}\b|\b{name}\s*=[^=]", text), (source, name)
    core = (Path(FIRMWARE) / "fw_core.c").read_text()
    lengths = core[core.index("payload_length(uint8_t type)") :]
    lengths = lengths[: lengths.index("\n}\n")]
    assert re.findall(r"return (-?\d+);", lengths) == ["-1"], "a payload length typed in C"
    assert not re.search(r"uint8_t p\[\d+\]", core), "a payload's size typed in C"


def test_the_elfs_uart_runs_at_the_protocols_rate_under_simavr():
    """The USART's rate as the ELF's boot sets it, F_CPU / (16 (UBRR + 1)), is the protocol's
    BAUD (UBRRL at data address 0x29; UBRRH, which shares its address with UCSRC, is 0 at
    every rate above 3.6 kbaud on this crystal)."""
    from hardware.emulator import avr

    make(["all", "sim"])
    mcu = AvrTarget()
    mcu.wait(0.002)
    ubrr = mcu.lib.fwsim_peek(mcu.sim, 0x29)
    assert avr.F_CPU / (16 * (ubrr + 1)) == P.BAUD, f"UBRR {ubrr}"


def _end_of_travel_at(mcu: AvrTarget, counts: int) -> bool:
    """Armed at the centre, the cart placed at ``counts``: does the MCU latch END_OF_TRAVEL?"""
    status, faults, _ = mcu.request(P.arm(1)).fields()
    assert status & Status.ARMED and faults == 0
    mcu.set_cart(counts)
    mcu.wait(0.002)
    return bool(mcu.request(P.state_request(2)).fields()[4] & Fault.END_OF_TRAVEL)


def test_a_shorter_rail_moves_the_elfs_travel_limit_under_simavr(tmp_path):
    """make PARAMS=short.toml BUILD=...: a 0.6 m rack gives an ELF that latches END_OF_TRAVEL
    past 2770 counts, not 4475; the default ELF does not latch there."""
    toml = tmp_path / "short.toml"
    toml.write_text("rail_length = 0.6\n")
    build = tmp_path / "build"
    make([f"BUILD={build}", f"PARAMS={toml}", "all"])
    assert _defines((build / "fw_params.h").read_text())["FW_X_LIMIT_COUNTS"] == 2770
    short = str(build / "rig.elf")
    assert _end_of_travel_at(AvrTarget(short), 2771)
    assert not _end_of_travel_at(AvrTarget(short), 2770)
    assert not _end_of_travel_at(AvrTarget(), 2771)  # the default rail: 4475


def test_the_clock_is_the_annexs_crystal_and_timer1_period():
    """The generated clock is hardware/PROTOCOL.md's annex: its crystal, Timer1's TOP and the
    multiply and shift of t_us; a tick is a whole number of Timer1's counts, and the fraction
    is floor(TCNT1 * tick / counts) at every TCNT1 of a period."""
    annex = (Path(__file__).parents[1] / "hardware" / "PROTOCOL.md").read_text()
    clock = {name: value for name, (value, _) in clock_constants().items()}
    assert float(re.search(r"\*\*Crystal\.\*\* ([\d.]+) MHz", annex)[1]) * 1e6 == clock["FW_F_CPU"]
    assert int(re.search(r"with TOP (\d+)", annex)[1]) + 1 == clock["FW_TIMER1_COUNTS"]
    mul, shift = map(int, re.search(r"\(TCNT1 · (\d+)\) >> (\d+)", annex).groups())
    assert (mul, shift) == (clock["FW_CLOCK_MUL"], clock["FW_CLOCK_SHIFT"])
    counts = firmware.timer1_counts()
    assert counts * firmware.TIMER1_PRESCALE / firmware.F_CPU == mcu_law.TICK_S
    assert all((t * mul) >> shift == t * mcu_law.TICK_US // counts for t in range(counts))


def test_a_crystal_whose_tick_is_not_whole_counts_is_refused(monkeypatch):
    """16 MHz makes 625 us 1250 counts (the clock's fraction is then t >> 1); 12 MHz would make
    it 937.5, and is refused rather than rounded (the clock would drift)."""
    monkeypatch.setattr(firmware, "F_CPU", 16_000_000)
    assert firmware.timer1_counts() == 1250
    assert clock_fraction(1250, mcu_law.TICK_US) == (1, 1)
    monkeypatch.setattr(firmware, "F_CPU", 12_000_000)
    with pytest.raises(ValueError, match="937.5 counts"):
        firmware.timer1_counts()


def test_the_build_refuses_an_f_cpu_that_is_not_the_generated_crystal(tmp_path):
    """make F_CPU=16000000UL (the crystal of many boards): main.c refuses to build, as the clock
    would run 8.5 % fast and the UART at 125000 baud; the generated crystal builds."""
    make(["all"])  # skips without avr-gcc
    build = tmp_path / "build"
    run = ["make", "-s", "-C", FIRMWARE, f"BUILD={build}"]
    r = subprocess.run([*run, "F_CPU=16000000UL", "all"], capture_output=True, text=True)
    assert r.returncode != 0 and "F_CPU differs" in r.stderr, r.stderr
    r = subprocess.run([*run, f"F_CPU={firmware.F_CPU}UL", "all"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
