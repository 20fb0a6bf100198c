"""Speed of the twin, measured side by side in one run (simulated seconds per wall second).

    python scripts/bench.py [--seconds 20]

Rows: the raw mj_step bound of the rig model (physics only, C loop), an open-loop run through
the full pipeline (SimRig, estimator, loop, log), and a closed-loop `swingup` run. Each is also
printed as a ratio to the raw bound.
"""

from __future__ import annotations

import argparse
import time

import mujoco

from controller.cli import add_param_args, params_from_args
from controller.loop import run
from twin.scenarios import build_controller, get_scenario, make_rig
from twin.simrig import SimRig


def raw_bound(params, seconds: float) -> float:
    """Simulated s per wall s of mj_step alone, in the same chunks the SimRig steps."""
    rig = SimRig(params)
    rig.connect()
    m, d, n = rig.model, rig.data, params.steps_per_period
    periods = round(seconds * params.control_rate)
    t0 = time.perf_counter()
    for _ in range(periods):
        mujoco.mj_step(m, d, n)
    return seconds / (time.perf_counter() - t0)


def pipeline(params, scenario_name: str, seconds: float) -> float:
    """Simulated s per wall s of a scenario through the whole control loop."""
    scenario = get_scenario(scenario_name)
    rig = make_rig(scenario, params)
    controller = build_controller(scenario, params, duration=seconds)
    with rig:
        t0 = time.perf_counter()
        run(rig, controller, seconds, params)
        return seconds / (time.perf_counter() - t0)


def best_of(fn, repeats: int, *args) -> float:
    """The fastest of ``repeats`` measurements (the least disturbed by the machine)."""
    return max(fn(*args) for _ in range(repeats))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated s per row")
    parser.add_argument("--repeats", type=int, default=3)
    add_param_args(parser)
    args = parser.parse_args(argv)
    params = params_from_args(args)
    rows = [
        ("raw mj_step bound", best_of(raw_bound, args.repeats, params, args.seconds)),
        ("open loop (free), full pipeline",
         best_of(pipeline, args.repeats, params, "free", args.seconds)),
        ("closed loop (swingup), full pipeline",
         best_of(pipeline, args.repeats, params, "swingup", args.seconds)),
    ]
    bound = rows[0][1]
    print(f"{'what':40s} {'sim s / wall s':>15s} {'ratio to raw':>13s}")
    for name, rate in rows:
        print(f"{name:40s} {rate:15.1f} {rate / bound:13.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
