"""Speed of the twin, measured side by side in one run: rounds of interleaved rows, reported as
medians of the ratios paired within each round (so a machine that slows down for a while
slows both sides of a ratio alike).

    python scripts/bench.py [--rounds 5] [--seconds 20] [--batch 200]

Rows (simulated seconds per wall second):
- physics alone: the volts a closed-loop `hold` run logged, replayed through mj_step on the
  frozen reference model (scripts/bench_reference_rig.xml, the physics model before issue #11),
  in the same chunks as the twin steps (the latency, then the rest of the period);
- the closed-loop `hold` run through the whole pipeline (SimRig, estimator, supervisor, loop,
  log): the same trajectory, bit for bit;
- the same model and supervisor through dm_control's control.Environment;
- a batch of `hold` runs (twin.studies.batch: SimBatch on mujoco.rollout) on 1 and on 2 threads,
  counted as the sum of the rigs' simulated seconds;
- the closed loop and the 2-thread batch again with each of the rack's laws (LAWS): Stribeck
  friction, a friction map along the rail, a reverse gain.
Ratios: closed loop / physics alone, single loop / dm_control loop, 2 threads / 1 thread, and
each law against one level of friction (Stribeck and the reverse gain: at least 0.9; the map:
its cost, no bar).
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import mujoco
import numpy as np

from cli import add_param_args, parser_for, params_from_args
from controller.loop import run
from controller.params import Params
from controller.runlog import RunLog
from controller.scenarios import get_scenario
from twin.scenarios import make_rig, twin_controller
from twin.simrig import motor_volts, period_steps

REFERENCE_XML = Path(__file__).resolve().parent / "bench_reference_rig.xml"
HOLD = get_scenario("hold")


def closed_loop(params: Params, seconds: float) -> tuple[float, RunLog]:
    """Sim s per wall s of `hold` through the whole control loop, and its log."""
    rig = make_rig(HOLD, params)
    controller = twin_controller(HOLD, params)
    log = RunLog()
    with rig:
        t0 = time.perf_counter()
        run(rig, controller, seconds, params, log)
        wall = time.perf_counter() - t0
    return seconds / wall, log


def physics_alone(params: Params, log: RunLog, check: bool) -> float:
    """Sim s per wall s of mj_step on the reference model replaying ``log``'s volts; with
    ``check``, asserts that it retraces the logged trajectory bit for bit."""
    model = mujoco.MjModel.from_xml_path(str(REFERENCE_XML))
    data = mujoco.MjData(model)
    x0 = log.rows[0]
    data.qpos[:], data.qvel[:] = (x0[1], x0[3]), (x0[2], x0[4])
    mujoco.mj_forward(model, data)
    volts = log.column("u").tolist()
    hold = list(zip(*period_steps(params)))  # the twin's hold: (-1: the previous, 0: u; steps)
    previous, xs = 0.0, []
    t0 = time.perf_counter()
    for u in volts:
        for source, steps in hold:
            data.ctrl[0] = motor_volts(previous if source == -1 else u, params)
            mujoco.mj_step(model, data, steps)
        previous = u
        if check:
            xs.append(data.qpos[0])
    wall = time.perf_counter() - t0
    if check:
        logged = log.column("x")[1:]
        assert np.array_equal(np.array(xs[:-1]), logged), "the replay left the logged path"
    return len(volts) * params.control_period / wall


def dm_control_loop(params: Params, seconds: float) -> float:
    """Sim s per wall s of `hold` through dm_control's control.Environment."""
    from twin.envs.dmc import run_dm_control
    from twin.scenarios import initial_state

    controller = twin_controller(HOLD, params)
    t0 = time.perf_counter()
    run_dm_control(params, controller, initial_state(HOLD, 0), seconds)
    return seconds / (time.perf_counter() - t0)


def batch(params: Params, seconds: float, size: int, nthread: int) -> float:
    """Rig-seconds simulated per wall s by a batch of ``size`` closed-loop hold runs."""
    from twin.studies.batch import Case, run_batch

    t0 = time.perf_counter()
    run_batch(
        params,
        [params.dither_amplitude] * size,
        [params.dither_width] * size,
        [Case("hold", params.cart_friction, 0)],
        duration=seconds,
        nthread=nthread,
    )
    return size * seconds / (time.perf_counter() - t0)


#: The rack's laws beyond one level, each row as the constant-friction row it is compared to:
#: Stribeck friction (0.3 N over the sliding level), a friction map along the rail (25 knots,
#: 4 cm apart) and a drive that pushes toward -X with 0.85 of its +X gain. Stribeck and the map
#: are set on the friction constraint each physics step by the native plugin (twin/native);
#: the reverse gain scales the volts toward -X.
LAWS = {
    "Stribeck friction": {"stribeck_friction": 0.3},
    "rack friction map": {
        "rack_friction_map": tuple(0.2 * math.sin(k * 1.3) for k in range(25)),
    },
    "reverse gain": {"reverse_gain_ratio": 0.85},
}
ROWS = (
    "physics alone (reference model)",
    "closed loop hold, full pipeline",
    "closed loop hold, dm_control Environment",
    "batch, 1 thread",
    "batch, 2 threads",
    *(f"closed loop hold, {law}" for law in LAWS),
    *(f"batch, 2 threads, {law}" for law in LAWS),
)
#: (name, row, row it is divided by, bar): Stribeck friction and the reverse gain at 0.9 of the
#: constant-friction speed or better; the map's cost is reported (no bar).
RATIOS = (
    ("closed loop / physics alone", 1, 0, 0.9),
    ("single loop / dm_control loop", 1, 2, 2.0),
    ("batch 2 threads / 1 thread", 4, 3, 1.75),
    *(
        (f"closed loop: {law} / one level", 5 + k, 1, None if "map" in law else 0.9)
        for k, law in enumerate(LAWS)
    ),
    *(
        (f"batch 2 threads: {law} / one level", 5 + len(LAWS) + k, 4, None if "map" in law else 0.9)
        for k, law in enumerate(LAWS)
    ),
)


def one_round(params: Params, seconds: float, size: int, first: bool) -> list[float]:
    """Every row once, interleaved."""
    loop_rate, log = closed_loop(params, seconds)
    return [
        physics_alone(params, log, check=first),
        loop_rate,
        dm_control_loop(params, seconds),
        batch(params, seconds / 4, size, 1),
        batch(params, seconds / 4, size, 2),
        *(closed_loop(params.replace(**law), seconds)[0] for law in LAWS.values()),
        *(batch(params.replace(**law), seconds / 4, size, 2) for law in LAWS.values()),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (>= 1)")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated s per row")
    parser.add_argument("--batch", type=int, default=200, help="rigs in the batch rows")
    add_param_args(parser)
    args = parser.parse_args(argv)
    params = HOLD.base_params(params_from_args(args, HOLD))
    rounds = [one_round(params, args.seconds, args.batch, k == 0) for k in range(args.rounds)]
    print(f"{args.rounds} rounds; the replay retraced the closed loop's trajectory bit for bit")
    print(f"{'row':52s} {'sim s / wall s: median':>23s} {'min':>8s} {'max':>8s}")
    for i, name in enumerate(ROWS):
        rates = [r[i] for r in rounds]
        print(f"{name:52s} {statistics.median(rates):23.1f} {min(rates):8.1f} {max(rates):8.1f}")
    print(
        f"{'ratio (paired within each round)':52s} {'median':>23s} {'min':>8s} {'max':>8s}"
        f"  {'bar':>5s}"
    )
    for name, top, bottom, bar in RATIOS:
        ratios = [r[top] / r[bottom] for r in rounds]
        median = statistics.median(ratios)
        verdict = "-" if bar is None else f">={bar:g} {'ok' if median >= bar else 'BELOW'}"
        print(f"{name:52s} {median:23.2f} {min(ratios):8.2f} {max(ratios):8.2f}  {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
