"""The firmware's numbers from their one home, as two headers generated for the C firmware
(hardware/firmware/):

- ``fw_params.h``, from controller/params.py and hardware/firmware.py, with the MCU law's
  tables, limits and mode codes from controller/mcu_law.py and controller/modes.py (the same
  design the PC runs: python-control's K);
- ``fw_protocol.h``, from hardware/protocol.py: the line rate, the version, the frame sizes,
  the message types and their payloads' lengths, the status and fault bits and the loop's
  codes.

``make -C hardware/firmware`` runs ``python -m hardware.fw_header build/fw_params.h --protocol
build/fw_protocol.h`` before it compiles, so a change of ``rail_length`` reaches the MCU's
travel limit (``pwm_levels`` too reaches the header, but main.c builds only for 255: Timer2's
period), and a change of the protocol reaches its C.
``make PARAMS=rigs/lab.toml`` builds the firmware for a rig whose parameters differ from the
defaults (a TOML of ``--params``). Each file is rewritten only when its text changes, so make
rebuilds only then.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from controller.mcu_law import (
    DIFF_LIMIT,
    MAX_TABLE,
    MAX_WINDOW,
    STILL_TICKS,
    TICK_S,
    TICK_US,
    X_CLAMP,
    deployment,
)
from controller.modes import BRAKE, CODE, LQR, OFF
from controller.overrides import load_params
from controller.params import Params
from hardware import protocol as P
from hardware.firmware import (
    F_CPU,
    HOLD,
    LINKED,
    REST,
    STORM_FRAMES,
    STORM_WINDOW_S,
    TIMER1_PRESCALE,
    WATCHDOG_S,
    timer1_counts,
    travel_limit_counts,
)

#: The generated numbers that are C's unsigned long besides the ``_US`` times.
UNSIGNED_LONG = ("FW_F_CPU", "FW_CLOCK_MUL")


def clock_fraction(counts: int, tick_us: int) -> tuple[int, int]:
    """The multiplier and shift by which main.c's clock turns Timer1's count ``t`` into
    microseconds with no division: ``(t * mul) >> shift == t * tick_us // counts`` for every
    ``t < counts``, the product within 32 bits; the smallest shift that is exact. ValueError if
    none is."""
    for shift in range(32):
        mul = (tick_us << shift) // counts
        if (counts - 1) * mul >= 1 << 32:
            break
        if all((t * mul) >> shift == t * tick_us // counts for t in range(counts)):
            return mul, shift
    raise ValueError(f"no 32-bit multiply and shift gives floor(t * {tick_us} / {counts})")


def constants(params: Params) -> dict[str, tuple[int, str]]:
    """Each generated ``#define``: its value and what it is, from ``params``."""
    return {
        "FW_X_LIMIT_COUNTS": (
            travel_limit_counts(params),
            f"|cart count| past this latches END_OF_TRAVEL: x_limit {params.x_limit:g} m (half "
            f"of rail_length - cart_length) / x_resolution {params.x_resolution * 1e3:g} mm, "
            "rounded up, + END_MARGIN_COUNTS",
        ),
        "FW_PWM_LEVELS": (params.pwm_levels, "the largest |duty| a MOTOR_COMMAND may give"),
        **clock_constants(),
        "FW_WATCHDOG_US": (round(WATCHDOG_S * 1e6), "us without a command, armed: WATCHDOG"),
        "FW_STORM_FRAMES": (STORM_FRAMES, "more rejected frames than this within the window"),
        "FW_STORM_WINDOW_US": (round(STORM_WINDOW_S * 1e6), "the storm's window, us"),
        "PHASE_LINKED": (LINKED, "the MCU's loop: the PC linked"),
        "PHASE_HOLD": (HOLD, "the PC lost, the MCU holds the rod"),
        "PHASE_REST": (REST, "the hold over, the MCU brakes the cart"),
    }


def clock_constants() -> dict[str, tuple[int, str]]:
    """The crystal, Timer1 and the tick (hardware/firmware.py, controller/mcu_law.py): main.c's
    clock and safety tick."""
    counts = timer1_counts()
    mul, shift = clock_fraction(counts, TICK_US)
    return {
        "FW_F_CPU": (F_CPU, "the crystal, Hz (hardware/firmware.py F_CPU)"),
        "FW_TIMER1_PRESCALE": (TIMER1_PRESCALE, "Timer1's prescaler"),
        "FW_TIMER1_COUNTS": (counts, f"Timer1's counts a tick (TOP + 1): {TICK_US} us"),
        "FW_TICK_US": (TICK_US, "the safety tick, the clock's period (controller/mcu_law.py)"),
        "FW_CLOCK_MUL": (mul, "t_us within a period: (TCNT1 * FW_CLOCK_MUL) >> FW_CLOCK_SHIFT"),
        "FW_CLOCK_SHIFT": (shift, "is floor(TCNT1 * FW_TICK_US / FW_TIMER1_COUNTS) exactly"),
    }


def law_constants(params: Params) -> dict[str, tuple[str, str]]:
    """The MCU law's tables (controller.mcu_law.deployment of ``params``), as C initialisers
    and numbers: the law the firmware runs when the PC hands it the loop (v1.2)."""
    dep = deployment(params)
    law = dep.law
    return {
        "FW_LAW_FLAT": (
            "{" + ", ".join(f"{v}L" for v in law.flat()) + "}",
            "the law's tables in the order of fw_law_configure (controller.mcu_law.McuLaw.flat)",
        ),
        "FW_LAW_DITHER": ("{" + ", ".join(map(str, law.dither)) + "}", "duty by |dx|"),
        "FW_LAW_DITHER_LEN": (str(len(law.dither)), "entries of FW_LAW_DITHER"),
        "FW_LAW_WINDOW": (str(law.window), "ticks of the finite differences (the rings)"),
        "FW_MCU_HOLD_TICKS": (
            str(dep.hold),
            f"ticks of {TICK_S * 1e6:g} us the MCU holds the rod after the PC is lost: "
            f"mcu_hold_time {params.mcu_hold_time:g} s",
        ),
        "FW_MCU_REST_TICKS": (
            str(dep.rest),
            f"the longest it then brakes the cart: mcu_rest_time {params.mcu_rest_time:g} s",
        ),
        "FW_MCU_STILL_TICKS": (str(STILL_TICKS), "ticks without a cart count: at rest"),
        "FW_LAW_FLAT_LEN": (str(len(law.flat())), "entries of FW_LAW_FLAT"),
        "FW_LAW_DIFF_LIMIT": (str(DIFF_LIMIT), "a difference over the window is clamped to this"),
        "FW_LAW_X_CLAMP": (str(X_CLAMP), "|x| is clamped to this before the products"),
        "FW_LAW_MAX_WINDOW": (str(MAX_WINDOW), "the longest ring of past counts, ticks"),
        "FW_LAW_MAX_TABLE": (str(MAX_TABLE), "the longest dither table"),
        **{
            f"FW_MODE_{mode.upper()}": (str(CODE[mode]), f"controller/modes.py's code of {mode}")
            for mode in (LQR, BRAKE, OFF)
        },
    }


def header(params: Params) -> str:
    """The text of ``fw_params.h`` for ``params``."""
    lines = [
        "/* Generated by `python -m hardware.fw_header` from controller/params.py,",
        " * hardware/firmware.py, controller/mcu_law.py and controller/modes.py (make does it):",
        " * do not edit; change the parameters. */",
        "#ifndef FW_PARAMS_H",
        "#define FW_PARAMS_H",
        "",
    ]
    for name, (value, what) in constants(params).items():
        suffix = "UL" if name.endswith("_US") or name in UNSIGNED_LONG else ""
        lines.append(f"#define {name} {value}{suffix}  /* {what} */")
    for name, (value, what) in law_constants(params).items():
        lines.append(f"/* {what} */")
        lines.append(f"#define {name} {value}")
    return "\n".join([*lines, "", "#endif", ""])


#: hardware/protocol.py's sets of codes: the C prefix of each, and what the set is.
CODES = (
    (P.MsgType, "MSG_", "message types (MsgType): replies have the top bit set"),
    (P.Status, "ST_", "status flags in every reply (Status)"),
    (P.Fault, "F_", "latched faults (Fault)"),
    (P.Loop, "LOOP_", "who closes the loop (Loop): LOOP_SELECT's first byte"),
)


def protocol_constants() -> dict[str, tuple[str, str]]:
    """Each ``#define`` of ``fw_protocol.h``: its value as C and what it is, from
    hardware/protocol.py. A message type ``T`` is ``MSG_T``, and its payload's length in bytes
    ``MSG_T_LEN``; a status bit, a fault bit and a loop are ``ST_``, ``F_`` and ``LOOP_``."""
    out = {
        "FW_BAUD": (f"{P.BAUD}UL", "the line rate, bit/s (8N1)"),
        "FW_VERSION_BYTE": (str(P.VERSION), "the frame's version byte (v1 framing)"),
        "FW_PROTOCOL_MAJOR": (str(P.VERSION), "VERSION_REPLY's major version"),
        "FW_PROTOCOL_MINOR": (str(P.MINOR), "VERSION_REPLY's minor version"),
        "FW_MAX_DECODED": (str(P.MAX_FRAME), "longest decoded frame, version .. CRC, bytes"),
        "FW_MAX_ENCODED": (str(P.MAX_ENCODED), "longest COBS frame without its 0x00, bytes"),
        "FW_MAX_REPLY": (
            str(P.MAX_ENCODED + len(P.DELIMITER)),
            "longest encoded reply with its 0x00, bytes",
        ),
    }
    for codes, prefix, what in CODES:
        for code in codes:
            value = str(int(code)) if codes is P.Loop else f"0x{int(code):02x}"
            out[prefix + code.name] = (value, what)
    for code in P.MsgType:
        out[f"MSG_{code.name}_LEN"] = (str(P.PAYLOAD[code].size), "payload lengths, bytes")
    return out


def protocol_header() -> str:
    """The text of ``fw_protocol.h``: the defines in the order of :func:`protocol_constants`,
    a set of codes under one comment."""
    lines = [
        "/* Generated by `python -m hardware.fw_header` from hardware/protocol.py (make does",
        " * it): do not edit; change the protocol there. */",
        "#ifndef FW_PROTOCOL_H",
        "#define FW_PROTOCOL_H",
        "",
    ]
    defines = protocol_constants()
    sets = Counter(what for _, what in defines.values())
    said = None
    for name, (value, what) in defines.items():
        if sets[what] == 1:
            lines.append(f"#define {name} {value}  /* {what} */")
            continue
        if what != said:
            lines += ["", f"/* {what} */"]
            said = what
        lines.append(f"#define {name} {value}")
    return "\n".join([*lines, "", "#endif", ""])


def write(path: Path, params: Params) -> bool:
    """Write ``fw_params.h`` for ``params`` to ``path`` unless it already holds that text;
    True if written."""
    return _write(path, header(params))


def write_protocol(path: Path) -> bool:
    """Write ``fw_protocol.h`` to ``path`` unless it already holds that text; True if
    written."""
    return _write(path, protocol_header())


def _write(path: Path, text: str) -> bool:
    if path.exists() and path.read_text() == text:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="the header to write, e.g. build/fw_params.h")
    parser.add_argument(
        "--protocol",
        type=Path,
        default=None,
        metavar="PATH",
        help="also write the protocol's header there, e.g. build/fw_protocol.h",
    )
    parser.add_argument(
        "--params",
        default=None,
        help="a TOML of parameters (as every script's --params; default: the defaults)",
    )
    args = parser.parse_args(argv)
    try:
        params = load_params(args.params) if args.params else Params()
    except (OSError, ValueError) as exc:
        print(f"error: --params {args.params}: {exc}", file=sys.stderr)
        return 2
    write(args.out, params)
    if args.protocol is not None:
        write_protocol(args.protocol)
    return 0


if __name__ == "__main__":
    sys.exit(main())
