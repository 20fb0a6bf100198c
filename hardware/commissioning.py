"""The steps of a first run on a new rig (scripts/commission.py), each with a clear pass or
fail and what to do: find the port, check each encoder's sign by hand, check the motor's sign
with a small capped pulse, measure the round trip, and run the excitation for the fit.

Each step takes a connected :class:`~hardware.serial_rig.SerialRig` (or a port) and a clock, so
the tests run them in virtual time against the emulator as well as in real time.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from controller.encoder import theta_radians, x_metres
from controller.loop import run
from controller.metrics import travel_warning
from controller.pacing import SYSTEM_CLOCK, Clock, RealTimePacer
from controller.params import Params
from controller.runlog import RunLog
from controller.scenarios import build_controller, get_scenario
from hardware import protocol as P
from hardware.serial_rig import RigFault, SerialRig

#: A hand's push or tilt must move the cart or the rod at least this far to be read: 20 mm of
#: cart (m), 3.5 degrees of rod (rad); in counts by the rig's resolutions (hand_counts).
HAND_MOVE = {"x": 0.020, "theta": math.radians(3.5)}


def hand_counts(which: str, params: Params) -> int:
    """HAND_MOVE of ``which`` ("x" or "theta") in encoder counts, rounded."""
    resolution = params.x_resolution if which == "x" else params.theta_resolution
    return round(HAND_MOVE[which] / resolution)


@dataclass(frozen=True)
class Step:
    """One step's verdict: what was checked, whether it passed, what was seen, what to do."""

    name: str
    ok: bool
    seen: str
    fix: str = ""
    value: str = ""  # what the step found (the port)

    def line(self) -> str:
        """The step as one line of the report."""
        verdict = "PASS" if self.ok else "FAIL"
        return f"[{verdict}] {self.name}: {self.seen}" + (f" -> {self.fix}" if self.fix else "")


def find_port(candidates: Sequence[str], params: Params, baud: int = P.BAUD) -> Step:
    """The first of ``candidates`` on which an MCU speaking this protocol (SerialRig's
    version check) answers."""
    tried = []
    for port in candidates:
        try:
            with SerialRig(port, params, baud=baud):
                return Step(
                    "port", True, f"{port} answers with protocol v{P.VERSION}.{P.MINOR}", value=port
                )
        except (OSError, RigFault, ValueError) as exc:
            tried.append(f"{port} ({str(exc).splitlines()[0][:60]})")
    return Step(
        "port",
        False,
        "no rig answered" + (f": tried {'; '.join(tried)}" if tried else ": no serial port found"),
        "plug in the USB-RS232 adapter, power the rig, flash the firmware "
        "(hardware/firmware/README.md), or give --port",
    )


def encoder_sign(
    rig: SerialRig,
    which: str,
    ask: Callable[[str], None],
    clock: Clock = SYSTEM_CLOCK,
    wait: float = 10.0,
) -> Step:
    """Ask the user to move the cart (``which = "x"``) or the rod's tip (``"theta"``) toward
    +X, and read which way the encoder counts. The cart should count up; the rod, from
    hanging, down (theta = pi - tilt)."""
    what = {
        "x": "push the cart by hand about 5 cm toward +X (away from the motor's cable)",
        "theta": "tilt the rod so that its tip moves about 10 degrees toward +X",
    }[which]
    first = rig.read()
    start = first.x_counts if which == "x" else first.theta_counts
    ask(f"{what}, within {wait:g} s")
    deadline = clock.now() + wait
    moved, least = 0, hand_counts(which, rig.params)
    while clock.now() < deadline:
        clock.sleep_until(clock.now() + 0.05)
        reading = rig.read()
        moved = (reading.x_counts if which == "x" else reading.theta_counts) - start
        if abs(moved) >= least:
            break
    name = "cart encoder" if which == "x" else "rod encoder"
    if abs(moved) < least:
        return Step(
            name,
            False,
            f"moved only {moved} counts in {wait:g} s",
            "check the encoder's cable and power, then move it further",
        )
    want = 1 if which == "x" else -1
    if moved * want > 0:
        return Step(name, True, f"{moved:+d} counts: the sign is right")
    return Step(
        name,
        False,
        f"{moved:+d} counts: it counts backwards",
        "swap the encoder's A and B wires (or its channels in the firmware)",
    )


#: How much louder a motor pulse or a chirp that the rack's friction held is given again.
LOUDER = 1.5


def louder(volts: float, params: Params) -> float:
    """The volts (V) of the next try after ``volts`` that the rack's friction held: LOUDER
    times more, at most excitation_voltage."""
    return min(LOUDER * volts, params.excitation_voltage)


def motor_sign(
    rig: SerialRig,
    params: Params,
    clock: Clock = SYSTEM_CLOCK,
    volts: float = 3.0,
    seconds: float = 0.3,
) -> Step:
    """A small pulse of +``volts`` (capped, inside the rail) for ``seconds``: the cart must move
    toward +X. A pulse that the rack's friction holds is given again LOUDER times higher, up to
    excitation_voltage; only one that does not move the cart there fails. Arms the MCU for each
    pulse, and stops it (0 V, DISARM) when the pulse is done. The step's ``value`` is the
    volts that moved the cart (commission.py starts its chirps there)."""
    volts = min(volts, params.excitation_voltage)
    held = []  # the pulses the friction held
    while True:
        moved = _pulse(rig, params, clock, volts, seconds)
        if abs(moved) >= 5 or volts >= params.excitation_voltage:
            break
        held.append(volts)
        volts = louder(volts, params)
        rig.begin_run()  # the next pulse is a run of its own (PROTOCOL.md P2)
    before = f" ({', '.join(f'{v:.3g}' for v in held)} V did not move it)" if held else ""
    if abs(moved) < 5:
        return Step(
            "motor",
            False,
            f"+{volts:g} V for {seconds:g} s moved the cart {moved} counts{before}",
            "check the motor's supply and wiring; then the friction (raise excitation_voltage "
            "for a rack that holds the cart at that)",
        )
    if moved > 0:
        return Step(
            "motor",
            True,
            f"+{volts:.3g} V moved the cart {moved:+d} counts toward +X{before}",
            value=f"{volts:.6g}",
        )
    return Step(
        "motor",
        False,
        f"+{volts:.3g} V moved the cart {moved:+d} counts (toward -X)",
        "swap the motor's two wires (or INA/INB in the firmware)",
    )


def _pulse(rig: SerialRig, params: Params, clock: Clock, volts: float, seconds: float) -> int:
    """+``volts`` for ``seconds`` (inside the rail), then the rig stopped; the counts moved."""
    start = rig.read().x_counts
    t_end = clock.now() + seconds
    while clock.now() < t_end:
        rig.write(volts)
        clock.sleep_until(clock.now() + params.control_period)
        reading = rig.read()
        if abs(x_metres(reading.x_counts, params)) > params.x_limit - params.brake_zone:
            break
    rig.stop()  # not armed and silent while the caller goes on: its watchdog would trip
    return rig.read().x_counts - start


def round_trip(
    rig: SerialRig, clock: Clock = SYSTEM_CLOCK, n: int = 50, budget_ms: float = 10.0
) -> Step:
    """The request-reply round trip over ``n`` reads: median, 90th percentile and largest (ms);
    it passes when the median is within ``budget_ms``."""
    rtts = []
    for _ in range(n):
        reading = rig.read()
        rtts.append(float(reading.extra["rtt_ms"]))
        clock.sleep_until(clock.now() + 0.005)
    median, worst = statistics.median(rtts), max(rtts)
    p90 = statistics.quantiles(rtts, n=10)[-1]
    seen = (
        f"median {median:.2f} ms, 90th percentile {p90:.2f} ms, largest {worst:.2f} ms "
        f"over {n} reads"
    )
    # The median decides: a USB adapter's latency timer (16 ms by default) delays every reply,
    # while a busy PC delays some; the tail is reported for the user to judge.
    if median <= budget_ms:
        return Step("round trip", True, seen)
    return Step(
        "round trip",
        False,
        seen,
        "set the USB adapter's latency timer to 1 ms "
        "(see README: real-time scheduling), or check the baud rate",
    )


#: How often (s) wait_still reads the rod.
STILL_POLL_S = 0.05


def wait_still(
    rig: SerialRig, clock: Clock = SYSTEM_CLOCK, still: float = 1.0, timeout: float = 60.0
) -> None:
    """Return once the rod's count has stayed within a count for ``still`` s.

    Raises:
        RuntimeError: the rod did not come to rest within ``timeout`` s (steady it by hand);
            the message gives the swing seen over the last ``still`` s, in counts and degrees.
    """
    t0 = clock.now()
    calm_since, last = clock.now(), rig.read().theta_counts
    recent = deque([last], maxlen=round(still / STILL_POLL_S) + 1)  # the last ``still`` s
    while clock.now() - calm_since < still:
        if clock.now() - t0 > timeout:
            swing = max(recent) - min(recent)
            degrees = math.degrees(theta_radians(swing, rig.params))
            raise RuntimeError(
                f"the rod did not come to rest within {timeout:g} s (it still swings by "
                f"{swing} counts, {degrees:.2g} deg, over {still:g} s); steady it by hand and "
                "run again. An emulated rig started with --set rod_damping=0 has a frictionless "
                "hinge: leave that out (its default is a bearing's 0.002 N m s/rad)"
            )
        clock.sleep_until(clock.now() + STILL_POLL_S)
        now = rig.read().theta_counts
        recent.append(now)
        if abs(now - last) > 1:
            calm_since, last = clock.now(), now


def rod_swing(rig: SerialRig, seconds: float, clock: Clock = SYSTEM_CLOCK) -> int:
    """The rod's swing over ``seconds`` s (its count's largest minus its smallest, counts),
    read every STILL_POLL_S. Watch for at least one period of the swing
    (``Params.hanging_period``): two reads a fraction of a period apart can straddle a turning
    point and read a swinging rod as still."""
    end = clock.now() + seconds
    seen = [rig.read().theta_counts]
    while clock.now() < end:
        clock.sleep_until(min(end, clock.now() + STILL_POLL_S))
        seen.append(rig.read().theta_counts)
    return max(seen) - min(seen)


def louder_chirp(log: RunLog, params: Params) -> Params | None:
    """After a chirp (``log``) run with ``params``: None when it moved the cart (at least
    controller.metrics.LEAST_TRAVEL end to end); else ``params`` with a chirp_amplitude
    LOUDER times higher, at most excitation_voltage, to run it again: a chirp that leaves the
    cart stuck in the rack's friction tells the fit nothing.

    Raises:
        RuntimeError: the chirp was already at excitation_voltage (the message says what to
            check).
    """
    said = travel_warning("the chirp", log.column("x_meas"))
    if said is None:
        return None
    played = min(params.chirp_amplitude, params.excitation_voltage)
    next_volts = louder(played, params)
    if next_volts <= played:
        raise RuntimeError(
            f"{said.split(': it hardly')[0]}, with chirp_amplitude at the excitation cap of "
            f"{played:g} V (each seed plays 0.8-1.2x of it, capped there): check that "
            "the motor drives the cart (the driver's supply, the pinion on the rack), or raise "
            "excitation_voltage for a rig with that much friction"
        )
    return params.replace(chirp_amplitude=next_volts)


def excite(
    rig: SerialRig,
    params: Params,
    seconds: float,
    seed: int,
    log: RunLog,
    clock: Clock = SYSTEM_CLOCK,
    scenario: str = "chirp",
) -> RunLog:
    """One excitation run for the fit: wait for the rod to hang still, then the seeded
    ``scenario`` (the chirp, or ``pulses`` or ``ramp``; inside the shield and the excitation
    cap) for ``seconds`` s, paced on ``clock``, into ``log``."""
    wait_still(rig, clock)
    controller = build_controller(get_scenario(scenario), params, seed=seed, duration=seconds)
    pacer = RealTimePacer(params.control_period, clock=clock)
    return run(rig, controller, seconds, params, log, pacer=pacer)


def excite_virtual(link, params: Params, seconds: float, seed: int, scenario: str = "chirp"):
    """:func:`excite` over a hardware.virtual.VirtualLink, on its own virtual clock: the link
    opened, a SerialRig connected (replies awaited 30 ms of virtual time: a slow MCU's 7.6 ms
    fits), the run, the rig closed. Returns the run's RunLog (kept in memory)."""
    link.open()
    rig = SerialRig(link, params, reply_timeout=0.03, clock=link)
    rig.connect()
    try:
        return excite(rig, params, seconds, seed, RunLog(None), clock=link, scenario=scenario)
    finally:
        rig.close()


#: Sessions of logs for identification, each (scenario, seconds, the excitation seed's offset):
#: ``six`` is the README's recording loop (chirp, pulses, three times, 10 s each), ``three``
#: chirp, pulses, chirp of 6 s.
SESSIONS = {
    "six": [(name, 10.0, j) for j in range(3) for name in ("chirp", "pulses")],
    "three": [("chirp", 6.0, 0), ("pulses", 6.0, 0), ("chirp", 6.0, 1)],
}


def session_plan(kind: str, seed: int) -> list[tuple[str, float, int]]:
    """Session ``kind``'s logs for repeat ``seed``: (scenario, seconds, excitation seed), the
    first log rotated by the seed (so that each kind of log comes first), and excitation
    seeds of their own for each repeat."""
    plan = SESSIONS[kind]
    step = len({offset for *_, offset in plan})
    k = seed % len(plan)
    return [(name, seconds, step * seed + offset) for name, seconds, offset in plan[k:] + plan[:k]]
