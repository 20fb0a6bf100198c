"""One interface test, run against every Rig: the same supervisor swings the rod up and keeps
it up, on the twin directly and on SerialRig -> the MCU emulator over a (virtual) serial line.
The same run over a real pty, in real time, is scripts/hardware.py's (README)."""

from __future__ import annotations

import contextlib

import pytest

from controller.loop import run
from controller.metrics import compute_metrics
from controller.pacing import RealTimePacer
from controller.params import Params
from controller.rig import Rig
from controller.supervisor import Supervisor
from hardware.emulator import EmulatorSetup, Mcu
from hardware.serial_rig import SerialRig
from hardware.virtual import VirtualLink
from twin.simrig import HANGING_AT_REST, SimRig

P = Params()


@contextlib.contextmanager
def sim_rig():
    yield SimRig(P, init=HANGING_AT_REST), None


@contextlib.contextmanager
def serial_rig():
    link = VirtualLink(Mcu(P, EmulatorSetup(init=HANGING_AT_REST)))
    yield SerialRig(link, P, clock=link), RealTimePacer(P.control_period, clock=link)


@pytest.mark.parametrize("make_rig", [sim_rig, serial_rig], ids=["SimRig", "SerialRig"])
def test_same_controller_swings_up_and_holds_on_every_rig(make_rig):
    with make_rig() as (rig, pacer):
        assert isinstance(rig, Rig)
        controller = Supervisor(P)
        with rig:
            log = run(rig, controller, 24.0, P, pacer=pacer)
    m = compute_metrics(log.arrays(), P, controller.K)
    assert m["caught_at"] is not None and m["caught_at"] <= 20.0, m
    assert not m["fell"] and m["endstop_hits"] == 0
    assert m["theta_late_max"] < 0.05
