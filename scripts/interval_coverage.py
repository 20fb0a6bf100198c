"""How often identification's 95 % intervals hold the truth: seeded repeats of a recording
session on an emulated rig whose parameters are known, each fitted as identify.py fits it.

    python scripts/interval_coverage.py                        # 20 seeds of the README's six logs
    python scripts/interval_coverage.py --seeds 5 --logs three # three 6 s logs a seed
    python scripts/interval_coverage.py --set cart_friction=1.4 --structure stribeck

Each seed records its session in virtual time against the Python emulator (its noise seeded by
the seed), each log from rest as hardware.py records them: `six` is the README's recording
loop (chirp, pulses, three times, 10 s each), `three` is chirp, pulses, chirp of 6 s. The first
log is rotated by the seed, so that each kind comes first. The logs are split and fitted as
identify.py does (twin.fitting.identify), and each value's error and 95 % interval are printed;
the summary gives, for each value, how many seeds' intervals held the truth, the largest error
and the median half-width. The rig is the slow MCU of the README's coverage figures: C1 0.61,
C2 2.7, F_c 1.1, F_s 0.4, v_s 0.02, a hinge damped 0.002, replies 7.6 ms late (a command acts
10.3 ms after its sample); --set changes its parameters, which the fit does not know.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from cli import add_param_args, fail, params_from_args, parser_for, quiet_startup_interrupts

quiet_startup_interrupts("no seed was fitted")

from cli import normal_interrupts
from controller.loop import RunAborted
from controller.params import Params
from hardware import commissioning as steps
from hardware.emulator import EmulatorSetup, Mcu, parse_faults
from hardware.virtual import VirtualLink
from twin.fitting.identify import STRUCTURES, RigLog, fit, split

#: The rig the README's coverage figures were measured on (the issue's slow MCU).
SLOW_MCU = {
    "motor_gain": 0.61,
    "motor_damping": 2.7,
    "cart_friction": 1.1,
    "stribeck_friction": 0.4,
    "stribeck_velocity": 0.02,
    "rod_damping": 0.002,
}


def _parser():
    parser = parser_for(__doc__)
    parser.add_argument("--seeds", type=int, default=20, metavar="N", help="seeds (default 20)")
    parser.add_argument(
        "--first-seed", type=int, default=0, metavar="K", help="the first seed (default 0)"
    )
    parser.add_argument(
        "--logs",
        choices=list(steps.SESSIONS),
        default="six",
        help="each seed's session (default six)",
    )
    parser.add_argument(
        "--structure",
        choices=list(STRUCTURES),
        default="stribeck",
        help="the structure fitted (default stribeck, the slow MCU's own)",
    )
    parser.add_argument(
        "--delay",
        type=float,
        default=0.0076,
        metavar="S",
        help="the emulator's reply delay, s (default 0.0076: --faults delay=)",
    )
    parser.add_argument(
        "--true-latency",
        type=float,
        default=0.0103,
        metavar="S",
        help="the delay from a sample to its command acting, s, that the latency's interval "
        "must hold (default 0.0103: the 7.6 ms delay and the line's and the MCU tick's 2.7 ms; "
        "give it with another --delay)",
    )
    add_param_args(parser)
    return parser


def record(link: VirtualLink, pc: Params, name: str, seconds: float, seed: int) -> RigLog:
    """One log of ``seconds`` of ``name``, from rest, on the link's virtual clock."""
    log = steps.excite_virtual(link, pc, seconds, seed, scenario=name)
    return RigLog.from_arrays(f"{name}{seed}", log.arrays())


def one_seed(args, truth: Params, seed: int) -> dict:
    """The seed's session recorded and fitted: each value's (fitted, half-width, truth)."""
    faults = parse_faults(f"delay={args.delay}")
    setup = EmulatorSetup((0.0, 0.0, math.pi, 0.0), faults=faults, seed=seed)
    link = VirtualLink(Mcu(truth, setup))
    pc = Params().replace(rod_damping=truth.rod_damping)  # the PC knows the hinge only
    plan = steps.session_plan(args.logs, seed)
    logs = [record(link, pc, name, seconds, s) for name, seconds, s in plan]
    result = fit(*split(logs), pc, args.structure)
    out = {n: (result.values[n], result.intervals[n], getattr(truth, n)) for n in result.names}
    out["latency"] = (result.values["latency"], result.intervals["latency"], args.true_latency)
    return {"seed": seed, "first": plan[0][0], "values": out}


def seed_line(row: dict) -> str:
    """A seed's line: each value's error and half-width (% of the truth), * outside."""
    cells = []
    for name, (value, half, truth) in row["values"].items():
        mark = "" if abs(value - truth) <= half else "*"
        cells.append(f"{name} {100 * (value - truth) / truth:+.2f}±{100 * half / truth:.2f}%{mark}")
    return f"seed {row['seed']} ({row['first']} first): " + ", ".join(cells)


def summary(rows: list[dict]) -> str:
    """Each value's coverage over the seeds, its largest error and its median half-width."""
    lines = [f"{'value':18s} {'inside':>8s} {'largest error':>14s} {'median ±':>9s}"]
    for name in rows[0]["values"]:
        got = np.array([row["values"][name] for row in rows])
        err, half = np.abs(got[:, 0] - got[:, 2]) / got[:, 2], got[:, 1] / got[:, 2]
        inside = int(np.sum(err <= half))
        lines.append(
            f"{name:18s} {inside:>3d} of {len(rows):<2d} {100 * err.max():>13.2f}% "
            f"{100 * np.median(half):>8.2f}%"
        )
    within = sum(
        all(abs(v - t) <= 0.03 * t for n, (v, _, t) in row["values"].items() if n != "latency")
        for row in rows
    )
    lines.append(f"every value within 3 %: {within} of {len(rows)} seeds")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    normal_interrupts()
    truth = params_from_args(args, base=Params().replace(**SLOW_MCU))
    if truth.latency != Params().latency:
        fail("latency has no effect on the emulator, which applies volts on arrival: give --delay")
    if args.seeds < 1:
        fail(f"--seeds {args.seeds}: give 1 or more", code=2)
    rows = []
    try:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            rows.append(one_seed(args, truth, seed))
            print(seed_line(rows[-1]), flush=True)
    except (KeyboardInterrupt, RunAborted) as exc:
        if isinstance(exc, RunAborted) and not exc.interrupted:
            fail(f"seed {args.first_seed + len(rows)}'s recording stopped: {exc}")
        if rows:
            print(summary(rows), flush=True)
        fail(
            f"interrupted by Ctrl-C: {len(rows)} of {args.seeds} seeds finished, and their "
            "lines and summary are above",
            code=130,
        )
    print(summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
