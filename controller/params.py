"""The one home of every number: the rig's physics, its sensing and timing, and the controllers.

Each field of :class:`Params` carries its unit, its source (``paper`` with the section or
equation, ``assumption``, or ``calibrated`` with how it was found) and its allowed range.
Everything else (the MJCF builder, the SimRig, the estimator, the controllers, the emulator)
reads its numbers from a :class:`Params`.

Overrides (a TOML file and ``--set key=value``) are applied by controller.overrides. A bad key
or value raises :class:`ParamError`, whose message names the key, the value and what is
allowed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


class ParamError(ValueError):
    """A parameter override or combination is invalid; the message says which and why."""


def _p(
    default: Any,
    unit: str,
    source: str,
    lo: float | None = None,
    hi: float | str | None = None,
    choices: tuple[str, ...] | None = None,
    lo_open: bool = False,
) -> Any:
    """A dataclass field with its unit, source and allowed range as metadata. ``hi`` may name
    another parameter (or a derived quantity, such as ``x_limit``): the bound then follows it,
    so that a 36 V rig's excitation may reach 36 V."""
    meta = {
        "unit": unit,
        "source": source,
        "lo": lo,
        "hi": hi,
        "choices": choices,
        "lo_open": lo_open,
    }
    return field(default=default, metadata=meta)


POSITIVE = {"lo": 0.0, "lo_open": True}
#: The largest int16: the duty travels as one (MOTOR_COMMAND's and ACK's payloads) and the
#: firmware holds it in an int16_t, so no pwm_levels beyond it can be commanded.
INT16_MAX = 2**15 - 1
#: The longest ring of past counts the MCU keeps (its RAM is 1 KB), ticks: the bound of
#: mcu_velocity_window and controller/mcu_law.py's MAX_WINDOW (the mcu_law imports this
#: module, so the home is here).
MCU_MAX_WINDOW = 64


@dataclass(frozen=True)
class Params:
    """Every parameter of a run. Units are SI; see each field's metadata for its source."""

    # --- mechanics (paper sections 2 and 3.1) -------------------------------------------
    cart_mass: float = _p(1.1, "kg", "paper, section 3.1", **POSITIVE)
    rod_mass: float = _p(0.06, "kg", "paper, section 3.1", **POSITIVE)
    rod_length: float = _p(0.6, "m", "paper, section 3.1", **POSITIVE)
    gravity: float = _p(9.81, "m/s^2", "paper: its gains are reproduced with 9.81", **POSITIVE)
    rail_length: float = _p(0.972, "m", "paper, section 3.1: the toothed rack", **POSITIVE)
    cart_length: float = _p(
        0.0,
        "m",
        "assumption: the end stops act on the pinion, so the pinion's centre travels "
        "the whole rack; give the cart a length to shorten the travel to rail_length - "
        "cart_length",
        0.0,
        0.5,
    )
    pinion_radius: float = _p(
        0.01, "m", "assumption: visual only (the pinion angle is -x/r)", **POSITIVE
    )
    endstop_timeconst: float = _p(
        0.004,
        "s",
        "assumption: stiff, critically damped end stops (MuJoCo solreflimit)",
        **POSITIVE,
    )

    # --- motor and drive (paper section 4, eq. 9) ----------------------------------------
    motor_gain: float = _p(0.625, "N/V", "paper, eq. (9): C1", **POSITIVE)
    motor_damping: float = _p(
        2.812, "N*s/m", "paper, eq. (9): C2 (includes the rack's viscous friction)", 0.0
    )
    reverse_gain_ratio: float = _p(
        1.0,
        "1",
        "assumption (identify with scripts/identify.py --structures direction): the drive's "
        "gain pushing toward -X over its gain toward +X, so C1 is motor_gain for u > 0 and "
        "reverse_gain_ratio * motor_gain for u < 0 (a driver or gearbox that is not "
        "symmetric). 1 (the paper's eq. 9) is one gain",
        0.0,
        2.0,
        lo_open=True,
    )
    cart_friction: float = _p(
        1.22,
        "N",
        "calibrated: dry (Coulomb) friction between pinion and rack. Found with "
        "scripts/calibrate_friction.py, a scan of `hold` (all other parameters default, seeds "
        "0-4): hunting_amplitude rises with friction (1.20 N: 0.067 m, 1.22 N: 0.076 m, "
        "1.25 N: 0.085 m, 1.30 N: 0.102 m). The paper's ~10 cm hunting (Fig. 7) needs at "
        "least 1.20 N for 0.07 m; the paper's settled release (Fig. 8, |theta| < 0.035 rad in "
        "the last 5 s) allows at most ~1.25 N; 1.22 N sits inside both",
        0.0,
        50.0,
    )
    stribeck_friction: float = _p(
        0.0,
        "N",
        "assumption (identify with scripts/identify.py, or the breakaway `ramp`): static "
        "friction above the sliding level (Stribeck). The rack's dry friction is "
        "cart_friction + stribeck_friction * exp(-(x_dot / stribeck_velocity)^2), MuJoCo's "
        "frictionloss set to it from the cart's velocity before each physics step; 0 (one "
        "level, as the calibration) turns it off",
        0.0,
        50.0,
    )
    stribeck_velocity: float = _p(
        0.01,
        "m/s",
        "assumption: the cart speed over which static friction falls to the sliding level",
        **POSITIVE,
    )
    rack_friction_map: tuple[float, ...] = _p(
        (),
        "N",
        "assumption (identify with scripts/identify.py --structures rack): the rack's dry "
        "friction along the rail, added to cart_friction: knots evenly spaced from -x_limit to "
        "+x_limit, linear between them (an eccentric pinion, tight spots). Set by the twin's "
        "native plugin each physics step (twin/native). Empty (one level along the rail, as "
        "the calibration) turns it off; else at least 2 knots, e.g. --set "
        "rack_friction_map=0,0.2,0",
        -50.0,
        50.0,
    )
    drive_deadband: float = _p(
        0.0,
        "V",
        "assumption (identify with scripts/identify.py): the driver and motor give no force "
        "below this voltage; above it the motor sees u - sgn(u) * drive_deadband. 0 (the "
        "paper's eq. 9) turns it off",
        0.0,
        "voltage_limit",
    )
    rod_damping: float = _p(
        0.0,
        "N*m*s/rad",
        "assumption (identify with scripts/identify.py): viscous damping in the rod's hinge "
        "bearing; 0 (the paper's eq. 7) turns it off",
        0.0,
        1.0,
    )
    voltage_limit: float = _p(
        24.0,
        "V",
        "assumption: 24 V supply to the VNH3SP30 (the "
        "driver's supply range ends at 40 V; the motor is rated 30 V)",
        0.0,
        40.0,
        lo_open=True,
    )
    pwm_levels: int = _p(
        255,
        "count",
        "assumption: 8-bit PWM: duty +/-255 of a 256-count period (controller.rig.pwm_period); "
        "at most INT16_MAX, as the duty travels as an int16",
        1,
        INT16_MAX,
    )

    # --- sensing and timing (paper section 3.2) ------------------------------------------
    x_resolution: float = _p(0.1091e-3, "m/count", "paper, section 3.2: motor encoder", **POSITIVE)
    theta_resolution: float = _p(
        math.radians(0.1),
        "rad/count",
        "paper, section 3.2: SM23-1800-50/5, 0.1 deg a count",
        **POSITIVE,
    )
    control_rate: float = _p(
        50.0, "Hz", "paper, section 3.2: the PC polls 50 times a second", **POSITIVE
    )
    latency: float = _p(
        0.004,
        "s",
        "assumption: request, reply and command at 115200 baud (hardware.protocol.BAUD) "
        "take about 4 ms, so a command acts 4 ms after its sample",
        0.0,
        1.0,
    )
    x_noise: float = _p(
        0.0, "m", "assumption: std of noise added to x before quantisation", 0.0, 0.1
    )
    theta_noise: float = _p(
        0.0, "rad", "assumption: std of noise added to theta before quantisation", 0.0, 0.1
    )

    # --- simulation ----------------------------------------------------------------------
    physics_timestep: float = _p(
        0.001, "s", "assumption: 1 ms MuJoCo steps (20 a control period at 50 Hz)", **POSITIVE
    )
    noslip_iterations: int = _p(
        20,
        "count",
        "assumption: MuJoCo noslip sweeps that make dry friction hold without creep",
        0,
        1000,
    )

    # --- LQR (paper section 4.1, eq. 10-12) ----------------------------------------------
    lqr_design: str = _p(
        "analytic",
        "-",
        "analytic: eq. (7)+(9) linearised (the paper's); "
        "mujoco: the MJCF linearised by finite differences; discrete: "
        "control.dlqr at control_rate",
        choices=("analytic", "mujoco", "discrete"),
    )
    bryson_x: float = _p(0.1, "m", "paper, section 4.1: Bryson's rule, Q11 = 1/0.1^2", **POSITIVE)
    bryson_x_dot: float = _p(1.5, "m/s", "paper: Q22 = 1/1.5^2", **POSITIVE)
    bryson_theta: float = _p(0.7, "rad", "paper: Q33 = 1/0.7^2", **POSITIVE)
    bryson_theta_dot: float = _p(2.0, "rad/s", "paper: Q44 = 1/2^2", **POSITIVE)
    bryson_u: float = _p(1.0, "V", "paper: R = 1", **POSITIVE)

    # --- stiction compensation, eq. (13) -------------------------------------------------
    dither_amplitude: float = _p(1.5, "V", "paper, eq. (13); 0 turns it off", 0.0, "voltage_limit")
    dither_width: float = _p(20.0, "s^2/m^2", "paper, eq. (13)", 0.0, 1e6)
    compensation: str = _p(
        "dither",
        "-",
        "dither: eq. (13), sign of the measured velocity; "
        "feedforward: the same shape with the sign of the LQR command, so "
        "it also pushes while the cart sticks (this project, issue #6)",
        choices=("dither", "feedforward"),
    )

    # --- swing-up, eq. (14) --------------------------------------------------------------
    swingup_law: str = _p(
        "centred",
        "-",
        "paper: eq. (14) unchanged (K' = swingup_gain, no "
        "extra terms); centred: eq. (14)'s form with K' = centred_gain plus "
        "friction feed-forward, a centring term and a voltage cap, because "
        "the paper's law does not swing up the calibrated twin (docs/swingup.md)",
        choices=("paper", "centred"),
    )
    swingup_gain: float = _p(9.0, "V/J", "paper, eq. (14): K' found by trial", 0.0, 1000.0)
    swingup_damping: float = _p(
        4.5,
        "V*s/m",
        "paper, eq. (14): about C2/C1, cancels the back-EMF (both laws)",
        -100.0,
        100.0,
    )
    centred_gain: float = _p(
        20.0,
        "V/J",
        "this project: K' of the `centred` law, chosen by a "
        "sweep in the calibrated twin (docs/swingup.md)",
        0.0,
        1000.0,
    )
    centred_friction_ff: float = _p(
        3.2,
        "V",
        "this project, same sweep: the `centred` law adds "
        "this in the direction of its energy term, to overcome the "
        "rack's dry friction",
        0.0,
        "voltage_limit",
    )
    centred_x_gain: float = _p(
        5.0, "V/m", "this project, same sweep: the `centred` law's centring term -k x", 0.0, 1000.0
    )
    centred_x_damping: float = _p(
        0.0, "V*s/m", "this project: the `centred` law's centring term -k x_dot", 0.0, 1000.0
    )
    centred_voltage: float = _p(
        10.0,
        "V",
        "this project, same sweep: the `centred` law's output is clipped to +/-centred_voltage",
        **POSITIVE,
    )
    excitation_voltage: float = _p(
        6.0,
        "V",
        "assumption: the open-loop excitations (free, chirp, ramp) are capped at this voltage, "
        "and the supervisor's rail braking overrides them near the ends, also on the real rig",
        0.0,
        "voltage_limit",
        lo_open=True,
    )
    centring_gain: float = _p(
        20.0,
        "V/m",
        "assumption: the real-time environment's reset drives the cart to the middle with the "
        "push that overcomes the rack's friction plus this many V a metre beyond its tolerance",
        0.0,
    )
    centring_damping: float = _p(
        5.0,
        "V s/m",
        "assumption: the damping of that reset's centring (V per m/s of the cart's speed)",
        0.0,
    )
    chirp_amplitude: float = _p(
        3.0,
        "V",
        "assumption: the `chirp` excitation's amplitude (each seed scales it by 0.8-1.2; capped "
        "at excitation_voltage); raise it for a rig whose chirp hardly moves the cart",
        0.0,
        "voltage_limit",
        lo_open=True,
    )
    ramp_peak: float = _p(
        3.0,
        "V",
        "assumption: the breakaway `ramp` rises to this (capped at excitation_voltage); "
        "raise it for a rig whose static friction needs more than 3 V to break away",
        0.0,
        "voltage_limit",
        lo_open=True,
    )
    pulse_low: float = _p(
        1.5,
        "V",
        "assumption: the `pulses` excitation's weakest pulse (each is drawn between "
        "pulse_low and pulse_high, capped at excitation_voltage); about where the cart starts "
        "to move",
        0.0,
        "voltage_limit",
        lo_open=True,
    )
    pulse_high: float = _p(
        4.0,
        "V",
        "assumption: the `pulses` excitation's strongest pulse (capped at excitation_voltage)",
        0.0,
        "voltage_limit",
        lo_open=True,
    )
    fallback: str = _p(
        "swingup",
        "-",
        "what acts when |theta| >= switch_angle: the swing-up, or "
        "off (0 V, e.g. hardware.py hold: lift the rod by hand into the LQR "
        "region)",
        choices=("swingup", "off"),
    )
    switch_angle: float = _p(0.4, "rad", "paper, section 5: LQR when |theta| < 0.4", **POSITIVE)
    mcu_velocity_window: int = _p(
        16,
        "count",
        "this project: the MCU law's finite differences span 16 ticks of 625 us (10 ms); in "
        "the twin's 30 s hold it hunts 6.2 cm (8 ticks 6.2, 32 ticks 7.2, 64 ticks 7.3; the "
        "PC's 50 Hz loop 7.5); controller/mcu_law.py",
        1,
        MCU_MAX_WINDOW,
    )
    mcu_hold_time: float = _p(
        3.0,
        "s",
        "this project: with the MCU closing the loop, how long it keeps the rod up after the "
        "PC falls silent (the watchdog's hardware.firmware.WATCHDOG_S without a frame) before it "
        "brings the cart to rest and "
        "disarms; hardware/PROTOCOL.md, v1.2",
        0.0,
        30.0,
    )
    mcu_rest_time: float = _p(
        2.0,
        "s",
        "this project: the longest the MCU brakes the cart toward rest after the hold "
        "(it disarms sooner once the cart stands still for controller.mcu_law.STILL_S)",
        0.0,
        30.0,
    )

    # --- rail-end protection (paper section 5) -------------------------------------------
    brake_zone: float = _p(
        0.1, "m", "assumption: the last 0.1 m of travel at each end", 0.0, "x_limit"
    )
    brake_decel: float = _p(
        8.0,
        "m/s^2",
        "this project: the brake zone grows to the stopping "
        "distance v^2 / (2 brake_decel) + v / control_rate when the cart "
        "runs out fast (24 V brakes at about 13 m/s^2); 1e6 gives the "
        "paper's fixed zone",
        **POSITIVE,
    )
    brake_gain: float = _p(30.0, "V*s/m", "paper, section 5: u = -30 Xdot", 0.0, 1000.0)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _check_field(f, getattr(self, f.name), self)
        self._check_combinations()

    def _check_combinations(self) -> None:
        ratio = 1.0 / (self.control_rate * self.physics_timestep)
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ParamError(
                f"control period 1/control_rate = {1.0 / self.control_rate:g} s is not a whole "
                f"number of physics steps of physics_timestep = {self.physics_timestep:g} s "
                f"(ratio {ratio:g}); choose values whose ratio is an integer"
            )
        lat_steps = self.latency / self.physics_timestep
        if abs(lat_steps - round(lat_steps)) > 1e-6:
            raise ParamError(
                f"latency = {self.latency:g} s is not a whole number of physics steps of "
                f"{self.physics_timestep:g} s; use a multiple of physics_timestep"
            )
        if round(lat_steps) > round(ratio):
            raise ParamError(
                f"latency = {self.latency:g} s exceeds one control period "
                f"({1.0 / self.control_rate:g} s); allowed range is 0 .. one period"
            )
        if self.cart_length >= self.rail_length:
            raise ParamError(
                f"cart_length = {self.cart_length:g} m must be shorter than "
                f"rail_length = {self.rail_length:g} m"
            )
        if self.pulse_low > self.pulse_high:
            raise ParamError(
                f"pulse_low = {self.pulse_low:g} V is above pulse_high = {self.pulse_high:g} V; "
                "the pulses are drawn between them"
            )
        if 2 * self.brake_zone >= self.travel:
            raise ParamError(
                f"brake_zone = {self.brake_zone:g} m leaves no free travel in "
                f"{self.travel:g} m; allowed range is 0 .. {self.travel / 2:g}"
            )

    # --- derived quantities (never stored twice) -------------------------------------------
    @property
    def travel(self) -> float:
        """Travel of the cart's centre along the rack, m."""
        return self.rail_length - self.cart_length

    @property
    def x_limit(self) -> float:
        """Half the travel: the end stops sit at x = +/-x_limit, m."""
        return self.travel / 2.0

    @property
    def hanging_period(self) -> float:
        """Period of the rod's small swing about hanging, the cart held still, s: a uniform
        rod on its end, 2 pi sqrt(2 L / (3 g)) (1.27 s for the paper's 0.6 m rod)."""
        return 2.0 * math.pi * math.sqrt(2.0 * self.rod_length / (3.0 * self.gravity))

    @property
    def control_period(self) -> float:
        """Control period, s."""
        return 1.0 / self.control_rate

    @property
    def steps_per_period(self) -> int:
        """Physics steps in one control period."""
        return round(1.0 / (self.control_rate * self.physics_timestep))

    @property
    def latency_steps(self) -> int:
        """Physics steps between a sample and the moment its command takes effect."""
        return round(self.latency / self.physics_timestep)

    def replace(self, **changes: Any) -> Params:
        """A copy with some fields changed, validated again."""
        return dataclasses.replace(self, **changes)


def upper_bound(meta: Mapping[str, Any], params: Params | None = None) -> float | None:
    """A field's upper bound as a number: its own, or the value in ``params`` (default: the
    defaults) of the parameter it names."""
    hi = meta["hi"]
    if isinstance(hi, str):
        try:
            value = float(getattr(params if params is not None else Params(), hi))
        except (TypeError, ValueError):  # that parameter is bad itself: its own check says so
            return None
        return value if math.isfinite(value) else None
    return hi


def range_text(meta: Mapping[str, Any], params: Params | None = None) -> str:
    """The allowed range, as ``[lo, hi]`` (``(`` for an open lower end); a bound that names a
    parameter shows its name, and with ``params`` its value there too."""
    if meta["choices"]:
        return "one of " + ", ".join(meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    if isinstance(hi, str) and params is not None:
        hi = f"{hi} = {upper_bound(meta, params):g}"
    left = "(" if meta["lo_open"] else "["
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"


def _check_field(f: dataclasses.Field, value: Any, params: Params) -> None:
    meta = f.metadata
    if meta["choices"]:
        if value not in meta["choices"]:
            raise ParamError(
                f"{f.name} = {value!r} is not allowed; allowed: {range_text(meta, params)}"
            )
        return
    if isinstance(value, tuple):
        if f.default != ():
            raise ParamError(f"{f.name} = {value!r} is a list; it takes one number")
        if len(value) == 1:
            raise ParamError(
                f"{f.name} = {value!r} has one knot; give none (off) or at least 2 "
                f"(evenly spaced over the rail), each in {range_text(meta, params)} {meta['unit']}"
            )
        for k, item in enumerate(value):
            _check_number(f"{f.name}[{k}]", item, meta, params)
        return
    if f.default == ():
        raise ParamError(
            f"{f.name} = {value!r} is not a list of numbers; give knots (N) as 0,0.2,0 on the "
            "command line or an array in TOML"
        )
    _check_number(f.name, value, meta, params)


def _check_number(name: str, value: Any, meta: Mapping[str, Any], params: Params) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise ParamError(
            f"{name} = {value!r} is not a number; allowed range "
            f"{range_text(meta, params)} {meta['unit']}"
        )
    lo, hi = meta["lo"], upper_bound(meta, params)
    bad_lo = lo is not None and (value <= lo if meta["lo_open"] else value < lo)
    bad_hi = hi is not None and value > hi
    if bad_lo or bad_hi or math.isinf(value):
        raise ParamError(
            f"{name} = {value!r} {meta['unit']} is out of range; allowed range "
            f"{range_text(meta, params)} {meta['unit']}"
        )


def param_fields() -> dict[str, dataclasses.Field]:
    """The fields of :class:`Params` by name (for help texts and documentation)."""
    return {f.name: f for f in dataclasses.fields(Params)}
