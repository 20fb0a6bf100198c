"""What a scenario is, on the twin and on the rig: its name, its duration, its controller and
its fallback, and the bars the paper's experiments (section 6) set for its metrics.

These are the one home of the scenarios' durations and of the paper's bars. Where a scenario
starts and what disturbs it are the twin's business (twin.scenarios); on the real rig a person
sets the start (lifts the rod, or leaves it hanging).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.loop import Controller
from controller.openloop import CHIRP_F0, CHIRP_F1, Chirp, FromRest, Pulses, Ramp, ZeroVolts
from controller.params import Params
from controller.supervisor import Shielded, Supervisor

#: The paper's bars. Fig. 6: the swing-up catches within this many s.
CATCH_WITHIN = 20.0
#: Fig. 7: the cart hunts "about 10 cm" peak to peak: this band of hunting_amplitude, m.
HUNTING_BAND = (0.07, 0.13)
#: Fig. 8: released from -0.23 rad, |theta| stays below this (rad) over the last 5 s.
RELEASE_SETTLED = 0.035
#: Fig. 9: kicked, the rod is back within this (rad) over the last 5 s.
KICK_SETTLED = 0.05


@dataclass(frozen=True)
class Scenario:
    """A named experiment.

    Attributes:
        name, description: what it is called and what it shows.
        duration: default run length, s.
        controller: ``supervisor`` (the stack), or an open-loop excitation: ``zero`` (0 V),
            ``chirp`` or ``ramp``.
        fallback: the supervisor's fallback this scenario runs with (``off``: a rod that leaves
            the LQR region gets 0 V), or None for the parameters' own. A ``fallback`` the user
            sets (--set or --params) wins.
        rig: the scenario can run on the real rig (closed loop, or excitation with the rod
            hanging) as well as on the twin.
    """

    name: str
    description: str
    duration: float
    controller: str = "supervisor"
    fallback: str | None = None
    rig: bool = True

    def base_params(self, params: Params | None = None) -> Params:
        """``params`` (the defaults if None) with this scenario's settings; the user's
        overrides go on top (controller.overrides.load_params(base=...))."""
        params = params or Params()
        return params if self.fallback is None else params.replace(fallback=self.fallback)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("swingup", "paper Fig. 6: swing-up from hanging at rest, then the catch", 30.0),
        Scenario(
            "hold",
            "paper Fig. 7: held upright; the cart hunts about 10 cm (on the rig: lift "
            "the rod into the LQR region by hand)",
            60.0,
            fallback="off",
        ),
        Scenario(
            "release", "paper Fig. 8: released from theta = -0.23 rad at rest", 10.0, rig=False
        ),
        Scenario(
            "kick", "paper Fig. 9: balanced, then theta_dot = -2 rad/s at t = 5 s", 20.0, rig=False
        ),
        Scenario(
            "free",
            "open loop: 0 V, rod released 0.3 rad from hanging (on the rig: swing the rod "
            "by hand and let go)",
            10.0,
            controller="zero",
        ),
        Scenario(
            "chirp",
            f"open loop: a seeded voltage chirp ({CHIRP_F0:g}-{CHIRP_F1:g} Hz, about "
            f"{Params.chirp_amplitude:g} V, chirp_amplitude) on the hanging rod, for "
            "identification",
            10.0,
            controller="chirp",
        ),
        Scenario(
            "pulses",
            f"open loop: seeded pulses of {Params.pulse_low:g}-{Params.pulse_high:g} V "
            "(pulse_low, pulse_high), alternating in sign, each followed by a "
            "coast at 0 V, on the hanging rod: tells a drive dead band from the rack's friction",
            10.0,
            controller="pulses",
        ),
        Scenario(
            "ramp",
            f"open loop: a slow triangle of volts, 0 -> +{Params.ramp_peak:g} V -> "
            f"-{Params.ramp_peak:g} V -> 0 (ramp_peak), on the "
            "hanging rod: the breakaway in each direction",
            20.0,
            controller="ramp",
        ),
    )
}
DEFAULT_SCENARIO = "swingup"
CLOSED_LOOP = tuple(name for name, s in SCENARIOS.items() if s.controller == "supervisor")
RIG_SCENARIOS = tuple(name for name, s in SCENARIOS.items() if s.rig)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; a ValueError lists the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}"
        ) from None


def build_controller(
    scenario: Scenario,
    params: Params,
    seed: int = 0,
    duration: float | None = None,
    linearisation: tuple[np.ndarray, np.ndarray] | None = None,
    amplitude=None,
    width=None,
) -> Controller:
    """The scenario's controller. ``linearisation`` is the model's (A, B) for
    ``lqr_design = mujoco``; ``amplitude`` and ``width`` may give the compensation per element
    of a batch (see Supervisor). The open-loop excitations run inside the supervisor's shield,
    capped at ``excitation_voltage``, on the twin as on the rig."""
    duration = duration or scenario.duration
    programmes = {
        "zero": ZeroVolts,
        "chirp": lambda: Chirp(
            amplitude=min(params.chirp_amplitude, params.excitation_voltage),
            duration=duration,
            seed=seed,
        ),
        "ramp": lambda: Ramp(
            peak=min(params.ramp_peak, params.excitation_voltage), duration=duration
        ),
        "pulses": lambda: Pulses(
            lo=min(params.pulse_low, params.excitation_voltage),
            hi=min(params.pulse_high, params.excitation_voltage),
            duration=duration,
            seed=seed,
        ),
    }
    if scenario.controller in programmes:
        programme = FromRest(programmes[scenario.controller](), params.control_period)
        return Shielded(programme, params, params.excitation_voltage)
    return Supervisor(params, linearisation=linearisation, amplitude=amplitude, width=width)


def paper_failures(name: str, m: dict) -> list[str]:
    """The paper's bars that the metrics ``m`` of scenario ``name`` fail (empty: all met)."""
    failed = []
    if m["endstop_hits"]:
        failed.append(f"{m['endstop_hits']} end-stop hits (must be 0)")
    if m["fell"]:
        failed.append("fell")
    if name == "swingup" and (m["caught_at"] is None or m["caught_at"] > CATCH_WITHIN):
        failed.append(f"caught_at {m['caught_at']} (must be <= {CATCH_WITHIN:g} s)")
    if name == "release" and not m["theta_late_max"] < RELEASE_SETTLED:
        failed.append(f"theta_late_max {m['theta_late_max']:.4f} (must be < {RELEASE_SETTLED} rad)")
    if name == "kick":
        if m["mode_switches"] < 2:
            failed.append(f"{m['mode_switches']} mode switches (must be >= 2)")
        if not m["theta_late_max"] < KICK_SETTLED:
            failed.append(
                f"theta_late_max {m['theta_late_max']:.4f} (must be < {KICK_SETTLED} rad)"
            )
    lo, hi = HUNTING_BAND
    if name == "hold" and not lo <= m["hunting_amplitude"] <= hi:
        failed.append(
            f"hunting_amplitude {m['hunting_amplitude']:.4f} (paper: ~0.1, must be {lo}..{hi} m)"
        )
    return failed


def durations(names: Sequence[str]) -> dict[str, float]:
    """Each named scenario's default duration, s."""
    return {name: get_scenario(name).duration for name in names}
