"""Parameters: one home, validated overrides from TOML and --set, clear errors."""

from __future__ import annotations

import pytest

from controller.overrides import load_params, parse_set_args
from controller.params import ParamError, Params


def test_defaults_are_the_papers_numbers():
    p = Params()
    assert (p.cart_mass, p.rod_mass, p.rod_length) == (1.1, 0.06, 0.6)
    assert (p.motor_gain, p.motor_damping, p.rail_length) == (0.625, 2.812, 0.972)
    assert p.control_rate == 50 and p.steps_per_period == 20
    assert p.x_resolution == 0.1091e-3
    assert p.theta_resolution == pytest.approx(3.14159265358979 / 1800)


def test_set_and_toml_overrides(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text("cart_friction = 0.4\n[motor]\nmotor_gain = 0.7\npwm_levels = 1023\n")
    p = load_params(f, ["cart_friction=0.9", "lqr_design=discrete"])
    assert p.cart_friction == 0.9  # --set wins over the file
    assert p.motor_gain == 0.7 and p.pwm_levels == 1023
    assert p.lqr_design == "discrete"


@pytest.mark.parametrize(
    "item, words",
    [
        ("cart_fricton=0.4", ["unknown parameter", "cart_fricton", "cart_friction"]),
        ("cart_mass=heavy", ["cart_mass", "'heavy'", "not a number", "(0.0, inf]"]),
        ("cart_mass=-1", ["cart_mass", "-1", "out of range", "(0.0, inf]"]),
        ("rod_length=nan", ["rod_length", "not a number"]),
        ("pwm_levels=10.5", ["pwm_levels", "whole number"]),
        ("pwm_levels=40000", ["pwm_levels", "out of range", "32767"]),  # an int16 on the wire
        ("lqr_design=magic", ["lqr_design", "magic", "analytic"]),
        ("control_rate=30", ["not a whole number of physics steps", "0.0333"]),
        ("latency=0.0035", ["latency", "multiple of physics_timestep"]),
        ("latency=0.05", ["latency", "exceeds one control period"]),
    ],
)
def test_bad_overrides_name_key_value_and_range(item, words):
    with pytest.raises(ParamError) as err:
        load_params(None, [item])
    for word in words:
        assert word in str(err.value), str(err.value)


def test_malformed_set_item():
    with pytest.raises(ParamError, match="key=value"):
        parse_set_args(["cart_friction"])


def test_missing_and_broken_params_file(tmp_path):
    with pytest.raises(ParamError, match="does not exist"):
        load_params(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("cart_friction = = 2")
    with pytest.raises(ParamError, match="not valid TOML"):
        load_params(bad)


def test_params_are_frozen():
    with pytest.raises(AttributeError):
        Params().cart_mass = 2.0  # type: ignore[misc]


def test_a_bound_that_names_a_parameter_follows_it():
    """The volts a law or an excitation may ask for follow voltage_limit (a 36 V rig may
    excite at 30 V; a 24 V one may not), and the brake zone follows the rail's half travel."""
    from controller.params import ParamError

    assert Params(voltage_limit=36.0, excitation_voltage=30.0).excitation_voltage == 30.0
    with pytest.raises(
        ParamError, match=r"excitation_voltage = 30.0 V is out of range.*voltage_limit = 24"
    ):
        Params(excitation_voltage=30.0)
    for name in (
        "drive_deadband",
        "dither_amplitude",
        "centred_friction_ff",
        "ramp_peak",
        "pulse_high",
    ):
        with pytest.raises(ParamError, match=name):
            Params(voltage_limit=12.0, **{name: 13.0})
        assert getattr(Params(voltage_limit=36.0, **{name: 13.0}), name) == 13.0
    assert Params(rail_length=2.0, brake_zone=0.6).brake_zone == 0.6
    with pytest.raises(ParamError, match=r"brake_zone = 0.6 m is out of range.*x_limit = 0.486"):
        Params(brake_zone=0.6)
    # a bad limit is reported as itself, not as a crash of the bound that names it
    with pytest.raises(ParamError, match="voltage_limit"):
        Params(voltage_limit="twelve")
