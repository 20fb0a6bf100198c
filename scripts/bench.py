"""Speed of the twin, measured side by side in one run (simulated seconds per wall second).

    python scripts/bench.py [--seconds 20] [--batch 200]

Rows, each also as a ratio to the raw bound:
- the raw mj_step bound of the rig model (physics only, a C loop, one core);
- an open-loop run through the full pipeline (SimRig, estimator, loop, log);
- a closed-loop `swingup` run through the full pipeline;
- the same model and supervisor driven through dm_control's control.Environment;
- a batch of closed-loop `hold` runs (twin.batch, mujoco.rollout) on 1 and on 2 threads,
  counted as the sum of the rigs' simulated seconds.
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


def dm_control_loop(params, seconds: float) -> float:
    """Simulated s per wall s of `swingup` through dm_control's control.Environment."""
    from controller.supervisor import Supervisor
    from twin.dmc import run_dm_control
    from twin.simrig import HANGING_AT_REST

    t0 = time.perf_counter()
    run_dm_control(params, Supervisor(params), HANGING_AT_REST, seconds)
    return seconds / (time.perf_counter() - t0)


def batch(params, seconds: float, size: int, nthread: int) -> float:
    """Rig-seconds simulated per wall s by a batch of ``size`` closed-loop hold runs."""
    from twin.batch import Case, run_batch

    amps = [1.5] * size
    t0 = time.perf_counter()
    run_batch(params, amps, [20.0] * size, [Case("hold", params.cart_friction, 0)],
              duration=seconds, nthread=nthread)
    return size * seconds / (time.perf_counter() - t0)


def best_of(fn, repeats: int, *args) -> float:
    """The fastest of ``repeats`` measurements (the least disturbed by the machine)."""
    return max(fn(*args) for _ in range(repeats))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated s per row")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch", type=int, default=200, help="rigs in the batch rows")
    add_param_args(parser)
    args = parser.parse_args(argv)
    params = params_from_args(args)
    rows = [
        ("raw mj_step bound", best_of(raw_bound, args.repeats, params, args.seconds)),
        ("open loop (free), full pipeline",
         best_of(pipeline, args.repeats, params, "free", args.seconds)),
        ("closed loop (swingup), full pipeline",
         best_of(pipeline, args.repeats, params, "swingup", args.seconds)),
        ("closed loop (swingup), dm_control Environment",
         best_of(dm_control_loop, args.repeats, params, args.seconds)),
        (f"batch of {args.batch} hold runs, 1 thread",
         best_of(batch, args.repeats, params, args.seconds / 4, args.batch, 1)),
        (f"batch of {args.batch} hold runs, 2 threads",
         best_of(batch, args.repeats, params, args.seconds / 4, args.batch, 2)),
    ]
    bound = rows[0][1]
    print(f"{'what':48s} {'sim s / wall s':>15s} {'ratio to raw':>13s}")
    for name, rate in rows:
        print(f"{name:48s} {rate:15.1f} {rate / bound:13.2f}")
    rate = dict(rows)
    single, dmc = rate["closed loop (swingup), full pipeline"], \
        rate["closed loop (swingup), dm_control Environment"]
    b1, b2 = rows[-2][1], rows[-1][1]
    print(f"single closed loop / dm_control loop: {single / dmc:.2f}x")
    print(f"batch 2 threads / batch 1 thread: {b2 / b1:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
