"""Checks against the real rig; they run only with ``pytest --rig-port /dev/ttyUSB0`` and are
skipped (with that reason) otherwise."""

from __future__ import annotations

import pytest

from controller.params import Params
from hardware.firmware import travel_limit_counts
from hardware.protocol import Fault
from hardware.serial_rig import SerialRig


@pytest.fixture
def port(request) -> str:
    return request.config.getoption("--rig-port")


@pytest.mark.rig
def test_the_rig_answers_disarmed_and_reads_counts(port):
    with SerialRig(port, Params()) as rig:
        first = rig.read()
        second = rig.read()
        assert abs(first.x_counts) <= travel_limit_counts(Params()), "the cart reads off the rail"
        assert second.t_us != first.t_us, "the MCU clock should advance between samples"
        assert rig.last_faults == Fault(0)


@pytest.mark.rig
def test_zero_volts_is_applied_as_zero(port):
    with SerialRig(port, Params()) as rig:
        rig.read()
        assert rig.write(0.0) == 0.0
