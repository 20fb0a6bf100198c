"""The commissioning steps in virtual time, against the emulator's MCU and its twin."""

from __future__ import annotations

import math

from controller.params import Params
from hardware import commissioning as steps
from hardware.emulator import Mcu, parse_faults
from hardware.serial_rig import SerialRig
from hardware.virtual import VirtualLink

P = Params()


def _rig(faults: str = "", init=(0.0, 0.0, math.pi, 0.0)) -> tuple[SerialRig, VirtualLink]:
    link = VirtualLink(Mcu(P, init, 0, parse_faults(faults)))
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


def test_a_hand_step_without_motion_fails_with_what_to_do():
    rig, link = _rig()
    step = steps.encoder_sign(rig, "x", lambda text: None, clock=link, wait=1.0)
    assert not step.ok and "moved only 0 counts" in step.seen and "cable" in step.fix
    assert step.line().startswith("[FAIL] cart encoder")
    rig.close()


def test_the_motor_pulse_moves_the_cart_toward_plus_x_and_the_round_trip_is_measured():
    rig, link = _rig()
    motor = steps.motor_sign(rig, P, clock=link)
    assert motor.ok, motor.line()
    rig.close()
    rig, link = _rig()
    trip = steps.round_trip(rig, clock=link, n=20)
    assert trip.ok and "median" in trip.seen
    rig.close()


def test_no_port_that_answers_is_a_fail_with_the_fix():
    step = steps.find_port(["/dev/nonexistent-rig-port"], P)
    assert not step.ok and "/dev/nonexistent-rig-port" in step.seen and "firmware" in step.fix
